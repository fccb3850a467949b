"""Node files: directory, downloads with byte ranges, plain uploads, mesh checks."""

import hashlib

import pytest
import trimesh

from tests.conftest import api_client
from tests.factories import block, create, nv, problem_fields

pytestmark = pytest.mark.anyio
DATA = bytes(range(256)) * 4  # 1,024 bytes
OCTETS = "application/octet-stream"


@pytest.fixture
def glb() -> bytes:
    return trimesh.creation.box(extents=(0.1, 0.2, 0.3)).export(file_type="glb")


async def _put(
    client, node_id, index, data, name="data.bin", content_type="application/octet-stream"
):
    return await client.put(
        f"/nodes/{node_id}/files/{index}",
        params={"name": name},
        content=data,
        headers={"content-type": content_type},
    )


async def test_directory_has_the_generated_cp_files_and_uploads(client):
    a = await create(
        client,
        blocks=[
            block(
                "b",
                nv("nviX"),
                configuration_properties=[{"name": "cpRate", "type": "UCPT_rate", "value": 7}],
            )
        ],
    )
    stored = await _put(client, a["id"], 5, DATA)
    assert stored.status_code == 200, stored.text
    assert stored.json()["sha256"] == hashlib.sha256(DATA).hexdigest()
    listing = (await client.get(f"/nodes/{a['id']}/files")).json()
    assert [(f["index"], f["name"], f["generated"]) for f in listing["files"]] == [
        (0, "cp-template", True),
        (1, "cp-values", True),
        (5, "data.bin", False),
    ]
    values = await client.get(f"/nodes/{a['id']}/files/1")
    assert values.json()["values"] == {"b.cpRate": 7}
    assert values.headers["etag"] == f'"{listing["files"][1]["etag"]}"'


async def test_whole_download_and_validators(client):
    a = await create(client)
    await _put(client, a["id"], 2, DATA)
    got = await client.get(f"/nodes/{a['id']}/files/2")
    assert got.status_code == 200
    assert got.content == DATA
    assert got.headers["accept-ranges"] == "bytes"
    assert got.headers["etag"] == f'"sha256:{hashlib.sha256(DATA).hexdigest()}"'
    assert got.headers["content-length"] == "1024"
    again = await client.get(
        f"/nodes/{a['id']}/files/2", headers={"If-None-Match": got.headers["etag"]}
    )
    assert again.status_code == 304
    head = await client.head(f"/nodes/{a['id']}/files/2", headers={"Range": "bytes=0-9"})
    assert (head.status_code, head.headers["content-length"], head.content) == (200, "1024", b"")


@pytest.mark.parametrize(
    ("header", "start", "stop"),
    [
        ("bytes=0-31", 0, 32),
        ("bytes=1000-", 1000, 1024),
        ("bytes=-24", 1000, 1024),
        ("bytes=100-5000", 100, 1024),
        ("bytes=60-70", 60, 71),  # crosses a 64-byte chunk row
    ],
)
async def test_single_ranges(client, header, start, stop):
    a = await create(client)
    await _put(client, a["id"], 2, DATA)
    got = await client.get(f"/nodes/{a['id']}/files/2", headers={"Range": header})
    assert got.status_code == 206
    assert got.content == DATA[start:stop]
    assert got.headers["content-range"] == f"bytes {start}-{stop - 1}/1024"


async def test_multiple_ranges_are_merged_into_multipart(client):
    a = await create(client)
    await _put(client, a["id"], 2, DATA)
    got = await client.get(
        f"/nodes/{a['id']}/files/2", headers={"Range": "bytes=0-9, 5-19, 500-509, -4"}
    )
    assert got.status_code == 206
    media = got.headers["content-type"]
    assert media.startswith("multipart/byteranges; boundary=")
    boundary = media.split("boundary=")[1]
    parts = got.content.split(f"--{boundary}".encode())[1:-1]
    bodies = [p.split(b"\r\n\r\n", 1)[1][:-2] for p in parts]
    assert bodies == [DATA[0:20], DATA[500:510], DATA[1020:]]
    assert b"Content-Range: bytes 0-19/1024" in parts[0]
    assert int(got.headers["content-length"]) == len(got.content)


