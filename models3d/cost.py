"""What loading a mesh would cost, measured from its structure before any loader runs.

A few hundred bytes of glTF can ask for a lot of work: one mesh drawn by
thousands of nodes, a node chain thousands deep, a texture header declaring
a hundred megapixels.  Here the cost is counted from the file's own tables
(triangles after instancing, nodes, depth, primitives, texture pixels; an
OBJ's corners per face) and compared with limits, so a file over them is
refused with the limit's setting and the measured value before it is read.

Counting follows every path from a scene's roots: a node reached twice (the
glTF rules forbid it, loaders differ) is counted twice, which can only
over-count.  Counts are Python integers, so a fan-out cannot overflow them.
"""

from __future__ import annotations

import base64
import re
import struct
from dataclasses import dataclass
from typing import Any, Final, Protocol

from lom.errors import Invalid, LimitExceeded
from models3d import structure

TRIANGLE_MODES: Final = frozenset({4, 5, 6})
"""glTF primitive modes drawn as triangles (list, strip, fan); others are points and lines."""


class MeshSettings(Protocol):
    """The settings a mesh's limits are read from (``storage.config.Settings`` has them)."""

    @property
    def mesh_max_triangles(self) -> int: ...
    @property
    def mesh_max_nodes(self) -> int: ...
    @property
    def mesh_max_depth(self) -> int: ...
    @property
    def mesh_max_primitives(self) -> int: ...
    @property
    def mesh_max_texture_pixels(self) -> int: ...
    @property
    def mesh_max_face_corners(self) -> int: ...
    @property
    def mesh_load_memory_bytes(self) -> int: ...
    @property
    def mesh_load_seconds(self) -> float: ...


@dataclass(frozen=True, slots=True)
class MeshLimits:
    """How much work reading one mesh may take (defaults as the settings')."""

    triangles: int = 2_000_000
    nodes: int = 10_000
    depth: int = 64
    primitives: int = 10_000
    texture_pixels: int = 33_554_432
    face_corners: int = 256
    memory_bytes: int = 2 << 30
    seconds: float = 60.0

    @classmethod
    def of(cls, settings: MeshSettings) -> MeshLimits:
        return cls(
            triangles=settings.mesh_max_triangles,
            nodes=settings.mesh_max_nodes,
            depth=settings.mesh_max_depth,
            primitives=settings.mesh_max_primitives,
            texture_pixels=settings.mesh_max_texture_pixels,
            face_corners=settings.mesh_max_face_corners,
            memory_bytes=settings.mesh_load_memory_bytes,
            seconds=settings.mesh_load_seconds,
        )


@dataclass(frozen=True, slots=True)
class Cost:
    """What a mesh file would make a loader build."""

    triangles: int = 0
    """After instancing: every node path that draws a mesh counts its triangles."""
    nodes: int = 0
    depth: int = 0
    primitives: int = 0
    """After instancing, like the triangles."""
    texture_pixels: int = 0
    face_corners: int = 0
    """The most corners of one face (OBJ); a polygon of n corners makes n - 2 triangles."""


_CHECKS: Final = (
    ("triangles", "triangles", "LOM_MESH_MAX_TRIANGLES", "triangles (after instancing)"),
    ("nodes", "nodes", "LOM_MESH_MAX_NODES", "nodes"),
    ("depth", "depth", "LOM_MESH_MAX_DEPTH", "levels of nested nodes"),
    ("primitives", "primitives", "LOM_MESH_MAX_PRIMITIVES", "primitives (after instancing)"),
    ("texture_pixels", "texture_pixels", "LOM_MESH_MAX_TEXTURE_PIXELS", "texture pixels"),
    ("face_corners", "face_corners", "LOM_MESH_MAX_FACE_CORNERS", "corners in one face"),
)


