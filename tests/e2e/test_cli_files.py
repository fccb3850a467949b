"""``lom files`` against a real server: put (resumable), list, get (Range, or slice by slice)."""

import base64
import hashlib
import json

import httpx
import pytest
from typer.testing import CliRunner

from api.cli import app
from tests.e2e.conftest import seeded_database, serving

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
        [
            *("files", "get", "lab-office", "20", "-o", str(out)),
            *("--sessions", "--slice", "32", "--server", server),
        ],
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


def test_errors_exit_non_zero_and_leave_no_file(server, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    missing = runner.invoke(app, ["files", "get", "lab-office", "99", "--server", server])
    assert missing.exit_code == 1
    assert "404" in missing.output
    assert not list(tmp_path.iterdir())


BIG = hashlib.shake_256(b"lom").digest(3 * 1024 * 1024)
"""3 MiB that do not compress."""


def test_a_big_file_comes_both_ways_through_a_tight_rate_limit(backend, tmp_path, monkeypatch):
    with (
        seeded_database(backend, tmp_path) as url,
        serving(url, LOM_RATE_PER_S="30", LOM_RATE_BURST="30", LOM_ACCESS_LOG="true") as server,
        httpx.Client(base_url=f"{server}/api/v1", headers=server.headers) as c,
    ):
        # slice by slice: some 150 requests, five times the burst, sent faster than 30 a
        # second on any backend (a rate the client could keep under would prove nothing)
        small = BIG[: 30 * 1024]
        for index, data in ((22, BIG), (23, small)):
            stored = c.put(
                f"/nodes/lab-office/files/{index}?name=leg-{index}.bin",
                content=data,
                headers={"content-type": "application/octet-stream"},
            )
            assert stored.status_code in (200, 201), stored.text
        monkeypatch.chdir(tmp_path)
        env = {"LOM_TOKEN": server.token}
        got = runner.invoke(app, ["files", "get", "lab-office", "22", "--server", server], env=env)
        assert got.exit_code == 0, got.output
        assert (tmp_path / "leg-22.bin").read_bytes() == BIG  # named as stored
        got = runner.invoke(
            app, ["files", "get", "lab-office", "23", "--sessions", "--server", server], env=env
        )
        assert got.exit_code == 0, got.output
        assert (tmp_path / "leg-23.bin").read_bytes() == small
        assert not list(tmp_path.glob("*.part"))
        logged = [json.loads(line) for line in server.output.read_text().splitlines() if line]
        assert any(line.get("status") == 429 for line in logged)  # refused, waited, went on


def test_a_download_resumes_from_its_part_and_a_wrong_part_is_fetched_again(server, tmp_path):
    data = BIG[:100_000]
    with httpx.Client(base_url=f"{server}/api/v1", headers=server.headers) as c:
        c.put(
            "/nodes/lab-office/files/24?name=half.bin",
            content=data,
            headers={"content-type": "application/octet-stream"},
        )
    out = tmp_path / "half.bin"
    part = tmp_path / f"half.bin.{hashlib.sha256(data).hexdigest()[:16]}.part"
    stale = tmp_path / "half.bin.0123456789abcdef.part"  # an earlier version's
    for first in (data[:40_000], b"not these bytes" * 100):
        part.write_bytes(first)
        stale.write_bytes(b"old")
        got = runner.invoke(
            app, ["files", "get", "lab-office", "24", "-o", str(out), "--server", server]
        )
        assert got.exit_code == 0, got.output
        assert out.read_bytes() == data
        assert not part.exists()
        assert not stale.exists()
        out.unlink()


def test_three_mib_come_slice_by_slice_with_the_rate_limit_on(tmp_path, monkeypatch):
    """Some 14,700 requests of 228-byte slices, with a limit a fast client meets: the file
    comes whole and checked.  (SQLite only: PostgreSQL answers slices a quarter as fast, so
    the same file there takes a minute; the test above covers both backends.)"""
    with (
        seeded_database("sqlite", tmp_path) as url,
        serving(url, LOM_RATE_PER_S="1000", LOM_RATE_BURST="200") as server,
        httpx.Client(base_url=f"{server}/api/v1", headers=server.headers) as c,
    ):
        stored = c.put(
            "/nodes/lab-office/files/25?name=big.bin",
            content=BIG,
            headers={"content-type": "application/octet-stream"},
        )
        assert stored.status_code in (200, 201), stored.text
        monkeypatch.chdir(tmp_path)
        got = runner.invoke(
            app,
            ["files", "get", "lab-office", "25", "--sessions", "--server", server],
            env={"LOM_TOKEN": server.token},
        )
        assert got.exit_code == 0, got.output
        assert (tmp_path / "big.bin").read_bytes() == BIG
        assert not list(tmp_path.glob("*.part"))
