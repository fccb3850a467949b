"""Node files over real HTTP, driven by curl (ranges, multiple ranges, resume, If-Range)."""

import hashlib
import json
import shutil
import subprocess

import pytest

pytestmark = [
    pytest.mark.e2e,
    pytest.mark.skipif(shutil.which("curl") is None, reason="curl is not installed"),
]
CONTENT = bytes((i * 7) % 251 for i in range(5000))


def curl(*args: str) -> subprocess.CompletedProcess[bytes]:
    return subprocess.run(
        ["curl", "-sS", "--max-time", "30", *args], capture_output=True, check=True
    )


@pytest.fixture(scope="module")
def file_url(server, tmp_path_factory):
    source = tmp_path_factory.mktemp("curl") / "blob.bin"
    source.write_bytes(CONTENT)
    url = f"{server}/api/v1/nodes/lab-store/files/7"
    stored = curl(
        "-T",
        str(source),
        "-H",
        "Content-Type: application/octet-stream",
        "-H",
        f"Authorization: Bearer {server.token}",
        f"{url}?name=blob.bin",
    )
    assert json.loads(stored.stdout)["sha256"] == hashlib.sha256(CONTENT).hexdigest()
    return url


def test_first_slice_with_r(file_url, tmp_path):
    out = tmp_path / "slice"
    headers = curl("-D", "-", "-o", str(out), "-r", "0-31", file_url).stdout.decode()
    assert headers.startswith("HTTP/1.1 206")
    assert "content-range: bytes 0-31/5000" in headers.lower()
    assert out.read_bytes() == CONTENT[:32]


def test_multiple_ranges(file_url):
    response = curl("-D", "-", "-r", "0-9,4000-4009", file_url).stdout
    head, _, body = response.partition(b"\r\n\r\n")
    assert b"multipart/byteranges" in head
    assert CONTENT[:10] in body
    assert CONTENT[4000:4010] in body
    assert b"Content-Range: bytes 4000-4009/5000" in body


def test_resume_a_partial_download(file_url, tmp_path):
    out = tmp_path / "partial"
    out.write_bytes(CONTENT[:1234])
    curl("-C", "-", "-o", str(out), file_url)
    assert hashlib.sha256(out.read_bytes()).digest() == hashlib.sha256(CONTENT).digest()


def test_if_range(file_url):
    etag = next(
        line.split(":", 1)[1].strip()
        for line in curl("-I", file_url).stdout.decode().splitlines()
        if line.lower().startswith("etag:")
    )
    current = curl(
        "-D", "-", "-o", "/dev/null", "-r", "0-9", "-H", f"If-Range: {etag}", file_url
    ).stdout.decode()
    assert current.startswith("HTTP/1.1 206")
    stale = curl(
        "-D", "-", "-o", "/dev/null", "-r", "0-9", "-H", 'If-Range: "sha256:00"', file_url
    ).stdout.decode()
    assert stale.startswith("HTTP/1.1 200")


def test_unsatisfiable_range(file_url):
    headers = curl("-D", "-", "-o", "/dev/null", "-r", "9000-", file_url).stdout.decode()
    assert headers.startswith("HTTP/1.1 416")
    assert "content-range: bytes */5000" in headers.lower()