def check(cost: Cost, limits: MeshLimits) -> None:
    """Raise :class:`LimitExceeded` (a 422) naming the first limit ``cost`` is over."""
    for measured_name, limit_name, setting, what in _CHECKS:
        measured: int = getattr(cost, measured_name)
        limit: int = getattr(limits, limit_name)
        if measured > limit:
            shown = str(measured) if measured < 10**18 else f"about 10^{len(str(measured)) - 1}"
            raise LimitExceeded(
                f"the mesh has {shown} {what}, more than the {limit} allowed "
                f"({setting}); simplify it, or raise {setting}",
                loc=("body",),
                extra={
                    "setting": setting,
                    "limit": limit,
                    "measured": measured if measured < 10**18 else shown,
                },
            )


def assess(data: bytes, file_type: str, limits: MeshLimits) -> Cost:
    """The file's cost, after :func:`structure.check`; :class:`LimitExceeded` over ``limits``."""
    cost = measure(data, file_type, limits)
    check(cost, limits)
    return cost


def measure(data: bytes, file_type: str, limits: MeshLimits | None = None) -> Cost:
    """The cost of a file whose structure :func:`structure.check` has accepted.

    ``limits`` lets a count stop early (a node table over its limit is not walked).
    """
    limits = limits or MeshLimits()
    if file_type == "glb":
        document, binary = structure.glb_document(data)
        return _gltf(document, binary, limits)
    if file_type == "gltf":
        return _gltf(structure.parse_json(data, "glTF"), None, limits)
    if file_type == "obj":
        return _obj(data)
    if file_type == "stl":
        return _stl(data)
    if file_type == "ply":
        return _ply(data)
    return Cost()


def _refuse(message: str) -> Invalid:
    return Invalid(message, loc=("body",))


def _gltf(document: dict[str, Any], binary: bytes | None, limits: MeshLimits) -> Cost:
    nodes = document.get("nodes", [])
    meshes = document.get("meshes", [])
    accessors = document.get("accessors", [])
    if not isinstance(nodes, list) or not isinstance(meshes, list):
        raise _refuse("the glTF 'nodes' and 'meshes' must be lists")
    if len(nodes) > limits.nodes:
        check(Cost(nodes=len(nodes)), limits)
    # each mesh's own triangles and primitives
    own: list[tuple[int, int]] = []
    for m, mesh in enumerate(meshes):
        primitives = mesh.get("primitives", []) if isinstance(mesh, dict) else None
        if not isinstance(primitives, list):
            raise _refuse(f"meshes[{m}].primitives is not a list")
        triangles = 0
        for p, primitive in enumerate(primitives):
            triangles += _primitive_triangles(primitive, accessors, f"meshes[{m}].primitives[{p}]")
        own.append((triangles, len(primitives)))
    children: list[list[int]] = []
    drawn: list[tuple[int, int]] = []
    for n, node in enumerate(nodes):
        if not isinstance(node, dict):
            raise _refuse(f"nodes[{n}] is not an object")
        kids = node.get("children", [])
        if not isinstance(kids, list) or not all(_index(k, len(nodes)) for k in kids):
            raise _refuse(f"nodes[{n}].children must list nodes that are there")
        children.append(kids)
        mesh_index = node.get("mesh")
        if mesh_index is None:
            drawn.append((0, 0))
        elif _index(mesh_index, len(meshes)):
            drawn.append(own[mesh_index])
        else:
            raise _refuse(f"nodes[{n}].mesh names mesh {mesh_index!r}, which is not there")
    roots = _roots(document, len(nodes))
    triangles, primitives, depth = _walk(children, drawn, roots)
    if "scenes" not in document:
        # no scene: nothing is placed, but every mesh is still read once
        triangles = sum(t for t, _ in own)
        primitives = sum(p for _, p in own)
    return Cost(
        triangles=triangles,
        nodes=len(nodes),
        depth=depth,
        primitives=primitives,
        texture_pixels=_texture_pixels(document, binary),
    )


