"""Meshes in every accepted format are read for their facts; broken or degenerate ones refused."""

import struct

import numpy as np
import pytest
import trimesh

from lom.errors import Invalid
from models3d.validate import inspect_mesh, inspect_upload

BOX = trimesh.creation.box(extents=(0.2, 0.4, 0.6))


def _export(mesh: trimesh.Trimesh, file_type: str) -> bytes:
    if file_type == "gltf":  # one file, its buffer embedded as a data URI
        (data,) = trimesh.exchange.gltf.export_gltf(
            trimesh.Scene(mesh), embed_buffers=True
        ).values()
        return bytes(data)
    data = mesh.export(file_type=file_type)
    return data.encode() if isinstance(data, str) else bytes(data)


@pytest.mark.parametrize("file_type", ["glb", "gltf", "stl", "obj", "ply"])
def test_every_format_gives_bounds_size_units_and_up_axis(file_type):
    facts = inspect_mesh(_export(BOX, file_type), file_type)
    assert facts.format == file_type
    assert np.allclose(facts.bounds, [(-0.1, -0.2, -0.3), (0.1, 0.2, 0.3)], atol=1e-6)
    assert facts.faces == 12
    assert facts.watertight
    if file_type in ("glb", "gltf"):
        assert (facts.units, facts.up_axis) == ("m", "+y")  # glTF says so
    else:
        assert facts.up_axis is None


def _stl(triangles: list[list[tuple[float, float, float]]]) -> bytes:
    out = b"\0" * 80 + struct.pack("<I", len(triangles))
    for tri in triangles:
        out += struct.pack("<3f", 0, 0, 0)
        for v in tri:
            out += struct.pack("<3f", *v)
        out += b"\0\0"
    return out


@pytest.mark.parametrize(
    ("data", "file_type", "says"),
    [
        (b"", "glb", "at least 20 bytes"),
        (_export(BOX, "glb")[:40], "glb", "declares"),
        (b"solid nothing\nendsolid nothing\n", "stl", "no faces"),
        (_stl([[(0, 0, 0), (0, 0, 0), (0, 0, 0)]] * 3), "stl", "degenerate"),
        (_stl([[(0, 0, 0), (1, 1, 1), (2, 2, 2)]]), "stl", "degenerate"),
        (_stl([[(0, 0, 0), (float("nan"), 0, 0), (0, 1, 0)]]), "stl", "not numbers"),
        (b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", "obj", "degenerate"),
        (
            b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            b"property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
            b"end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 -1\n",
            "ply",
            "lacks",
        ),
    ],
)
def test_broken_and_degenerate_meshes_are_refused(data, file_type, says):
    with pytest.raises(Invalid, match=says):
        inspect_mesh(data, file_type)


def test_a_flat_plate_is_a_mesh():
    plate = trimesh.Trimesh(
        vertices=[(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)], faces=[(0, 1, 2), (0, 2, 3)]
    )
    facts = inspect_mesh(_export(plate, "ply"), "ply")
    assert not facts.watertight
    assert facts.bounds[1][2] == 0.0


def test_only_meshes_are_inspected():
    assert inspect_upload(b"not a mesh", "notes.txt", "text/plain") is None
    assert inspect_upload(_export(BOX, "stl"), "part", "model/stl") is not None
