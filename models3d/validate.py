"""Is this upload a mesh trimesh can read, and what is it?  Checked before anything is stored.

A mesh is refused when it cannot be read, holds no triangles, has
coordinates that are not finite numbers, or is degenerate: every triangle of
zero area, or all of it on a line or a point.  A flat mesh (a floor plate)
is fine.  Before any of that, the file's structure and the work it asks for
are checked (:mod:`models3d.structure`, :mod:`models3d.cost`); all of it
runs in a loader process with a memory bound (:mod:`models3d.loader`).
"""

from __future__ import annotations

import io
import json
import struct
import zipfile
from dataclasses import dataclass
from functools import partial

import numpy as np
from numpy.typing import NDArray

from lom.errors import Invalid
from lom.files import Inspector, MeshFacts, mesh_format
from models3d import cost, kinematics, loader, structure
from models3d.cost import MeshLimits, MeshSettings

AREA_TOL = 1e-12
"""Square metres (or file units) below which a triangle counts as having no area."""
EXTENT_TOL = 1e-9
"""An axis along which the mesh spans less than this is flat."""
Y_UP_TO_Z_UP = kinematics.rotation("x", 90.0)
"""``(4, 4) float``: a glTF file's +y up turned to the LOM's +z up."""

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
    AssertionError,  # trimesh's own checks of accessors (byteStride)
    RecursionError,
)


def inspect_upload(
    data: bytes, name: str, media_type: str, limits: MeshLimits | None = None
) -> MeshFacts | None:
    """The facts of an upload that claims (by name or type) to be a mesh; None otherwise."""
    kind = mesh_format(name, media_type)
    return None if kind is None else inspect_mesh(data, kind, limits)


def inspector(settings: MeshSettings) -> Inspector:
    """:func:`inspect_upload` under the limits of ``settings`` (for the upload routes)."""
    return partial(inspect_upload, limits=MeshLimits.of(settings))


def check_mesh(data: bytes, file_type: str, limits: MeshLimits | None = None) -> None:
    """Raise :class:`Invalid` unless ``data`` is a readable, non-degenerate mesh."""
    inspect_mesh(data, file_type, limits)


def inspect_mesh(data: bytes, file_type: str, limits: MeshLimits | None = None) -> MeshFacts:
    """Bounds, size, units and up axis of a mesh, or :class:`Invalid` saying what is wrong.

    The structure and cost are checked, and the file read, in a loader process
    (:mod:`models3d.loader`) bounded by ``limits``' memory and seconds.
    """
    limits = limits or MeshLimits()
    facts: MeshFacts = loader.run(
        inspect_here, (data, file_type, limits), limits.memory_bytes, limits.seconds
    )
    return facts


@dataclass(frozen=True, slots=True)
class Loaded:
    """A stored mesh as one triangle mesh in the LOM's frame (+z up, the file's units)."""

    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    colour: tuple[float, float, float, float] | None
    """The file's own base colour, when its material gives one."""


def read_mesh(data: bytes, file_type: str, limits: MeshLimits | None = None) -> Loaded:
    """One mesh of the file, its scene's node transforms applied, read in a loader process."""
    limits = limits or MeshLimits()
    loaded: Loaded = loader.run(
        read_here, (data, file_type, limits), limits.memory_bytes, limits.seconds
    )
    return loaded


def _load(data: bytes, file_type: str, limits: MeshLimits) -> object:
    """trimesh's reading of a file whose structure and cost are within ``limits``."""
    import trimesh  # heavy: only when an upload claims to be a mesh

    structure.check(data, file_type)  # counts against bytes, no external URIs
    cost.assess(data, file_type, limits)  # the work it asks for: then load
    try:
        return trimesh.load(io.BytesIO(data), file_type=file_type, process=False)
    except _LOAD_ERRORS as exc:
        raise Invalid(f"not a readable {file_type.upper()} mesh: {exc}", loc=("body",)) from exc


def read_here(data: bytes, file_type: str, limits: MeshLimits) -> Loaded:
    """:func:`read_mesh` in this process (the loader's workers call it)."""
    import trimesh

    loaded = _load(data, file_type, limits)
    mesh = loaded.to_mesh() if isinstance(loaded, trimesh.Scene) else loaded
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise Invalid("the mesh file holds no triangles", loc=("localisation",))
    if file_type in ("glb", "gltf"):
        mesh.apply_transform(Y_UP_TO_Z_UP)  # glTF is +y up, the LOM's frames +z
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    return Loaded(vertices, np.asarray(mesh.faces, dtype=np.int64), _colour(mesh))


def _colour(mesh: object) -> tuple[float, float, float, float] | None:
    visual = getattr(mesh, "visual", None)
    material = getattr(visual, "material", None)
    factor = getattr(material, "baseColorFactor", None)
    if factor is not None and len(factor) == 4:
        scale = 255.0 if max(factor) > 1 else 1.0
        r, g, b, a = (float(c) / scale for c in factor)
        return (r, g, b, a)
    return None


def inspect_here(data: bytes, file_type: str, limits: MeshLimits) -> MeshFacts:
    """:func:`inspect_mesh` in this process (the loader's workers call it)."""
    import trimesh

    label = file_type.upper()
    loaded = _load(data, file_type, limits)
    try:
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
