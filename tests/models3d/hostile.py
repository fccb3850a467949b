"""Mesh files asking for much more work than their size: built by hand, a few kB each."""

from __future__ import annotations

import json
import struct
import zlib
from typing import Any

import numpy as np

from models3d import structure


def glb(document: dict[str, Any], binary: bytes) -> bytes:
    """A GLB file of ``document`` and its binary chunk."""
    text = json.dumps(document).encode()
    text += b" " * (-len(text) % 4)
    binary += b"\0" * (-len(binary) % 4)
    body = struct.pack("<II", len(text), structure.JSON_CHUNK) + text
    if binary:
        body += struct.pack("<II", len(binary), structure.BIN_CHUNK) + binary
    return struct.pack("<III", structure.GLB_MAGIC, 2, 12 + len(body)) + body


def triangles(count: int, z: float = 0.0) -> bytes:
    """``count`` separate right triangles (unit legs) stepping along x, as float32 positions."""
    corners = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype="<f4")
    steps = np.arange(count, dtype="<f4")[:, None, None] * np.array([[2, 0, 0]], dtype="<f4")
    placed = corners[None] + steps + np.array([0, 0, z], dtype="<f4")
    return bytes(placed.reshape(-1, 3).astype("<f4").tobytes())


class Builder:
    """A glTF document grown mesh by mesh, with its binary buffer."""

    def __init__(self) -> None:
        self.binary = bytearray()
        self.document: dict[str, Any] = {
            "asset": {"version": "2.0"},
            "buffers": [{"byteLength": 0}],
            "bufferViews": [],
            "accessors": [],
            "meshes": [],
            "nodes": [],
            "scenes": [{"nodes": []}],
            "scene": 0,
        }

    def view(self, data: bytes, **extra: Any) -> int:
        self.document["bufferViews"].append(
            {"buffer": 0, "byteOffset": len(self.binary), "byteLength": len(data), **extra}
        )
        self.binary += data + b"\0" * (-len(data) % 4)
        self.document["buffers"][0]["byteLength"] = len(self.binary)
        return len(self.document["bufferViews"]) - 1

    def accessor(self, view: int, count: int, **extra: Any) -> int:
        self.document["accessors"].append(
            {"bufferView": view, "componentType": 5126, "count": count, "type": "VEC3", **extra}
        )
        return len(self.document["accessors"]) - 1

    def mesh(self, sizes: list[int]) -> int:
        """A mesh of one primitive per entry of ``sizes``, each that many triangles."""
        primitives = []
        for k, size in enumerate(sizes):
            positions = self.accessor(self.view(triangles(size, z=float(k))), 3 * size)
            indices = np.arange(3 * size, dtype="<u4").tobytes()
            index = self.accessor(self.view(indices), 3 * size, componentType=5125, type="SCALAR")
            primitives.append({"attributes": {"POSITION": positions}, "indices": index})
        self.document["meshes"].append({"primitives": primitives})
        return len(self.document["meshes"]) - 1

    def node(self, mesh: int | None = None, children: list[int] | None = None) -> int:
        node: dict[str, Any] = {}
        if mesh is not None:
            node["mesh"] = mesh
        if children:
            node["children"] = children
        self.document["nodes"].append(node)
        return len(self.document["nodes"]) - 1

    def root(self, node: int) -> None:
        self.document["scenes"][0]["nodes"].append(node)

    def glb(self) -> bytes:
        return glb(self.document, bytes(self.binary))


def fan_out(instances: int, size: int = 100) -> bytes:
    """One mesh of ``size`` triangles drawn by ``instances`` nodes."""
    built = Builder()
    mesh = built.mesh([size])
    for _ in range(instances):
        built.root(built.node(mesh))
    return built.glb()


def chain(depth: int) -> bytes:
    """A chain of ``depth`` nested nodes, the last drawing one triangle."""
    built = Builder()
    below = built.node(built.mesh([1]))
    for _ in range(depth - 1):
        below = built.node(children=[below])
    built.root(below)
    return built.glb()


def png_header(width: int, height: int) -> bytes:
    """The start of a PNG (signature and IHDR) declaring ``width`` x ``height``."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 6, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    return (
        b"\x89PNG\r\n\x1a\n"
        + struct.pack(">I", len(ihdr))
        + chunk
        + struct.pack(">I", zlib.crc32(chunk))
    )


def textured(image: bytes) -> bytes:
    """A one-triangle GLB whose material's texture is ``image``."""
    built = Builder()
    built.root(built.node(built.mesh([1])))
    view = built.view(image)
    built.document["images"] = [{"bufferView": view, "mimeType": "image/png"}]
    built.document["textures"] = [{"source": 0}]
    built.document["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
    built.document["meshes"][0]["primitives"][0]["material"] = 0
    return built.glb()


def deep_json(depth: int) -> bytes:
    """A glTF whose ``extras`` nest ``depth`` lists deep."""
    return b'{"asset": {"version": "2.0"}, "extras": ' + b"[" * depth + b"]" * depth + b"}"


def many_corners(corners: int) -> bytes:
    """An OBJ of one face with ``corners`` corners on a circle."""
    angles = np.linspace(0, 2 * np.pi, corners, endpoint=False)
    lines = [f"v {np.cos(a):.6f} {np.sin(a):.6f} 0" for a in angles]
    lines.append("f " + " ".join(str(i + 1) for i in range(corners)))
    return ("\n".join(lines) + "\n").encode()


def interleaved(*, lie: bool = False) -> bytes:
    """Two triangles whose positions share a strided view with normals (``byteStride`` 24).

    With ``lie``, the accessor claims more elements than the view holds at that stride."""
    built = Builder()
    positions = np.frombuffer(triangles(2), dtype="<f4").reshape(-1, 3)
    normals = np.tile(np.array([0, 0, 1], dtype="<f4"), (len(positions), 1))
    rows = np.hstack([positions, normals]).astype("<f4").tobytes()
    view = built.view(rows, byteStride=24)
    count = len(positions) + (3 if lie else 0)
    position = built.accessor(view, count)
    normal = built.accessor(view, len(positions), byteOffset=12)
    index = built.accessor(
        built.view(np.arange(6, dtype="<u4").tobytes()), 6, componentType=5125, type="SCALAR"
    )
    built.document["meshes"].append(
        {"primitives": [{"attributes": {"POSITION": position, "NORMAL": normal}, "indices": index}]}
    )
    built.root(built.node(0))
    return built.glb()