@pytest.mark.parametrize("header", ["bytes=2000-", "bytes=5-2", "bytes=abc", "bytes=-0", "bytes="])
async def test_unsatisfiable_and_malformed_ranges_are_416(client, header):
    a = await create(client)
    await _put(client, a["id"], 2, DATA)
    got = await client.get(f"/nodes/{a['id']}/files/2", headers={"Range": header})
    assert got.status_code == 416
    assert got.headers["content-range"] == "bytes */1024"
    assert got.headers["content-type"].startswith("application/problem+json")


async def test_other_units_and_too_many_ranges_get_the_whole_file(client):
    a = await create(client)
    await _put(client, a["id"], 2, DATA)
    other = await client.get(f"/nodes/{a['id']}/files/2", headers={"Range": "items=0-3"})
    assert (other.status_code, other.content) == (200, DATA)
    many = ",".join(f"{i * 10}-{i * 10 + 1}" for i in range(40))
    lots = await client.get(f"/nodes/{a['id']}/files/2", headers={"Range": f"bytes={many}"})
    assert (lots.status_code, lots.content) == (200, DATA)


async def test_if_range_honours_the_range_only_for_the_current_file(client):
    a = await create(client)
    first = await _put(client, a["id"], 2, DATA)
    tag = f'"{first.json()["etag"]}"'
    same = await client.get(
        f"/nodes/{a['id']}/files/2", headers={"Range": "bytes=0-3", "If-Range": tag}
    )
    assert same.status_code == 206
    await _put(client, a["id"], 2, DATA[::-1])
    changed = await client.get(
        f"/nodes/{a['id']}/files/2", headers={"Range": "bytes=0-3", "If-Range": tag}
    )
    assert (changed.status_code, changed.content) == (200, DATA[::-1])
    weak = await client.get(
        f"/nodes/{a['id']}/files/2", headers={"Range": "bytes=0-3", "If-Range": "W/" + tag}
    )
    assert weak.status_code == 200


async def test_identical_content_is_stored_once(client, database):
    from sqlalchemy import func, select

    from storage import orm

    a = await create(client)
    b = await create(client)
    await _put(client, a["id"], 2, DATA)
    await _put(client, b["id"], 3, DATA)
    with database.read() as s:
        assert s.scalar(select(func.count()).select_from(orm.Blob)) == 1


async def test_a_valid_mesh_is_kept_with_its_media_type(client, glb):
    a = await create(client)
    stored = await _put(client, a["id"], 2, glb, name="leg.glb")
    assert stored.status_code == 200, stored.text
    assert stored.json()["media_type"] == "model/gltf-binary"
    got = await client.get(f"/nodes/{a['id']}/files/2")
    assert got.headers["content-type"] == "model/gltf-binary"
    assert got.content == glb


