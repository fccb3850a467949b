"""Two server processes over one database: any of them serves a transfer's next step."""

import base64
import hashlib
import itertools

import httpx
import pytest

pytestmark = pytest.mark.e2e
CONTENT = bytes((i * 13 + 5) % 256 for i in range(1000))
OCTETS = {"content-type": "application/octet-stream"}
TUS = {"Tus-Resumable": "1.0.0"}


def test_a_send_session_moves_between_processes(two_servers):
    files = [f"{base}/api/v1/nodes/lab-store/files" for base in two_servers]
    put = httpx.put(
        f"{files[0]}/8",
        params={"name": "both.bin"},
        content=CONTENT,
        headers={**OCTETS, **two_servers[0].headers},
    )
    assert put.status_code == 200, put.text
    opened = httpx.post(f"{files[1]}/8/sessions", json={"request": "open_to_send"})
    assert opened.status_code == 201, opened.text
    path = opened.headers["location"]
    bases = itertools.cycle(two_servers)
    got, n = b"", 0
    while True:
        piece = httpx.get(f"{next(bases)}{path}/slices/{n}")
        assert piece.status_code == 200, piece.text
        got += piece.content
        final = piece.headers.get("slice-final") == "?1"
        if final or (n + 1) % 6 == 0:
            ack = httpx.post(f"{next(bases)}{path}/ack", json={"window": n // 6, "next_packet": 6})
            assert ack.status_code == 200, ack.text
        if final:
            break
        n += 1
    assert got == CONTENT
    # an acknowledged window is past for every process
    for base in two_servers:
        assert httpx.get(f"{base}{path}/slices/0").status_code == 409
    assert httpx.delete(f"{two_servers[0]}{path}").json()["status"] == "FS_XFER_OK"
    assert httpx.get(f"{two_servers[1]}{path}").status_code == 404


def test_a_receive_session_written_through_both_is_published_once(two_servers):
    files = [f"{base}/api/v1/nodes/lab-store/files" for base in two_servers]
    writer = two_servers[0].headers  # either server knows either token: one database
    opened = httpx.post(
        f"{files[0]}/9/sessions",
        json={"request": "open_to_receive", "name": "written.bin"},
        headers=writer,
    )
    assert opened.status_code == 201, opened.text
    path = opened.headers["location"]
    bases = itertools.cycle(two_servers)
    for n, start in enumerate(range(0, len(CONTENT) + 1, 32)):
        piece = CONTENT[start : start + 32]
        wrote = httpx.put(
            f"{next(bases)}{path}/slices/{n}", content=piece, headers={**OCTETS, **writer}
        )
        assert wrote.status_code == 200, wrote.text
        if len(piece) < 32:
            break
    # only the opener closes it (through either process): anyone else is told it is not there
    assert httpx.delete(f"{two_servers[1]}{path}").status_code == 404
    closed = httpx.delete(f"{two_servers[1]}{path}", headers=writer)
    assert closed.status_code == 200, closed.text
    for url in files:
        download = httpx.get(f"{url}/9")
        assert download.content == CONTENT
        assert download.headers["etag"] == f'"{closed.json()["etag"]}"'


def test_a_tus_upload_resumes_on_the_other_process(two_servers):
    uploads = [f"{base}/api/v1/nodes/lab-store/uploads" for base in two_servers]
    metadata = ",".join(
        f"{k} {base64.b64encode(v.encode()).decode()}"
        for k, v in {"filename": "tus.bin", "index": "10"}.items()
    )
    writer = two_servers[0].headers
    created = httpx.post(
        uploads[0],
        headers={**TUS, **writer, "Upload-Length": str(len(CONTENT)), "Upload-Metadata": metadata},
    )
    assert created.status_code == 201, created.text
    location = created.headers["location"]
    offset = 0
    for base in itertools.islice(itertools.cycle(two_servers), 4):
        chunk = CONTENT[offset : offset + 250]
        patched = httpx.patch(
            f"{base}{location}",
            content=chunk,
            headers={
                **TUS,
                **writer,
                "Upload-Offset": str(offset),
                "Content-Type": "application/offset+octet-stream",
            },
        )
        assert patched.status_code == 204, patched.text
        offset += len(chunk)
        head = httpx.head(f"{two_servers[0]}{location}", headers={**TUS, **writer})
        assert head.headers["upload-offset"] == str(offset)  # the length, once done
    downloaded = httpx.get(f"{two_servers[1]}/api/v1/nodes/lab-store/files/10")
    assert hashlib.sha256(downloaded.content).digest() == hashlib.sha256(CONTENT).digest()