def _index(value: Any, length: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < length


def _roots(document: dict[str, Any], count: int) -> list[int]:
    """Root nodes of the scene a loader draws: ``scene``, else the first."""
    scenes = document.get("scenes")
    if scenes is None:
        return []
    if not isinstance(scenes, list) or not all(isinstance(s, dict) for s in scenes):
        raise _refuse("the glTF 'scenes' is not a list of objects")
    if not scenes:
        return []
    chosen = document.get("scene", 0)
    if not _index(chosen, len(scenes)):
        raise _refuse(f"the glTF 'scene' names scene {chosen!r}, which is not there")
    roots = scenes[chosen].get("nodes", [])
    if not isinstance(roots, list) or not all(_index(r, count) for r in roots):
        raise _refuse(f"scenes[{chosen}].nodes must list nodes that are there")
    return roots


def _walk(
    children: list[list[int]], drawn: list[tuple[int, int]], roots: list[int]
) -> tuple[int, int, int]:
    """(triangles, primitives, depth) over every path from ``roots``, without recursion.

    Each node's totals are made once from its children's (a post-order walk on
    an explicit stack), so the work is linear in nodes and edges however many
    paths there are; a cycle is refused.
    """
    total: dict[int, tuple[int, int, int]] = {}
    on_path: set[int] = set()
    for root in roots:
        if root in total:
            continue
        stack: list[tuple[int, int]] = [(root, 0)]
        on_path.add(root)
        while stack:
            node, next_child = stack[-1]
            kids = children[node]
            if next_child < len(kids):
                stack[-1] = (node, next_child + 1)
                child = kids[next_child]
                if child in on_path:
                    raise _refuse(f"the glTF nodes go round in a circle through nodes[{child}]")
                if child not in total:
                    on_path.add(child)
                    stack.append((child, 0))
                continue
            stack.pop()
            on_path.discard(node)
            triangles, primitives = drawn[node]
            depth = 0
            for child in kids:
                t, p, d = total[child]
                triangles, primitives, depth = triangles + t, primitives + p, max(depth, d)
            total[node] = (triangles, primitives, depth + 1)
    triangles = sum(total[r][0] for r in roots)
    primitives = sum(total[r][1] for r in roots)
    depth = max((total[r][2] for r in roots), default=0)
    return triangles, primitives, depth


def _primitive_triangles(primitive: Any, accessors: list[Any], where: str) -> int:
    if not isinstance(primitive, dict):
        raise _refuse(f"{where} is not an object")
    mode = primitive.get("mode", 4)
    attributes = primitive.get("attributes")
    if not isinstance(attributes, dict):
        raise _refuse(f"{where}.attributes is not an object")
    source = primitive.get("indices", attributes.get("POSITION"))
    if source is None:
        return 0
    if not _index(source, len(accessors)) or not isinstance(accessors[source], dict):
        raise _refuse(f"{where} names accessor {source!r}, which is not there")
    count = accessors[source].get("count", 0)
    if not isinstance(count, int):
        raise _refuse(f"accessors[{source}].count is not a whole number")
    if mode == 4:
        return count // 3
    if mode in (5, 6):
        return max(count - 2, 0)
    # points and lines: each element costs about what a triangle does
    return count


def _texture_pixels(document: dict[str, Any], binary: bytes | None) -> int:
    images = document.get("images", [])
    if not isinstance(images, list) or not images:
        return 0
    buffers = [_buffer_bytes(b, binary) for b in document.get("buffers", [])]
    views = document.get("bufferViews", [])
    total = 0
    for i, image in enumerate(images):
        if not isinstance(image, dict):
            raise _refuse(f"images[{i}] is not an object")
        if "uri" in image:
            head = _data_uri_head(image["uri"])
        elif _index(image.get("bufferView"), len(views)):
            view = views[image["bufferView"]]
            owner = buffers[view["buffer"]]
            start = view.get("byteOffset", 0)
            head = owner[start : start + min(view["byteLength"], HEAD_BYTES)]
        else:
            raise _refuse(f"images[{i}] has neither a data: URI nor a bufferView")
        size = image_size(head)
        if size is None:
            raise _refuse(
                f"images[{i}] is not a PNG, JPEG or WebP image whose size its header gives"
            )
        total += size[0] * size[1]
    return total


HEAD_BYTES: Final = 1 << 20
"""Bytes of an image read for its size: a JPEG's frame header may follow its metadata."""


def _buffer_bytes(buffer: dict[str, Any], binary: bytes | None) -> bytes:
    uri = buffer.get("uri")
    if uri is None:
        return binary or b""
    return _data_uri_bytes(uri)


def _data_uri_bytes(uri: str) -> bytes:
    match = structure.DATA_URI.match(uri)
    assert match is not None  # structure.check accepts data: URIs only
    payload = uri[match.end() :]
    return base64.b64decode(payload) if match.group(1) else payload.encode()


def _data_uri_head(uri: str) -> bytes:
    match = structure.DATA_URI.match(uri)
    assert match is not None
    payload = uri[match.end() : match.end() + HEAD_BYTES * 4 // 3 + 4]
    if match.group(1):
        payload = payload[: len(payload) // 4 * 4]
        return base64.b64decode(payload)
    return payload.encode()


def image_size(head: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG, JPEG or WebP header, without decoding; None otherwise."""
    if head.startswith(b"\x89PNG\r\n\x1a\n") and len(head) >= 24 and head[12:16] == b"IHDR":
        width, height = struct.unpack_from(">II", head, 16)
        return int(width), int(height)
    if head.startswith(b"\xff\xd8"):
        return _jpeg_size(head)
    if head.startswith(b"RIFF") and head[8:12] == b"WEBP" and len(head) >= 30:
        kind = head[12:16]
        if kind == b"VP8 ":
            width, height = struct.unpack_from("<HH", head, 26)
            return width & 0x3FFF, height & 0x3FFF
        if kind == b"VP8L":
            (bits,) = struct.unpack_from("<I", head, 21)
            return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
        if kind == b"VP8X":
            width = int.from_bytes(head[24:27], "little") + 1
            height = int.from_bytes(head[27:30], "little") + 1
            return width, height
    return None


_SOF: Final = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
"""JPEG start-of-frame markers (the frame header holds the image's size)."""


def _jpeg_size(head: bytes) -> tuple[int, int] | None:
    at = 2
    while at + 4 <= len(head):
        if head[at] != 0xFF:
            return None
        marker = head[at + 1]
        if marker == 0xFF:  # fill byte
            at += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):  # markers without a length
            at += 2
            continue
        (length,) = struct.unpack_from(">H", head, at + 2)
        if marker in _SOF:
            if at + 9 > len(head):
                return None
            height, width = struct.unpack_from(">HH", head, at + 5)
            return int(width), int(height)
        if marker in (0xD9, 0xDA) or length < 2:  # end of image, or scan data: no frame seen
            return None
        at += 2 + length
    return None


_FACE = re.compile(rb"^[ \t]*f[ \t]+([^\r\n]*)", re.MULTILINE)


def _obj(data: bytes) -> Cost:
    """Triangles as the loader makes them: a face of n corners gives n - 2."""
    triangles, most = 0, 0
    for match in _FACE.finditer(data):
        corners = len(match.group(1).split())
        most = max(most, corners)
        triangles += max(corners - 2, 0)
    return Cost(triangles=triangles, primitives=1, face_corners=most)


def _stl(data: bytes) -> Cost:
    if len(data) >= 84 and not data[:5].lower().startswith(b"solid"):
        (count,) = struct.unpack_from("<I", data, 80)
        return Cost(triangles=int(count), primitives=1)
    return Cost(triangles=data.lower().count(b"endfacet"), primitives=1)


def _ply(data: bytes) -> Cost:
    end = data.find(b"end_header")
    faces = 0
    for line in data[: max(end, 0)].decode("ascii", errors="replace").split("\n"):
        words = line.split()
        if (
            words[:2] == ["element", "face"]
            and len(words) == 3
            and words[2].isascii()
            and words[2].isdigit()
        ):
            faces = int(words[2])
    return Cost(triangles=faces, primitives=1)
