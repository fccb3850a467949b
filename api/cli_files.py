"""``lom files``: a node's files through a running server's HTTP API.

``get`` downloads with HTTP Range: one streamed request, resumed where it
broke off (also in a later run, from the ``NAME.<sha256>.part`` file it
writes beside the target), the sha256 checked before the part takes the
final name, so a failed download never leaves a file under that name.
``get --sessions`` fetches it the fieldbus way instead, slice by slice
through the LonMark-style session API.  ``put`` uploads with tus and
resumes where the server says it stopped (also in a later run, from the
``FILE.lom-upload`` note it leaves beside the file until the upload is
done).  A session or an upload answers only the token that opened it, so
each command keeps to one token; a note left by another token's run is
dropped and the upload starts afresh.

Told 429 or 503, every command waits the answer's ``Retry-After`` and sends
again (api.cli_http): the server's rate limit paces the project's own
client, it does not stop it.
"""

from __future__ import annotations

import base64
import hashlib
import os
import time
from pathlib import Path
from typing import Annotated, Any, Final

import httpx
import typer
from rich.console import Console
from rich.progress import BarColumn, DownloadColumn, Progress, TransferSpeedColumn
from rich.table import Table

from api.cli_common import err
from api.cli_http import RETRIES, Server, Token, client, fail_on_error, send, wait_as_told

app = typer.Typer(help="A node's files, through a running server.", no_args_is_help=True)
TUS = {"Tus-Resumable": "1.0.0"}
CHUNK: Final = 256 * 1024


def _bar() -> Progress:
    return Progress(
        "{task.description}", BarColumn(), DownloadColumn(), TransferSpeedColumn(), console=err
    )


@app.command("list")
def list_files(node: str, server: Server = None, token: Token = None) -> None:
    """The node's files: index, name, type, size, sha256."""
    with client(server, token) as c:
        response = send(c, "GET", f"/nodes/{node}/files")
        fail_on_error(response)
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
    output: Annotated[
        Path | None, typer.Option("--output", "-o", help="the stored file's name by default")
    ] = None,
    sessions: Annotated[
        bool,
        typer.Option("--sessions", help="slice by slice, the LonMark way, not with HTTP Range"),
    ] = False,
    slice_size: Annotated[int, typer.Option("--slice", min=1, max=228)] = 228,
    window: Annotated[int, typer.Option(min=1, max=16)] = 16,
    server: Server = None,
    token: Token = None,
) -> None:
    """Download a file (resumably, with HTTP Range) and check its sha256."""
    with client(server, token) as c:
        listed = send(c, "GET", f"/nodes/{node}/files")
        fail_on_error(listed)
        info = next((f for f in listed.json()["files"] if f["index"] == index), None)
        if info is None:
            err.print(f"[red]error 404:[/red] node {node!r} has no file {index}", highlight=False)
            raise typer.Exit(1)
        target = output or _stored_name(info, node, index)
        part = target.with_name(f"{target.name}.{info['sha256'][:16]}.part")
        for stale in target.parent.glob(f"{target.name}.*.part"):
            if stale != part:  # a part of an earlier version of the file
                stale.unlink()
        resumed = not sessions and part.exists() and part.stat().st_size > 0
        if sessions:
            digest = _by_sessions(c, node, index, info, part, slice_size=slice_size, window=window)
        else:
            digest = _by_range(c, node, index, info, part)
        if digest != info["sha256"] and resumed:
            part.unlink()  # resumed from a part that was not this file's: once more, whole
            digest = _by_range(c, node, index, info, part)
    if digest != info["sha256"]:
        part.unlink(missing_ok=True)
        err.print(f"[red]sha256 mismatch:[/red] got {digest}, expected {info['sha256']}")
        raise typer.Exit(1)
    os.replace(part, target)
    err.print(f"{target}: {info['size']} bytes, sha256 {info['sha256'][:16]}… verified")


def _stored_name(info: dict[str, Any], node: str, index: int) -> Path:
    """The stored file's name as a plain name here (no directories), else NODE-INDEX.bin."""
    name = Path(str(info.get("name") or "")).name
    return Path(name if name not in ("", ".", "..") else f"{node}-{index}.bin")


