"""``lom files`` against a real server: put (resumable), list, get slice by slice."""

import base64

import httpx
import pytest
from typer.testing import CliRunner

from api.cli import app

pytestmark = pytest.mark.e2e
runner = CliRunner()
DATA = bytes((i * 5 + 1) % 256 for i in range(3000))


def test_put_list_get(server, tmp_path):
    source = tmp_path / "blob.bin"
    source.write_bytes(DATA)
    put = runner.invoke(
        app,
        ["files", "put", "lab-office", "20", str(source), "--chunk", "700", "--server", server],
        env={"LOM_TOKEN": server.token},
    )
    assert put.exit_code == 0, put.output
    listed = runner.invoke(app, ["files", "list", "lab-office", "--server", server])
    assert "blob.bin" in listed.output
    out = tmp_path / "copy.bin"
    got = runner.invoke(
        app,
        ["files", "get", "lab-office", "20", "-o", str(out), "--slice", "32", "--server", server],
    )
    assert got.exit_code == 0, got.output
    assert "verified" in got.output
    assert out.read_bytes() == DATA


def test_put_resumes_an_interrupted_upload(server, tmp_path):
    source = tmp_path / "part.bin"
    source.write_bytes(DATA)
    name, index = base64.b64encode(b"part.bin").decode(), base64.b64encode(b"21").decode()
    meta = f"filename {name},index {index}"
    tus = {"Tus-Resumable": "1.0.0"}
    with httpx.Client(base_url=f"{server}/api/v1", headers=server.headers) as c:
        created = c.post(
            "/nodes/lab-office/uploads",
            headers={**tus, "Upload-Length": str(len(DATA)), "Upload-Metadata": meta},
        )
        url = created.headers["location"].removeprefix("/api/v1")
        c.patch(
            url,
            content=DATA[:1000],
            headers={
                **tus,
                "Upload-Offset": "0",
                "content-type": "application/offset+octet-stream",
            },
        )
    (tmp_path / "part.bin.lom-upload").write_text(url)
    put = runner.invoke(
        app,
        ["files", "put", "lab-office", "21", str(source), "--server", server],
        env={"LOM_TOKEN": server.token},
    )
    assert put.exit_code == 0, put.output
    assert not (tmp_path / "part.bin.lom-upload").exists()
    assert httpx.get(f"{server}/api/v1/nodes/lab-office/files/21").content == DATA


def test_errors_exit_non_zero(server):
    missing = runner.invoke(app, ["files", "get", "lab-office", "99", "--server", server])
    assert missing.exit_code == 1
    assert "404" in missing.output
