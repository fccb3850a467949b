"""Hostile mesh files are refused from their structure alone, before a loader trusts them."""

import base64
import json
import struct

import pytest
import trimesh

from lom.errors import Invalid
from models3d import structure
from models3d.validate import inspect_mesh
from sim_bridge import elma


def glb_parts(data: bytes) -> tuple[dict, bytes]:
    (json_len,) = struct.unpack_from("<I", data, 12)
    document = json.loads(data[20 : 20 + json_len])
    (bin_len,) = struct.unpack_from("<I", data, 20 + json_len)
    return document, data[28 + json_len : 28 + json_len + bin_len]


def glb_from(document: dict, binary: bytes) -> bytes:
    text = json.dumps(document).encode()
    text += b" " * (-len(text) % 4)
    binary += b"\0" * (-len(binary) % 4)
    body = struct.pack("<II", len(text), structure.JSON_CHUNK) + text
    body += struct.pack("<II", len(binary), structure.BIN_CHUNK) + binary
    return struct.pack("<III", structure.GLB_MAGIC, 2, 12 + len(body)) + body


@pytest.fixture(scope="module")
def box_glb():
    return trimesh.creation.box().export(file_type="glb")


def edited(glb, change):
    document, binary = glb_parts(glb)
    change(document)
    return glb_from(document, binary)


def embedded_gltf(glb, uri=None):
    document, binary = glb_parts(glb)
    document["buffers"][0]["uri"] = uri or (
        "data:application/octet-stream;base64," + base64.b64encode(binary).decode()
    )
    return json.dumps(document).encode()


HOSTILE = {
    "truncated GLB": ("glb", lambda g: g[: len(g) // 2], "declares"),
    "wrong magic": ("glb", lambda g: b"glTX" + g[4:], "'glTF'"),
    "version 1": ("glb", lambda g: g[:4] + struct.pack("<I", 1) + g[8:], "version 1"),
    "a header declaring 4 GB": (
        "glb",
        lambda g: g[:8] + struct.pack("<I", 0xFFFFFFF0) + g[12:],
        "declares 4294967280 bytes",
    ),
    "a chunk declaring 2 GB": (
        "glb",
        lambda g: g[:12] + struct.pack("<I", 0x7FFFFFF0) + g[16:],
        "declares 2147483632 bytes",
    ),
    "an accessor of a billion elements": (
        "glb",
        lambda g: edited(g, lambda d: d["accessors"][0].update(count=10**9)),
        "1000000000 elements",
    ),
    "a view past its buffer": (
        "glb",
        lambda g: edited(g, lambda d: d["bufferViews"][0].update(byteOffset=10**9)),
        "past its buffer",
    ),
    "a buffer bigger than its chunk": (
        "glb",
        lambda g: edited(g, lambda d: d["buffers"][0].update(byteLength=10**9)),
        "declares 1000000000 bytes",
    ),
    "a GLB buffer with a file URI": (
        "glb",
        lambda g: edited(g, lambda d: d["buffers"][0].update(uri="file:///etc/passwd")),
        "file:///etc/passwd",
    ),
    "a glTF buffer at file://": (
        "gltf",
        lambda g: embedded_gltf(g, "file:///etc/passwd"),
        "never a file or another server",
    ),
    "a glTF buffer at a relative path": (
        "gltf",
        lambda g: embedded_gltf(g, "../../../etc/shadow"),
        "../../../etc/shadow",
    ),
    "a glTF buffer on another server": (
        "gltf",
        lambda g: embedded_gltf(g, "http://169.254.169.254/latest/meta-data"),
        "another server",
    ),
    "a glTF image on another server": (
        "gltf",
        lambda g: json.dumps(
            {**json.loads(embedded_gltf(g)), "images": [{"uri": "https://example.com/t.png"}]}
        ).encode(),
        "images[0]",
    ),
    "a glTF that is not JSON": ("gltf", lambda g: b"{not json", "does not parse"),
    "a PLY header of a billion vertices": (
        "ply",
        lambda g: (
            b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000\n"
            b"property float x\nproperty float y\nproperty float z\nend_header\n" + b"\0" * 64
        ),
        "at least 12000000000 bytes",
    ),
    "an ASCII PLY of a billion lines": (
        "ply",
        lambda g: (
            b"ply\nformat ascii 1.0\nelement vertex 1000000000\nproperty float x\nend_header\n0\n"
        ),
        "1000000000 lines",
    ),
    "a negative PLY count": (
        "ply",
        lambda g: b"ply\nformat ascii 1.0\nelement vertex -5\nend_header\n",
        "negative",
    ),
    "an OBJ of more faces than allowed": (
        "obj",
        lambda g: b"v 0 0 0\nv 1 0 0\nv 0 1 0\n" + b"f 1 2 3\n" * (structure.OBJ_MAX_ELEMENTS + 1),
        f"{structure.OBJ_MAX_ELEMENTS + 1} faces",
    ),
    "an OBJ face past its vertices": (
        "obj",
        lambda g: b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99999999999\n",
        "out of bounds",
    ),
    "a binary STL of a billion triangles": (
        "stl",
        lambda g: b"\0" * 80 + struct.pack("<I", 10**9) + b"\0" * 100,
        "1000000000 triangles",
    ),
}


@pytest.mark.parametrize("case", list(HOSTILE))
def test_a_hostile_file_is_refused_saying_why(box_glb, case):
    file_type, make, said = HOSTILE[case]
    with pytest.raises(Invalid) as refused:
        inspect_mesh(make(box_glb), file_type)
    assert said in refused.value.message
    assert refused.value.issues[0].loc == ("body",)


def test_honest_files_pass(box_glb):
    box = trimesh.creation.box()
    structure.check(box_glb, "glb")
    structure.check(embedded_gltf(box_glb), "gltf")
    structure.check(box.export(file_type="ply"), "ply")
    structure.check(box.export(file_type="ply", encoding="ascii"), "ply")
    structure.check(box.export(file_type="stl"), "stl")
    structure.check(box.export(file_type="stl_ascii").encode(), "stl")
    structure.check(box.export(file_type="obj").encode(), "obj")
    for _, data in elma.meshes().values():  # what the server itself writes
        structure.check(data, "glb")
    assert inspect_mesh(embedded_gltf(box_glb), "gltf").faces == 12
