"""A node's files, kept like a LonWorks node's virtual disk: index -> file.

Indexes 0 and 1 are the configuration-property template and values,
generated from the control model; further indexes hold meshes, performance
artefacts and uploads.  A file's ``file_info`` name is at most 16
characters, as in SNVT_file_status.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from datetime import datetime
from typing import Annotated, Final, Literal

from pydantic import Field

from lom.errors import Invalid
from lom.types import Model

NAME_LENGTH: Final = 16
"""SNVT_file_status carries the file_info name in char[16]."""
CP_TEMPLATE: Final = 0
CP_VALUES: Final = 1
FIRST_FREE: Final = 2
MAX_INDEX: Final = 65535

_NODE_FILE = re.compile(r"^nodes/(?P<node>[^/?#]+)/files/(?P<index>\d{1,5})$")


def node_file_uri(node_id: str, index: int) -> str:
    """How a stored model refers to a node's file: a reference relative to the API's root,
    so that no stored document depends on where the API is served."""
    return f"nodes/{node_id}/files/{index}"


def node_file_in(uri: str) -> tuple[str, int] | None:
    """(node id, index) of a :func:`node_file_uri` reference; None for any other URI."""
    found = _NODE_FILE.match(uri)
    if found is None or int(found["index"]) > MAX_INDEX:
        return None
    return found["node"], int(found["index"])


"""SNVT_file_req addresses files by an unsigned 16-bit index."""

MEDIA_TYPES: Final = {
    "glb": "model/gltf-binary",
    "gltf": "model/gltf+json",
    "stl": "model/stl",
    "obj": "model/obj",
    "ply": "application/ply",
    "json": "application/json",
    "png": "image/png",
    "jpg": "image/jpeg",
    "txt": "text/plain",
}
MESH_EXTENSIONS: Final = frozenset({"glb", "gltf", "stl", "obj", "ply"})
MESH_MEDIA: Final = {MEDIA_TYPES[e]: e for e in MESH_EXTENSIONS}


def check_name(name: str) -> str:
    """A file_info name: 1 to 16 printable characters, no path separators."""
    if not 1 <= len(name) <= NAME_LENGTH:
        raise Invalid(f"a file name has 1 to {NAME_LENGTH} characters", loc=("name",))
    if any(c in "/\\" or not c.isprintable() for c in name) or name in (".", ".."):
        raise Invalid("a file name has no path separators or control characters", loc=("name",))
    return name


def extension(name: str) -> str:
    return name.rpartition(".")[2].lower() if "." in name else ""


def mesh_format(name: str, media_type: str) -> str | None:
    """The mesh format a file claims by its name or media type, if any."""
    ext = extension(name)
    if ext in MESH_EXTENSIONS:
        return ext
    return MESH_MEDIA.get(media_type)


class MeshFacts(Model):
    """What a stored mesh file is, read from it when it was stored."""

    format: str
    vertices: int
    faces: int
    bounds: Annotated[
        tuple[tuple[float, float, float], tuple[float, float, float]],
        Field(description="Lowest and highest corner, in the file's units"),
    ]
    units: Annotated[
        str | None, Field(description="As the file declares them (glTF: metres); else unknown")
    ] = None
    up_axis: Annotated[
        Literal["+y", "+z"] | None,
        Field(description="The file's up axis: +y for glTF by its specification; else unknown"),
    ] = None
    watertight: bool


Inspector = Callable[[bytes, str, str], MeshFacts | None]
"""(data, name, media type) -> the mesh's facts, None when it is no mesh; raises
Invalid for a mesh that cannot be read or is degenerate."""


class FileInfo(Model):
    """One directory entry, as ``GET /nodes/{id}/files`` lists it."""

    index: Annotated[int, Field(ge=0, le=MAX_INDEX)]
    name: str
    media_type: str
    size: int
    sha256: str
    etag: str
    created_at: datetime
    generated: Annotated[bool, Field(description="Derived from the control model")] = False
    href: Annotated[
        str,
        Field(
            description="Where its bytes are, relative to the API's root: nodes/{id}/files/{index}",
            examples=["nodes/elma-leg-l1/files/2"],
        ),
    ]
    mesh: MeshFacts | None = None


class Directory(Model):
    node: str
    files: list[FileInfo]