@pytest.mark.parametrize(
    ("name", "content_type", "mangle"),
    [
        ("leg.glb", "application/octet-stream", lambda b: b[: len(b) // 2]),
        ("leg.bin", "model/gltf-binary", lambda b: b"glTF" + b"\x00" * 20),
        ("leg.stl", "application/octet-stream", lambda b: b"solid nothing\nendsolid\n"),
        ("leg.obj", "application/octet-stream", lambda b: b"# no faces at all\n"),
    ],
)
async def test_a_broken_mesh_stores_nothing(client, snapshot, glb, name, content_type, mangle):
    a = await create(client)
    before = snapshot()
    response = await _put(client, a["id"], 2, mangle(glb), name=name, content_type=content_type)
    assert response.status_code == 422, response.text
    assert problem_fields(response) == ["body"]
    assert snapshot() == before


@pytest.mark.parametrize("name", ["../etc", "a/b", "a\\b", "tab\there", "x" * 17, ".."])
async def test_bad_file_names_are_refused(client, snapshot, name):
    a = await create(client)
    before = snapshot()
    response = await _put(client, a["id"], 2, DATA, name=name)
    assert response.status_code == 422
    assert problem_fields(response) == ["name"]
    assert snapshot() == before


async def test_generated_files_are_read_only_and_unknown_ones_404(client, snapshot):
    a = await create(client)
    before = snapshot()
    assert (await _put(client, a["id"], 0, DATA)).status_code == 409
    assert (await client.delete(f"/nodes/{a['id']}/files/1")).status_code == 409
    assert (await client.get(f"/nodes/{a['id']}/files/9")).status_code == 404
    assert (await client.get("/nodes/nobody/files/2")).status_code == 404
    assert (await client.get(f"/nodes/{a['id']}/files/70000")).status_code == 422
    assert snapshot() == before


async def test_too_large_a_body_is_413(app_with, admin_token, snapshot):
    async with api_client(app_with(max_file_bytes=100), admin_token) as client:
        a = await create(client)
        before = snapshot()
        response = await _put(client, a["id"], 2, DATA)
    assert response.status_code == 413
    assert response.headers["content-type"].startswith("application/problem+json")
    assert snapshot() == before


async def test_delete_then_404(client):
    a = await create(client)
    await _put(client, a["id"], 2, DATA)
    assert (await client.delete(f"/nodes/{a['id']}/files/2")).status_code == 204
    assert (await client.get(f"/nodes/{a['id']}/files/2")).status_code == 404
    assert (await client.delete(f"/nodes/{a['id']}/files/2")).status_code == 404


def test_filesystem_backend_reads_ranges(tmp_path, session):
    from storage.files.blobs import FilesystemBlobs

    blobs = FilesystemBlobs(tmp_path, chunk_bytes=100)
    digest = blobs.put(session, DATA)
    assert blobs.path(digest).read_bytes() == DATA
    assert b"".join(blobs.read(session, digest, 90, 310)) == DATA[90:310]
    assert blobs.put(session, DATA) == digest  # the same bytes are stored once


@pytest.mark.parametrize(
    ("name", "file_type", "up"),
    [
        ("p.glb", "glb", "+y"),
        ("p.stl", "stl", None),
        ("p.ply", "ply", None),
        ("p.obj", "obj", None),
    ],
)
async def test_any_mesh_is_kept_with_its_bounds_units_and_up_axis(client, name, file_type, up):
    a = await create(client)
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    data = box.export(file_type=file_type)
    data = data.encode() if isinstance(data, str) else data
    stored = await _put(client, a["id"], 3, data, name=name)
    assert stored.status_code == 200, stored.text
    facts = stored.json()["mesh"]
    assert facts["bounds"] == [[-0.5, -1.0, -1.5], [0.5, 1.0, 1.5]]
    assert (facts["format"], facts["up_axis"], facts["watertight"]) == (file_type, up, True)
    listed = (await client.get(f"/nodes/{a['id']}/files")).json()["files"]
    assert next(f for f in listed if f["index"] == 3)["mesh"] == facts
    plain = await _put(client, a["id"], 4, b"just text", name="notes.txt")
    assert plain.json()["mesh"] is None


async def test_a_degenerate_mesh_stores_nothing(client, snapshot):
    a = await create(client)
    before = snapshot()
    line = b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n"
    refused = await _put(client, a["id"], 3, line, name="line.obj")
    assert refused.status_code == 422
    assert "degenerate" in refused.json()["detail"]
    assert snapshot() == before


@pytest.mark.parametrize(
    ("name", "make", "said"),
    [
        ("big.glb", lambda g: g[:8] + b"\xf0\xff\xff\xff" + g[12:], "declares 4294967280 bytes"),
        (
            "peek.gltf",
            lambda g: (
                b'{"asset": {"version": "2.0"}, "buffers": '
                b'[{"uri": "file:///etc/passwd", "byteLength": 10}]}'
            ),
            "never a file or another server",
        ),
        (
            "huge.ply",
            lambda g: (
                b"ply\nformat binary_little_endian 1.0\nelement vertex 999999999\n"
                b"property double x\nend_header\n" + b"\0" * 16
            ),
            "the file has 16",
        ),
    ],
)
async def test_a_hostile_mesh_is_refused_and_stores_nothing(
    client, snapshot, glb, name, make, said
):
    a = await create(client)
    before = snapshot()
    response = await _put(client, a["id"], 2, make(glb), name=name)
    assert response.status_code == 422, response.text
    assert said in response.json()["detail"]
    assert problem_fields(response) == ["body"]
    assert snapshot() == before
