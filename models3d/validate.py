"""Is this upload a mesh trimesh can read?  Checked before anything is stored."""

from __future__ import annotations

import io
import json
import struct
import zipfile

from lom.errors import Invalid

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
)


def check_mesh(data: bytes, file_type: str) -> None:
    """Raise :class:`Invalid` unless ``data`` loads as a mesh with faces."""
    import trimesh  # heavy: only when an upload claims to be a mesh

    try:
        loaded = trimesh.load(io.BytesIO(data), file_type=file_type, process=False)
    except _LOAD_ERRORS as exc:
        raise Invalid(f"not a readable {file_type.upper()} mesh: {exc}", loc=("body",)) from exc
    meshes = list(loaded.geometry.values()) if isinstance(loaded, trimesh.Scene) else [loaded]
    faces = sum(len(getattr(m, "faces", ())) for m in meshes)
    if faces == 0:
        raise Invalid(f"the {file_type.upper()} file holds no faces", loc=("body",))
