"""LonMark-style transfer sessions: slices, windows, random access, writes, timeouts."""

from datetime import timedelta

import pytest
from sqlalchemy import update

from storage import orm
from storage.types import utcnow
from tests.factories import create

pytestmark = pytest.mark.anyio
OCTETS = {"content-type": "application/octet-stream"}


def content(n: int) -> bytes:
    return bytes((i * 31 + 7) % 256 for i in range(n))


async def _file(client, data: bytes, index: int = 2) -> str:
    a = await create(client)
    put = await client.put(
        f"/nodes/{a['id']}/files/{index}", params={"name": "f.bin"}, content=data, headers=OCTETS
    )
    assert put.status_code == 200, put.text
    return a["id"]


async def _open(client, node_id, index=2, **body):
    response = await client.post(
        f"/nodes/{node_id}/files/{index}/sessions", json={"request": "open_to_send", **body}
    )
    assert response.status_code == 201, response.text
    return response.headers["location"].removeprefix("/api/v1"), response.json()


async def _download(client, url, window=6):
    out, n = b"", 0
    while True:
        got = await client.get(f"{url}/slices/{n}")
        assert got.status_code == 200, got.text
        out += got.content
        final = got.headers.get("slice-final") == "?1"
        if final or (n + 1) % window == 0:
            ack = await client.post(
                f"{url}/ack", json={"window": n // window, "next_packet": window}
            )
            assert ack.status_code == 200, ack.text
        if final:
            return out, n
        n += 1


@pytest.mark.parametrize("size", [1000, 1024, 0, 31])
async def test_slice_by_slice_download_is_byte_identical(client, size):
    data = content(size)
    node_id = await _file(client, data)
    url, opened = await _open(client, node_id)
    assert (opened["status"], opened["size"], opened["slice_size"]) == (
        "FS_XFER_UNDERWAY",
        size,
        32,
    )
    got, last = await _download(client, url)
    assert got == data
    assert last == size // 32  # an exact multiple ends with an empty slice
    closed = await client.delete(url)
    assert closed.json()["status"] == "FS_XFER_OK"
    assert (await client.get(url)).status_code == 404


async def test_slices_outside_the_window_are_409_with_the_expected_position(client):
    node_id = await _file(client, content(1000))
    url, _ = await _open(client, node_id)
    early = await client.get(f"{url}/slices/6")
    assert early.status_code == 409
    body = early.json()
    assert (body["file_status"], body["expected_slice"], body["expected_offset"]) == (
        "FS_WINDOW_ERR",
        0,
        0,
    )
    wrong = await client.post(f"{url}/ack", json={"window": 3, "next_packet": 6})
    assert wrong.status_code == 409
    resend = await client.post(f"{url}/ack", json={"window": 0, "next_packet": 2})
    assert resend.json()["window"] == 0  # a resend keeps the window
    assert (await client.get(f"{url}/slices/2")).status_code == 200
    past = await client.get(f"{url}/slices/99")
    assert past.status_code == 416
    assert past.json()["file_status"] == "FS_SEEK_INVALID"


async def test_random_access_read_in_the_middle(client):
    data = content(1000)
    node_id = await _file(client, data)
    url, opened = await _open(client, node_id, request="open_to_send_ra")
    assert opened["status"] == "FS_SEEK_WAIT"
    assert (await client.get(f"{url}/slices/0")).status_code == 409
    beyond = await client.put(f"{url}/position", json={"rw_ptr": 1001, "rw_length": 10})
    assert beyond.status_code == 416
    assert beyond.json()["file_status"] == "FS_SEEK_INVALID"
    moved = await client.put(f"{url}/position", json={"rw_ptr": 500, "rw_length": 100})
    assert moved.json()["status"] == "FS_XFER_UNDERWAY"
    got, _ = await _download(client, url)
    assert got == data[500:600]
    first = await client.get(f"{url}/slices/0")
    assert first.status_code == 409  # window 0 was acknowledged already


async def test_a_written_file_is_published_atomically_at_close(client, database):
    node_id = (await create(client))["id"]
    opened = await client.post(
        f"/nodes/{node_id}/files/4/sessions",
        json={"request": "open_to_receive", "name": "upload.bin", "window": 2},
    )
    assert opened.status_code == 201, opened.text
    url = opened.headers["location"].removeprefix("/api/v1")
    data = content(100)
    for n in range(4):
        piece = data[n * 32 : (n + 1) * 32]
        written = await client.put(f"{url}/slices/{n}", content=piece, headers=OCTETS)
        assert written.status_code == 200, written.text
        assert written.headers["slice-next"] == str(n + 1)
    assert written.headers["slice-ack"] == "window=1; next_packet=2"
    assert (await client.get(f"/nodes/{node_id}/files/4")).status_code == 404  # not yet
    closed = await client.delete(url)
    assert closed.json()["status"] == "FS_XFER_OK"
    got = await client.get(f"/nodes/{node_id}/files/4")
    assert got.content == data
    assert closed.json()["etag"] == got.headers["etag"].strip('"')


async def test_bad_writes_change_nothing(client, snapshot):
    node_id = (await create(client))["id"]
    opened = await client.post(
        f"/nodes/{node_id}/files/4/sessions", json={"request": "open_to_receive", "name": "w.bin"}
    )
    url = opened.headers["location"].removeprefix("/api/v1")
    before = snapshot()
    skipped = await client.put(f"{url}/slices/1", content=b"x" * 32, headers=OCTETS)
    assert skipped.status_code == 409
    assert skipped.json()["expected_slice"] == 0
    too_big = await client.put(f"{url}/slices/0", content=b"x" * 33, headers=OCTETS)
    assert too_big.status_code == 413
    as_text = await client.put(
        f"{url}/slices/0", content=b"x", headers={"content-type": "text/plain"}
    )
    assert as_text.status_code == 415
    assert snapshot() == before
    await client.put(f"{url}/slices/0", content=b"short", headers=OCTETS)
    after_end = await client.put(f"{url}/slices/1", content=b"more", headers=OCTETS)
    assert after_end.status_code == 409
    discarded = await client.delete(url, params={"discard": "true"})
    assert discarded.status_code == 200
    assert (await client.get(f"/nodes/{node_id}/files/4")).status_code == 404


async def test_an_idle_session_times_out_with_410(client, database):
    node_id = await _file(client, content(100))
    url, opened = await _open(client, node_id, receive_timeout_ms=5000)
    with database.write() as s:
        s.execute(
            update(orm.TransferSession)
            .where(orm.TransferSession.id == opened["session"])
            .values(expires_at=utcnow().replace(year=2000))
        )
    gone = await client.get(f"{url}/slices/0")
    assert gone.status_code == 410
    assert gone.json()["file_status"] == "FS_TIMEOUT_ERR"


async def test_lookup_and_refused_opens(client):
    node_id = await _file(client, content(77), index=3)
    found = await client.post(
        f"/nodes/{node_id}/files/3/sessions", json={"request": "directory_lookup"}
    )
    assert found.status_code == 200
    assert (found.json()["status"], found.json()["size"], found.json()["name"]) == (
        "FS_LOOKUP_OK",
        77,
        "f.bin",
    )
    missing = await client.post(
        f"/nodes/{node_id}/files/9/sessions", json={"request": "directory_lookup"}
    )
    assert (missing.status_code, missing.json()["file_status"]) == (404, "FS_LOOKUP_ERR")
    no_file = await client.post(
        f"/nodes/{node_id}/files/9/sessions", json={"request": "open_to_send"}
    )
    assert (no_file.status_code, no_file.json()["file_status"]) == (404, "FS_OPEN_FAIL")
    ra_write = await client.post(
        f"/nodes/{node_id}/files/3/sessions", json={"request": "open_to_receive_ra", "name": "x"}
    )
    assert (ra_write.status_code, ra_write.json()["file_status"]) == (422, "FS_ACCESS_UNAVAIL")
    generated = await client.post(
        f"/nodes/{node_id}/files/0/sessions", json={"request": "open_to_receive", "name": "x"}
    )
    assert generated.status_code == 409
    too_wide = await client.post(
        f"/nodes/{node_id}/files/3/sessions", json={"request": "open_to_send", "slice_size": 229}
    )
    assert too_wide.status_code == 422
    assert (await client.get(f"/nodes/{node_id}/files/3/sessions/{'0' * 32}")).status_code == 404


async def test_generated_files_can_be_read_by_session(client):
    a = await create(client)
    direct = (await client.get(f"/nodes/{a['id']}/files/0")).content
    url, _ = await _open(client, a["id"], index=0)
    got, _ = await _download(client, url)
    assert got == direct


async def test_long_timed_out_sessions_are_purged_by_the_next_open(client, database):
    node_id = await _file(client, content(100))
    old, _ = await _open(client, node_id)
    recent, _ = await _open(client, node_id)
    with database.write() as s:
        for url, days in ((old, 2), (recent, 0)):
            s.execute(
                update(orm.TransferSession)
                .where(orm.TransferSession.id == url.rsplit("/", 1)[1])
                .values(expires_at=utcnow() - timedelta(days=days, seconds=1))
            )
    await _open(client, node_id)
    assert (await client.get(old)).status_code == 404
    assert (await client.get(recent)).status_code == 410


async def test_a_broken_mesh_written_slice_by_slice_is_not_published(client):
    node_id = (await create(client))["id"]
    opened = await client.post(
        f"/nodes/{node_id}/files/5/sessions",
        json={"request": "open_to_receive", "name": "half.glb", "media_type": "model/gltf-binary"},
    )
    url = opened.headers["location"].removeprefix("/api/v1")
    half = b"glTF" + b"\x02\x00\x00\x00" + b"\x00" * 20  # a header and nothing behind it
    for n, start in enumerate(range(0, len(half) + 1, 32)):
        await client.put(f"{url}/slices/{n}", content=half[start : start + 32], headers=OCTETS)
    refused = await client.delete(url)
    assert refused.status_code == 422
    assert (await client.get(f"/nodes/{node_id}/files/5")).status_code == 404
    assert (await client.get(url)).status_code == 200  # still open: the client may discard it
    assert (await client.delete(url, params={"discard": "true"})).status_code == 200
