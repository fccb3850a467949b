"""tus 1.0.0 uploads: creation, resumable appends, checksums, termination, expiry."""

import base64
import hashlib
from datetime import timedelta

import pytest
import trimesh
from sqlalchemy import update

from storage import orm
from storage.types import utcnow
from tests.factories import create, problem_fields

pytestmark = pytest.mark.anyio
TUS = {"Tus-Resumable": "1.0.0"}
CHUNK = {**TUS, "content-type": "application/offset+octet-stream"}
DATA = bytes((i * 13) % 256 for i in range(100))


def meta(**values: str) -> str:
    return ",".join(f"{k} {base64.b64encode(v.encode()).decode()}" for k, v in values.items())


async def _create(client, node_id, length=len(DATA), **metadata):
    response = await client.post(
        f"/nodes/{node_id}/uploads",
        headers={**TUS, "Upload-Length": str(length), "Upload-Metadata": meta(**metadata)},
    )
    return response


async def _patch(client, url, offset, data, **headers):
    return await client.patch(
        url, content=data, headers={**CHUNK, "Upload-Offset": str(offset), **headers}
    )


def sha1(data: bytes) -> str:
    return "sha1 " + base64.b64encode(hashlib.sha1(data).digest()).decode()


async def test_capabilities(client):
    a = await create(client)
    response = await client.options(f"/nodes/{a['id']}/uploads")
    assert response.status_code == 204
    assert response.headers["tus-version"] == "1.0.0"
    assert set(response.headers["tus-extension"].split(",")) == {
        "creation",
        "checksum",
        "termination",
        "expiration",
    }
    assert response.headers["tus-checksum-algorithm"] == "sha1,sha256"


async def test_upload_in_chunks_with_checksums_publishes_the_file(client):
    a = await create(client)
    created = await _create(client, a["id"], filename="data.bin", index="6")
    assert created.status_code == 201, created.text
    assert created.headers["lom-file-index"] == "6"
    assert "upload-expires" in created.headers
    url = created.headers["location"].removeprefix("/api/v1")
    head = await client.head(url, headers=TUS)
    assert (head.headers["upload-offset"], head.headers["cache-control"]) == ("0", "no-store")
    for offset in range(0, len(DATA), 32):
        piece = DATA[offset : offset + 32]
        algo = (
            sha1(piece)
            if offset % 64 == 0
            else "sha256 " + base64.b64encode(hashlib.sha256(piece).digest()).decode()
        )
        done = await _patch(client, url, offset, piece, **{"Upload-Checksum": algo})
        assert done.status_code == 204, done.text
        assert done.headers["upload-offset"] == str(offset + len(piece))
    got = await client.get(f"/nodes/{a['id']}/files/6")
    assert got.content == DATA


async def test_a_finished_upload_answers_head_until_it_is_forgotten(client, snapshot):
    a = await create(client)
    url = (await _create(client, a["id"], filename="d.bin", index="5")).headers["location"]
    url = url.removeprefix("/api/v1")
    assert (await _patch(client, url, 0, DATA)).status_code == 204
    before = snapshot()
    assert before["upload_chunks"] == []  # the bytes live in the file now
    # the client lost the answer to its last PATCH: HEAD says the upload is complete
    head = await client.head(url, headers=TUS)
    assert (head.status_code, head.headers["upload-offset"]) == (200, str(len(DATA)))
    again = await _patch(client, url, 0, DATA)
    assert (again.status_code, again.json()["upload_offset"]) == (409, len(DATA))
    assert again.headers["tus-resumable"] == "1.0.0"
    empty = await _patch(client, url, len(DATA), b"")
    assert (empty.status_code, empty.headers["upload-offset"]) == (204, str(len(DATA)))
    assert (await _patch(client, url, len(DATA), b"x")).status_code == 413
    assert snapshot() == before
    assert (await client.delete(url, headers=TUS)).status_code == 204
    assert (await client.head(url, headers=TUS)).status_code == 404
    assert (await client.get(f"/nodes/{a['id']}/files/5")).content == DATA


async def test_an_upload_of_no_bytes_is_published_at_creation(client, snapshot):
    a = await create(client)
    created = await _create(client, a["id"], length=0, filename="empty.txt", index="4")
    assert (created.status_code, created.headers["upload-offset"]) == (201, "0")
    got = await client.get(f"/nodes/{a['id']}/files/4")
    assert (got.status_code, got.content) == (200, b"")
    before = snapshot()
    mesh = await _create(client, a["id"], length=0, filename="empty.glb", index="5")
    assert mesh.status_code == 422
    assert mesh.headers["tus-resumable"] == "1.0.0"
    assert snapshot() == before


