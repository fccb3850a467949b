"""``lom files``: a node's files through a running server's HTTP API.

``get`` downloads slice by slice through the LonMark-style session API and
checks the sha256; ``put`` uploads with tus and resumes where the server
says it stopped (also in a later run, from the ``FILE.lom-upload`` note it
leaves beside the file until the upload is done).  A session or an upload
answers only the token that opened it, so each command keeps to one token;
a note left by another token's run is dropped and the upload starts afresh.
"""

from __future__ import annotations

import base64
import hashlib
from pathlib import Path
from typing import Annotated

import httpx
import typer
from rich.console import Console
from rich.progress import BarColumn, DownloadColumn, Progress, TransferSpeedColumn
from rich.table import Table

from storage.config import get_settings

app = typer.Typer(help="A node's files, through a running server.", no_args_is_help=True)
err = Console(stderr=True)
TUS = {"Tus-Resumable": "1.0.0"}

Server = Annotated[str | None, typer.Option(help="Base URL; defaults to LOM_HOST:LOM_PORT")]
Token = Annotated[
    str | None,
    typer.Option(envvar="LOM_TOKEN", show_envvar=True, help="API token (put needs 'write')"),
]


def _client(server: str | None, token: str | None) -> httpx.Client:
    settings = get_settings()
    base = server or f"http://{settings.host}:{settings.port}"
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    return httpx.Client(base_url=f"{base.rstrip('/')}/api/v1", headers=headers, timeout=30)


def _fail(response: httpx.Response) -> None:
    if response.is_error:
        try:
            detail = response.json().get("detail", response.text)
        except ValueError:
            detail = response.text
        err.print(
            f"[red]error {response.status_code}:[/red] {detail}", markup=True, highlight=False
        )
        raise typer.Exit(1)


def _bar() -> Progress:
    return Progress(
        "{task.description}", BarColumn(), DownloadColumn(), TransferSpeedColumn(), console=err
    )


@app.command("list")
def list_files(node: str, server: Server = None, token: Token = None) -> None:
    """The node's files: index, name, type, size, sha256."""
    with _client(server, token) as c:
        response = c.get(f"/nodes/{node}/files")
        _fail(response)
    table = Table("index", "name", "type", "size", "sha256")
    for f in response.json()["files"]:
        table.add_row(
            str(f["index"]),
            f["name"],
            f["media_type"],
            str(f["size"]),
            f["sha256"][:16] + ("  (generated)" if f["generated"] else ""),
        )
    Console().print(table)


@app.command("get")
def get_file(
    node: str,
    index: int,
    output: Annotated[Path | None, typer.Option("--output", "-o")] = None,
    slice_size: Annotated[int, typer.Option("--slice", min=1, max=228)] = 32,
    window: Annotated[int, typer.Option(min=1, max=16)] = 6,
    server: Server = None,
    token: Token = None,
) -> None:
    """Download a file slice by slice, acknowledging each window, and check its sha256."""
    with _client(server, token) as c:
        opened = c.post(
            f"/nodes/{node}/files/{index}/sessions",
            json={"request": "open_to_send", "slice_size": slice_size, "window": window},
        )
        _fail(opened)
        status = opened.json()
        url = opened.headers["location"].removeprefix("/api/v1")
        target = output or Path(f"{node}-{index}.bin")
        digest = hashlib.sha256()
        with target.open("wb") as out, _bar() as bar:
            task = bar.add_task(f"{node}/{index}", total=status["size"])
            n = 0
            while True:
                got = c.get(f"{url}/slices/{n}")
                _fail(got)
                out.write(got.content)
                digest.update(got.content)
                bar.advance(task, len(got.content))
                final = got.headers.get("slice-final") == "?1"
                if final or (n + 1) % window == 0:
                    _fail(c.post(f"{url}/ack", json={"window": n // window, "next_packet": window}))
                if final:
                    break
                n += 1
        _fail(c.delete(url))
    expected = status["etag"].removeprefix("sha256:")
    if digest.hexdigest() != expected:
        err.print(f"[red]sha256 mismatch:[/red] got {digest.hexdigest()}, expected {expected}")
        raise typer.Exit(1)
    err.print(f"{target}: {status['size']} bytes, sha256 {expected[:16]}… verified")


@app.command("put")
def put_file(
    node: str,
    index: int,
    file: Annotated[Path, typer.Argument(exists=True, dir_okay=False)],
    name: Annotated[str | None, typer.Option(help="file_info name; the file's by default")] = None,
    chunk: Annotated[int, typer.Option(min=1)] = 256 * 1024,
    server: Server = None,
    token: Token = None,
) -> None:
    """Upload a file with tus, resuming an earlier interrupted upload of it."""
    data = file.read_bytes()
    note = file.with_name(file.name + ".lom-upload")
    metadata = ",".join(
        f"{k} {base64.b64encode(v.encode()).decode()}"
        for k, v in {"filename": name or file.name[:16], "index": str(index)}.items()
    )
    with _client(server, token) as c:
        url, offset = _resume(c, note)
        if url is None:
            created = c.post(
                f"/nodes/{node}/uploads",
                headers={**TUS, "Upload-Length": str(len(data)), "Upload-Metadata": metadata},
            )
            _fail(created)
            url, offset = created.headers["location"].removeprefix("/api/v1"), 0
            note.write_text(url)
        with _bar() as bar:
            task = bar.add_task(file.name, total=len(data), completed=offset)
            while offset < len(data):
                piece = data[offset : offset + chunk]
                checksum = base64.b64encode(hashlib.sha256(piece).digest()).decode()
                sent = c.patch(
                    url,
                    content=piece,
                    headers={
                        **TUS,
                        "Upload-Offset": str(offset),
                        "Upload-Checksum": f"sha256 {checksum}",
                        "content-type": "application/offset+octet-stream",
                    },
                )
                _fail(sent)
                offset = int(sent.headers["upload-offset"])
                bar.update(task, completed=offset)
    note.unlink(missing_ok=True)
    err.print(f"{file} stored as file {index} of {node}")


def _resume(c: httpx.Client, note: Path) -> tuple[str | None, int]:
    if not note.exists():
        return None, 0
    url = note.read_text().strip()
    head = c.head(url, headers=TUS)
    if head.status_code != 200:
        note.unlink()
        return None, 0
    return url, int(head.headers["upload-offset"])
