"""Is this upload a mesh trimesh can read, and what is it?  Checked before anything is stored.

A mesh is refused when it cannot be read, holds no triangles, has
coordinates that are not finite numbers, or is degenerate: every triangle of
zero area, or all of it on a line or a point.  A flat mesh (a floor plate)
is fine.
"""

from __future__ import annotations

import io
import json
import struct
import zipfile

import numpy as np

from lom.errors import Invalid
from lom.files import MeshFacts, mesh_format
from models3d import structure

AREA_TOL = 1e-12
"""Square metres (or file units) below which a triangle counts as having no area."""
EXTENT_TOL = 1e-9
"""An axis along which the mesh spans less than this is flat."""

# what trimesh's loaders raise on truncated or corrupt input
_LOAD_ERRORS = (
    ValueError,
    KeyError,
    IndexError,
    TypeError,
    AttributeError,
    struct.error,
    UnicodeDecodeError,
    json.JSONDecodeError,
    zipfile.BadZipFile,
    EOFError,
    NotImplementedError,
    OverflowError,
    UnboundLocalError,  # trimesh's GLB reader on some truncated files
)


def inspect_upload(data: bytes, name: str, media_type: str) -> MeshFacts | None:
    """The facts of an upload that claims (by name or type) to be a mesh; None otherwise."""
    kind = mesh_format(name, media_type)
    return None if kind is None else inspect_mesh(data, kind)


def check_mesh(data: bytes, file_type: str) -> None:
    """Raise :class:`Invalid` unless ``data`` is a readable, non-degenerate mesh."""
    inspect_mesh(data, file_type)


def inspect_mesh(data: bytes, file_type: str) -> MeshFacts:
    """Bounds, size, units and up axis of a mesh, or :class:`Invalid` saying what is wrong."""
    import trimesh  # heavy: only when an upload claims to be a mesh

    label = file_type.upper()
    structure.check(data, file_type)  # counts against bytes, no external URIs: then load
    try:
        loaded = trimesh.load(io.BytesIO(data), file_type=file_type, process=False)
        if isinstance(loaded, trimesh.Scene):
            meshes = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)]
        else:
            meshes = [loaded] if isinstance(loaded, trimesh.Trimesh) else []
    except _LOAD_ERRORS as exc:
        raise Invalid(f"not a readable {label} mesh: {exc}", loc=("body",)) from exc
    faces = sum(len(m.faces) for m in meshes)
    if faces == 0:
        raise Invalid(f"the {label} file holds no faces", loc=("body",))
    for m in meshes:
        indices = np.asarray(m.faces)
        if indices.size and (indices.min() < 0 or indices.max() >= len(m.vertices)):
            raise Invalid(f"the {label} file has faces naming vertices it lacks", loc=("body",))
    vertices = np.concatenate([m.vertices for m in meshes])
    if not np.isfinite(vertices).all():
        raise Invalid(f"the {label} file has coordinates that are not numbers", loc=("body",))
    area = sum(float(m.area_faces.sum()) for m in meshes)
    if area <= AREA_TOL:
        raise Invalid(f"the {label} mesh is degenerate: no triangle has an area", loc=("body",))
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    if int(np.sum(high - low > EXTENT_TOL)) < 2:
        raise Invalid(f"the {label} mesh is degenerate: it lies on a line", loc=("body",))
    gltf = file_type in ("glb", "gltf")
    units = getattr(loaded, "units", None)
    return MeshFacts(
        format=file_type,
        vertices=len(vertices),
        faces=faces,
        bounds=(
            (float(low[0]), float(low[1]), float(low[2])),
            (float(high[0]), float(high[1]), float(high[2])),
        ),
        units="m" if gltf else (str(units) if units else None),
        up_axis="+y" if gltf else None,
        watertight=all(_closed(m) for m in meshes),
    )


def _closed(mesh: object) -> bool:
    """Watertight once coincident vertices are merged (STL repeats every corner)."""
    import trimesh

    assert isinstance(mesh, trimesh.Trimesh)
    merged = mesh.copy()
    merged.merge_vertices()
    return bool(merged.is_watertight)
