"""glTF 2.0 scenes whose meshes are packed once and whose node transforms change.

A viewer polling a walking robot asks for the same meshes over and over with
new leg transforms.  :class:`SceneTemplate` packs the meshes' vertex and
index buffers (the binary chunk) and the JSON that describes them once;
:meth:`SceneTemplate.glb` then writes only the nodes' translations and
rotations.  Animations (sampled node rotations and translations) are packed
into a binary chunk of their own per call.  bench/mesh.py compares this with
building a trimesh Scene and exporting it per request.

Layout follows the glTF 2.0 specification: little-endian, 4-byte aligned
chunks, POSITION accessors with min and max, indices as unsigned ints, and
+y up: every scene hangs under one root node, :data:`UP_ROOT`, that turns the
z-up frames of the LOM over.  STL, OBJ and PLY keep z up.
"""

from __future__ import annotations

import base64
import math
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import orjson
import trimesh
from numpy.typing import NDArray

from models3d.kinematics import matrix_quaternion, quaternion_matrix

GLB_MAGIC = 0x46546C67  # "glTF"
JSON_CHUNK = 0x4E4F534A  # "JSON"
BIN_CHUNK = 0x004E4942  # "BIN\0"
FLOAT, UNSIGNED_INT = 5126, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
TRIANGLES = 4
GENERATOR = "LOM server models3d"
UP_ROOT = "Z-up"
"""The scene's root node (no node id has capitals, so it never clashes with a member)."""
Z_UP_TO_Y_UP = (-math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))
"""(x, y, z, w): a quarter turn about x taking +z (our up) to +y (glTF's up)."""
NEUTRAL_GREY = (0.7, 0.7, 0.72, 1.0)
"""A part's base colour (RGBA, 0 to 1) when its file's material gives none."""
TRANSFORM_DIGITS = 12
"""Decimal places kept in node transforms: far below 1e-6 m, quaternions unit to 1e-11."""


@dataclass(frozen=True, slots=True)
class Part:
    """A mesh of the scene: its name, its triangles and a base colour (RGBA, 0 to 1)."""

    name: str
    mesh: trimesh.Trimesh
    colour: tuple[float, float, float, float] = NEUTRAL_GREY


@dataclass(frozen=True, slots=True)
class Node:
    """A scene node: a name, the part it draws (if any) and its children's names."""

    name: str
    part: str | None = None
    children: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class Transform:
    """A node's transform as glTF stores it: translation ``(3,)`` and rotation ``(w, x, y, z)``."""

    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

    @staticmethod
    def of(matrix: NDArray[np.float64]) -> Transform:
        """From a ``(4, 4) float`` rigid transform."""
        t = matrix[:3, 3]
        return Transform((float(t[0]), float(t[1]), float(t[2])), matrix_quaternion(matrix))


@dataclass(frozen=True, slots=True)
class Track:
    """One node's sampled motion: times ``(n,)`` in seconds and a transform at each."""

    node: str
    times: Sequence[float]
    transforms: Sequence[Transform]