def _by_range(c: httpx.Client, node: str, index: int, info: dict[str, Any], part: Path) -> str:
    """Stream the file into ``part`` from where it stops; the sha256 of all it then holds."""
    url = f"/nodes/{node}/files/{index}"
    digest = hashlib.sha256()
    have = part.stat().st_size if part.exists() else 0
    if have > info["size"]:
        have = 0
    with part.open("r+b" if have else "wb") as out, _bar() as bar:
        if have:
            for piece in iter(lambda: out.read(CHUNK), b""):  # what an earlier run fetched
                digest.update(piece)
        task = bar.add_task(f"{node}/{index}", total=info["size"], completed=have)
        for attempt in range(RETRIES + 1):
            if have == info["size"]:
                break
            headers = {"Range": f"bytes={have}-", "If-Range": info["etag"]} if have else {}
            try:
                with c.stream("GET", url, headers=headers) as r:
                    if r.status_code in (429, 503) and attempt < RETRIES:
                        wait_as_told(r)
                        continue
                    resumed = r.status_code == 206 and r.headers.get(
                        "content-range", ""
                    ).startswith(f"bytes {have}-")
                    if r.status_code == 200 and have:  # changed meanwhile: all of it again
                        out.seek(0)
                        out.truncate()
                        digest, have = hashlib.sha256(), 0
                        bar.update(task, completed=0)
                    elif not (r.status_code == 200 or (have and resumed)):
                        r.read()
                        fail_on_error(r)
                        err.print(f"[red]unexpected answer {r.status_code}[/red] to a download")
                        raise typer.Exit(1)
                    for piece in r.iter_bytes(CHUNK):
                        out.write(piece)
                        digest.update(piece)
                        have += len(piece)
                        bar.update(task, completed=have)
            except httpx.TransportError as exc:  # cut off: on from what arrived
                if attempt == RETRIES:
                    err.print(f"[red]error:[/red] {exc}; run it again to resume")
                    raise typer.Exit(1) from exc
                time.sleep(1)
    return digest.hexdigest()


def _by_sessions(
    c: httpx.Client,
    node: str,
    index: int,
    info: dict[str, Any],
    part: Path,
    *,
    slice_size: int,
    window: int,
) -> str:
    """Fetch the file slice by slice, acknowledging each window; the sha256 of what came."""
    opened = send(
        c,
        "POST",
        f"/nodes/{node}/files/{index}/sessions",
        json={"request": "open_to_send", "slice_size": slice_size, "window": window},
    )
    fail_on_error(opened)
    url = opened.headers["location"].removeprefix("/api/v1")
    digest = hashlib.sha256()
    with part.open("wb") as out, _bar() as bar:
        task = bar.add_task(f"{node}/{index}", total=opened.json()["size"])
        n = 0
        while True:
            got = send(c, "GET", f"{url}/slices/{n}")
            fail_on_error(got)
            out.write(got.content)
            digest.update(got.content)
            bar.advance(task, len(got.content))
            final = got.headers.get("slice-final") == "?1"
            if final or (n + 1) % window == 0:
                ack = {"window": n // window, "next_packet": window}
                fail_on_error(send(c, "POST", f"{url}/ack", json=ack))
            if final:
                break
            n += 1
    fail_on_error(send(c, "DELETE", url))
    return digest.hexdigest()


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
    with client(server, token) as c:
        url, offset = _resume(c, note)
        if url is None:
            created = send(
                c,
                "POST",
                f"/nodes/{node}/uploads",
                headers={**TUS, "Upload-Length": str(len(data)), "Upload-Metadata": metadata},
            )
            fail_on_error(created)
            url, offset = created.headers["location"].removeprefix("/api/v1"), 0
            note.write_text(url)
        with _bar() as bar:
            task = bar.add_task(file.name, total=len(data), completed=offset)
            while offset < len(data):
                piece = data[offset : offset + chunk]
                checksum = base64.b64encode(hashlib.sha256(piece).digest()).decode()
                sent = send(
                    c,
                    "PATCH",
                    url,
                    content=piece,
                    headers={
                        **TUS,
                        "Upload-Offset": str(offset),
                        "Upload-Checksum": f"sha256 {checksum}",
                        "content-type": "application/offset+octet-stream",
                    },
                )
                fail_on_error(sent)
                offset = int(sent.headers["upload-offset"])
                bar.update(task, completed=offset)
    note.unlink(missing_ok=True)
    err.print(f"{file} stored as file {index} of {node}")


def _resume(c: httpx.Client, note: Path) -> tuple[str | None, int]:
    if not note.exists():
        return None, 0
    url = note.read_text().strip()
    head = send(c, "HEAD", url, headers=TUS)
    if head.status_code != 200:
        note.unlink()
        return None, 0
    return url, int(head.headers["upload-offset"])