async def test_long_expired_uploads_are_purged_by_the_next_creation(client, database):
    a = await create(client)
    old = (await _create(client, a["id"], filename="old.bin")).headers["location"]
    recent = (await _create(client, a["id"], filename="new.bin")).headers["location"]
    with database.write() as s:
        for url, days in ((old, 2), (recent, 0)):
            s.execute(
                update(orm.Upload)
                .where(orm.Upload.id == url.rsplit("/", 1)[1])
                .values(expires_at=utcnow() - timedelta(days=days, seconds=1))
            )
    await _create(client, a["id"], filename="next.bin")
    assert (await client.head(old.removeprefix("/api/v1"), headers=TUS)).status_code == 404
    assert (await client.head(recent.removeprefix("/api/v1"), headers=TUS)).status_code == 410


async def test_without_an_index_the_next_free_one_is_used(client):
    a = await create(client)
    created = await _create(client, a["id"], filename="x.bin")
    assert created.headers["lom-file-index"] == "2"


async def test_offset_conflicts_and_bad_checksums_leave_the_upload_unchanged(client):
    a = await create(client)
    url = (
        (await _create(client, a["id"], filename="d.bin"))
        .headers["location"]
        .removeprefix("/api/v1")
    )
    await _patch(client, url, 0, DATA[:10])
    stale = await _patch(client, url, 0, DATA[:10])
    assert stale.status_code == 409
    assert problem_fields(stale) == ["Upload-Offset"]
    wrong = await _patch(client, url, 10, DATA[10:20], **{"Upload-Checksum": sha1(b"other")})
    assert wrong.status_code == 460
    unknown = await _patch(client, url, 10, DATA[10:20], **{"Upload-Checksum": "md5 AAAA"})
    assert unknown.status_code == 400
    as_text = await client.patch(
        url,
        content=DATA[10:20],
        headers={**TUS, "content-type": "text/plain", "Upload-Offset": "10"},
    )
    assert as_text.status_code == 415
    too_much = await _patch(client, url, 10, b"x" * 200)
    assert too_much.status_code == 413
    assert (await client.head(url, headers=TUS)).headers["upload-offset"] == "10"
    # tus asks for the header on every response, refusals included
    for refusal in (stale, wrong, unknown, as_text, too_much):
        assert refusal.headers["tus-resumable"] == "1.0.0"
    missing = await client.head(url[:-1] + ("0" if url[-1] != "0" else "1"), headers=TUS)
    assert (missing.status_code, missing.headers["tus-resumable"]) == (404, "1.0.0")


async def test_protocol_and_metadata_errors(client, snapshot):
    a = await create(client)
    before = snapshot()
    no_version = await client.post(f"/nodes/{a['id']}/uploads", headers={"Upload-Length": "5"})
    assert no_version.status_code == 412
    assert no_version.headers["tus-version"] == "1.0.0"
    assert (await _create(client, a["id"], filename="../x")).status_code == 422
    assert (await _create(client, a["id"])).status_code == 422
    assert (await _create(client, a["id"], filename="x", index="0")).status_code == 409
    assert (await _create(client, a["id"], filename="x", index="nine")).status_code == 422
    huge = await _create(client, a["id"], length=10**12, filename="x")
    assert huge.status_code == 413
    bad_length = await client.post(
        f"/nodes/{a['id']}/uploads", headers={**TUS, "Upload-Length": "-1"}
    )
    assert bad_length.status_code == 400
    assert (await _create(client, "nobody", filename="x")).status_code == 404
    assert snapshot() == before


async def test_a_broken_mesh_is_refused_at_the_last_chunk_and_discarded(client, snapshot):
    a = await create(client)
    glb = trimesh.creation.box().export(file_type="glb")
    broken = glb[: len(glb) // 2] + b"\0" * (len(glb) - len(glb) // 2)
    url = (
        (await _create(client, a["id"], length=len(broken), filename="leg.glb"))
        .headers["location"]
        .removeprefix("/api/v1")
    )
    before = snapshot()
    refused = await _patch(client, url, 0, broken)
    assert refused.status_code == 422
    assert (await client.head(url, headers=TUS)).status_code == 404
    assert (await client.get(f"/nodes/{a['id']}/files/2")).status_code == 404
    after = snapshot()
    assert after["node_files"] == before["node_files"]
    assert after["uploads"] == []


async def test_termination_and_expiry(client, database):
    a = await create(client)
    first = (await _create(client, a["id"], filename="a.bin")).headers["location"]
    gone = first.removeprefix("/api/v1")
    assert (await client.delete(gone, headers=TUS)).status_code == 204
    assert (await client.head(gone, headers=TUS)).status_code == 404
    second = (await _create(client, a["id"], filename="b.bin")).headers["location"]
    with database.write() as s:
        s.execute(update(orm.Upload).values(expires_at=utcnow().replace(year=2000)))
    expired = await _patch(client, second.removeprefix("/api/v1"), 0, DATA)
    assert expired.status_code == 410