@dataclass
class SceneTemplate:
    """Meshes packed once; nodes named, parented and drawn; transforms given per call."""

    parts: Sequence[Part]
    nodes: Sequence[Node]
    roots: Sequence[str]
    _json: dict[str, Any] = field(init=False, repr=False)
    _bin: bytes = field(init=False, repr=False)
    _index: dict[str, int] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._index = {n.name: i for i, n in enumerate(self.nodes)}
        part_index = {p.name: i for i, p in enumerate(self.parts)}
        blob = bytearray()
        views: list[dict[str, Any]] = []
        accessors: list[dict[str, Any]] = []
        meshes: list[dict[str, Any]] = []
        materials: list[dict[str, Any]] = []
        for i, part in enumerate(self.parts):
            positions = np.ascontiguousarray(part.mesh.vertices, dtype="<f4")
            indices = np.ascontiguousarray(part.mesh.faces, dtype="<u4").reshape(-1)
            for data, target in ((positions, ARRAY_BUFFER), (indices, ELEMENT_ARRAY_BUFFER)):
                views.append(
                    {
                        "buffer": 0,
                        "byteOffset": len(blob),
                        "byteLength": data.nbytes,
                        "target": target,
                    }
                )
                blob += data.tobytes()
                blob += b"\0" * (-len(blob) % 4)
            accessors.append(
                {
                    "bufferView": 2 * i,
                    "componentType": FLOAT,
                    "count": len(positions),
                    "type": "VEC3",
                    "min": [float(v) for v in positions.min(axis=0)],
                    "max": [float(v) for v in positions.max(axis=0)],
                }
            )
            accessors.append(
                {
                    "bufferView": 2 * i + 1,
                    "componentType": UNSIGNED_INT,
                    "count": len(indices),
                    "type": "SCALAR",
                }
            )
            materials.append(
                {
                    "name": part.name,
                    "pbrMetallicRoughness": {
                        "baseColorFactor": list(part.colour),
                        "metallicFactor": 0.1,
                        "roughnessFactor": 0.6,
                    },
                }
            )
            meshes.append(
                {
                    "name": part.name,
                    "primitives": [
                        {
                            "attributes": {"POSITION": 2 * i},
                            "indices": 2 * i + 1,
                            "material": i,
                            "mode": TRIANGLES,
                        }
                    ],
                }
            )
        nodes = []
        for node in self.nodes:
            entry: dict[str, Any] = {"name": node.name}
            if node.part is not None:
                entry["mesh"] = part_index[node.part]
            if node.children:
                entry["children"] = [self._index[c] for c in node.children]
            nodes.append(entry)
        # glTF is +y up; our frames are +z up: one root turns the whole scene over
        nodes.append(
            {
                "name": UP_ROOT,
                "rotation": list(Z_UP_TO_Y_UP),
                "children": [self._index[r] for r in self.roots],
            }
        )
        self._bin = bytes(blob)
        self._json = {
            "asset": {"version": "2.0", "generator": GENERATOR},
            "scene": 0,
            "scenes": [{"nodes": [len(nodes) - 1]}],
            "nodes": nodes,
            "meshes": meshes,
            "materials": materials,
            "accessors": accessors,
            "bufferViews": views,
            "buffers": [{"byteLength": len(self._bin)}],
        }

    def document(
        self, transforms: Mapping[str, Transform], tracks: Sequence[Track] = ()
    ) -> tuple[dict[str, Any], bytes]:
        """The glTF JSON and its binary buffer, with ``transforms`` on the named nodes."""
        doc = dict(self._json)
        nodes = [dict(n) for n in self._json["nodes"]]
        for name, transform in transforms.items():
            entry = nodes[self._index[name]]
            t, r = transform.translation, transform.rotation
            if any(t):
                entry["translation"] = [round(v, TRANSFORM_DIGITS) for v in t]
            if r != (1.0, 0.0, 0.0, 0.0):
                w, x, y, z = r
                entry["rotation"] = [round(v, TRANSFORM_DIGITS) for v in (x, y, z, w)]
        doc["nodes"] = nodes
        blob = self._bin
        if tracks:
            doc, blob = self._animated(doc, tracks)
        return doc, blob

    def glb(self, transforms: Mapping[str, Transform], tracks: Sequence[Track] = ()) -> bytes:
        """The binary glTF (GLB) with ``transforms`` on the named nodes."""
        doc, blob = self.document(transforms, tracks)
        return pack_glb(doc, blob)

    def gltf(self, transforms: Mapping[str, Transform]) -> bytes:
        """The JSON glTF, its buffer embedded as a data URI."""
        doc, blob = self.document(transforms)
        encoded = base64.b64encode(blob).decode()
        doc["buffers"] = [
            {"byteLength": len(blob), "uri": f"data:application/octet-stream;base64,{encoded}"}
        ]
        return orjson.dumps(doc)

    def _animated(
        self, doc: dict[str, Any], tracks: Sequence[Track]
    ) -> tuple[dict[str, Any], bytes]:
        blob = bytearray(self._bin)
        views = list(doc["bufferViews"])
        accessors = list(doc["accessors"])
        channels: list[dict[str, Any]] = []
        samplers: list[dict[str, Any]] = []

        def add(data: NDArray[np.float32], kind: str, bounds: bool) -> int:
            views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": data.nbytes})
            blob.extend(data.tobytes())
            blob.extend(b"\0" * (-len(blob) % 4))
            accessor: dict[str, Any] = {
                "bufferView": len(views) - 1,
                "componentType": FLOAT,
                "count": len(data),
                "type": kind,
            }
            if bounds:
                accessor["min"] = [float(v) for v in np.atleast_1d(data.min(axis=0))]
                accessor["max"] = [float(v) for v in np.atleast_1d(data.max(axis=0))]
            accessors.append(accessor)
            return len(accessors) - 1

        for track in tracks:
            times = add(np.asarray(track.times, dtype="<f4"), "SCALAR", bounds=True)
            moves = np.asarray([t.translation for t in track.transforms], dtype="<f4")
            turns = np.asarray(
                [(x, y, z, w) for w, x, y, z in (t.rotation for t in track.transforms)],
                dtype="<f4",
            )
            for path, values, kind in (("translation", moves, "VEC3"), ("rotation", turns, "VEC4")):
                output = add(values, kind, bounds=False)
                samplers.append({"input": times, "output": output, "interpolation": "LINEAR"})
                channels.append(
                    {
                        "sampler": len(samplers) - 1,
                        "target": {"node": self._index[track.node], "path": path},
                    }
                )
        doc = {
            **doc,
            "bufferViews": views,
            "accessors": accessors,
            "buffers": [{"byteLength": len(blob)}],
            "animations": [{"name": "recorded", "channels": channels, "samplers": samplers}],
        }
        return doc, bytes(blob)

    def export(self, transforms: Mapping[str, Transform], file_type: str) -> bytes:
        """STL (binary), OBJ or PLY (binary) of :meth:`baked`: one mesh, no scene graph."""
        data = self.baked(transforms).export(file_type=file_type)
        return data.encode() if isinstance(data, str) else bytes(data)

    def baked(self, transforms: Mapping[str, Transform]) -> trimesh.Trimesh:
        """Every drawn node's mesh moved by its global transform, as one mesh (STL, OBJ, PLY)."""
        parts = {p.name: p.mesh for p in self.parts}
        by_name = {n.name: n for n in self.nodes}
        placed: list[trimesh.Trimesh] = []

        def walk(name: str, parent: NDArray[np.float64]) -> None:
            node = by_name[name]
            local = matrix_of(transforms.get(name, Transform()))
            world = parent @ local
            if node.part is not None:
                mesh = parts[node.part].copy()
                mesh.apply_transform(world)
                placed.append(mesh)
            for child in node.children:
                walk(child, world)

        for root in self.roots:
            walk(root, np.eye(4))
        whole = trimesh.util.concatenate(placed)
        if not isinstance(whole, trimesh.Trimesh):
            raise TypeError("the scene draws no mesh")
        return whole


def matrix_of(transform: Transform) -> NDArray[np.float64]:
    """``(4, 4) float`` of a translation and unit rotation."""
    m = np.eye(4)
    m[:3, :3] = quaternion_matrix(transform.rotation)
    m[:3, 3] = transform.translation
    return m


def pack_glb(doc: Mapping[str, Any], blob: bytes) -> bytes:
    """A GLB container: the 12-byte header, the JSON chunk, the binary chunk."""
    text = orjson.dumps(doc)
    text += b" " * (-len(text) % 4)
    blob += b"\0" * (-len(blob) % 4)
    total = 12 + 8 + len(text) + 8 + len(blob)
    return b"".join(
        (
            struct.pack("<III", GLB_MAGIC, 2, total),
            struct.pack("<II", len(text), JSON_CHUNK),
            text,
            struct.pack("<II", len(blob), BIN_CHUNK),
            blob,
        )
    )
