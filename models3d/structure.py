"""A mesh file's own structure, checked before any loader reads it.

Loaders trust what a file says about itself: a GLB header's length, an
accessor's element count, a PLY header's vertex count.  A hostile file can
say gigabytes in a few bytes, or point a glTF buffer at ``file:///etc/passwd``
or another server.  Every count here is checked against the bytes actually
present, so what a loader allocates is bounded by the upload's size, and
only embedded data is accepted: no external or ``file:`` URIs.
"""

from __future__ import annotations

import base64
import json
import re
import struct
from typing import Any, Final

import numpy as np

from lom.errors import Invalid

GLB_MAGIC: Final = 0x46546C67
JSON_CHUNK: Final = 0x4E4F534A
BIN_CHUNK: Final = 0x004E4942
COMPONENT_BYTES: Final = {5120: 1, 5121: 1, 5122: 2, 5123: 2, 5125: 4, 5126: 4}
ELEMENT_SIZES: Final = {
    "SCALAR": 1,
    "VEC2": 2,
    "VEC3": 3,
    "VEC4": 4,
    "MAT2": 4,
    "MAT3": 9,
    "MAT4": 16,
}
PLY_SIZES: Final = {
    **dict.fromkeys(("char", "int8", "uchar", "uint8"), 1),
    **dict.fromkeys(("short", "int16", "ushort", "uint16"), 2),
    **dict.fromkeys(("int", "int32", "uint", "uint32", "float", "float32"), 4),
    **dict.fromkeys(("double", "float64"), 8),
}
ZEROS_ALLOWED: Final = 1 << 20
"""Bytes of zeros an accessor without data may ask for even in a tiny file."""
OBJ_MAX_ELEMENTS: Final = 1_000_000
"""Vertices, and faces, an OBJ may have: text declares no counts, and the loader holds
about 13 bytes of arrays for each byte of the file, so this is the bound there is."""
DATA_URI: Final = re.compile(r"^data:[^,]*?(;base64)?,", re.IGNORECASE)
JSON_MAX_DEPTH: Final = 64
"""Nesting a glTF's JSON may have (its own tables need about six levels); deeper is refused
before parsing, so no parser recurses past it."""
_JSON_STRING: Final = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"', re.DOTALL)
"""A JSON string, written so that the regex engine runs through it without backtracking."""


def check(data: bytes, file_type: str) -> None:
    """Raise :class:`Invalid` when the file's structure promises more than it holds."""
    if file_type == "glb":
        document, binary = glb_document(data)
        _gltf(document, bin_length=None if binary is None else len(binary))
    elif file_type == "gltf":
        _gltf(parse_json(data, "glTF"), bin_length=None)
    elif file_type == "ply":
        _ply(data)
    elif file_type == "stl":
        _stl(data)
    elif file_type == "obj":
        _obj(data)


def _refuse(message: str) -> Invalid:
    return Invalid(message, loc=("body",))


def json_depth(data: bytes) -> int:
    """How deep the brackets of a JSON text nest, outside its strings (no parsing)."""
    bare = np.frombuffer(_JSON_STRING.sub(b'""', data), dtype=np.uint8)
    depth = deepest = 0
    for start in range(0, len(bare), 1 << 22):  # in slices: a few MiB of counts at a time
        window = bare[start : start + (1 << 22)]
        steps = (window == 0x5B).astype(np.int32) + (window == 0x7B)
        steps -= (window == 0x5D).astype(np.int32) + (window == 0x7D)
        running = np.cumsum(steps, dtype=np.int64) + depth
        if len(running):
            deepest = max(deepest, int(running.max()))
            depth = int(running[-1])
    return deepest


def parse_json(data: bytes, label: str) -> dict[str, Any]:
    """A glTF's JSON object, refused when it does not parse or nests past JSON_MAX_DEPTH."""
    depth = json_depth(data)
    if depth > JSON_MAX_DEPTH:
        raise _refuse(
            f"the {label} JSON nests {depth} levels deep; at most {JSON_MAX_DEPTH} are read"
        )
    try:
        found = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise _refuse(f"the {label} JSON does not parse: {exc}") from exc
    if not isinstance(found, dict):
        raise _refuse(f"the {label} JSON is not an object")
    return found


def glb_document(data: bytes) -> tuple[dict[str, Any], bytes | None]:
    """A GLB's JSON and its binary chunk (if any), each chunk checked against the file."""
    if len(data) < 20:
        raise _refuse(f"a GLB file is at least 20 bytes; this one has {len(data)}")
    magic, version, length = struct.unpack_from("<III", data, 0)
    if magic != GLB_MAGIC:
        raise _refuse("not a GLB file: its first four bytes are not 'glTF'")
    if version != 2:
        raise _refuse(f"GLB version {version}: only glTF 2.0 is read")
    if length != len(data):
        raise _refuse(f"the GLB header declares {length} bytes; the file has {len(data)}")
    offset, chunks = 12, []
    while offset < len(data):
        if offset + 8 > len(data):
            raise _refuse(f"a GLB chunk header is cut short at byte {offset}")
        size, kind = struct.unpack_from("<II", data, offset)
        if offset + 8 + size > len(data):
            raise _refuse(
                f"a GLB chunk at byte {offset} declares {size} bytes; "
                f"{len(data) - offset - 8} remain"
            )
        chunks.append((kind, data[offset + 8 : offset + 8 + size]))
        offset += 8 + size
    if not chunks or chunks[0][0] != JSON_CHUNK:
        raise _refuse("a GLB file's first chunk must be its JSON")
    binary = next((body for kind, body in chunks[1:] if kind == BIN_CHUNK), None)
    return parse_json(chunks[0][1], "GLB"), binary


def _gltf(document: dict[str, Any], *, bin_length: int | None) -> None:
    """Buffers embedded (the GLB's BIN chunk or data: URIs) and every view inside them."""
    buffers = _list(document, "buffers")
    sizes = []
    for i, buffer in enumerate(buffers):
        uri = buffer.get("uri")
        declared = _count(buffer.get("byteLength"), f"buffers[{i}].byteLength")
        if uri is None:
            if bin_length is None:
                raise _refuse(f"buffers[{i}] has no data: a glTF file must embed its buffers")
            available = bin_length
        else:
            available = _data_uri_size(uri, f"buffers[{i}]")
        if declared > available:
            raise _refuse(f"buffers[{i}] declares {declared} bytes; it holds {available}")
        sizes.append(declared)
    for i, image in enumerate(_list(document, "images")):
        if "uri" in image:
            _data_uri_size(image["uri"], f"images[{i}]")
    views = _list(document, "bufferViews")
    for i, view in enumerate(views):
        owner = view.get("buffer")
        if not isinstance(owner, int) or not 0 <= owner < len(sizes):
            raise _refuse(f"bufferViews[{i}] names buffer {owner!r}, which is not there")
        end = _count(view.get("byteOffset", 0), f"bufferViews[{i}].byteOffset") + _count(
            view.get("byteLength"), f"bufferViews[{i}].byteLength"
        )
        if end > sizes[owner]:
            raise _refuse(f"bufferViews[{i}] ends at byte {end}, past its buffer's {sizes[owner]}")
    for i, accessor in enumerate(_list(document, "accessors")):
        count = _count(accessor.get("count"), f"accessors[{i}].count")
        width = COMPONENT_BYTES.get(accessor.get("componentType", 0), 4) * ELEMENT_SIZES.get(
            str(accessor.get("type")), 16
        )
        offset = _count(accessor.get("byteOffset", 0), f"accessors[{i}].byteOffset")
        needed = offset + count * width
        index = accessor.get("bufferView")
        if index is None:
            # no data: the loader makes zeros, so they may not outgrow what the file holds
            length = max(sum(sizes), ZEROS_ALLOWED)
        elif isinstance(index, int) and 0 <= index < len(views):
            length = views[index].get("byteLength", 0)
            stride = views[index].get("byteStride")
            if stride is not None:
                # interleaved: the last element starts (count - 1) strides in
                where = f"bufferViews[{index}].byteStride"
                if _count(stride, where) < width or not 4 <= stride <= 252 or stride % 4:
                    raise _refuse(
                        f"{where} is {stride}: a stride is a multiple of 4 from 4 to 252, "
                        f"at least accessors[{i}]'s element of {width} bytes"
                    )
                needed = offset + (count - 1) * stride + width if count else offset
        else:
            raise _refuse(f"accessors[{i}] names bufferView {index!r}, which is not there")
        if needed > length:
            raise _refuse(
                f"accessors[{i}] declares {count} elements ({needed} bytes); "
                f"{'its bufferView holds' if index is not None else 'the file holds'} {length}"
            )


def _list(document: dict[str, Any], key: str) -> list[dict[str, Any]]:
    found = document.get(key, [])
    if not isinstance(found, list) or not all(isinstance(x, dict) for x in found):
        raise _refuse(f"the glTF {key!r} is not a list of objects")
    return found


def _count(value: Any, where: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise _refuse(f"{where} must be a whole number of at least 0, not {value!r}")
    return value


def _data_uri_size(uri: Any, where: str) -> int:
    """Bytes a data: URI holds; any other URI (a file, a server, a path) is refused."""
    if not isinstance(uri, str) or not (match := DATA_URI.match(uri)):
        shown = uri if isinstance(uri, str) and len(uri) <= 80 else f"{str(uri)[:77]}..."
        raise _refuse(
            f"{where} refers to {shown!r}: only embedded data (data: URIs or the GLB's "
            "binary chunk) is accepted, never a file or another server"
        )
    payload = uri[match.end() :]
    if match.group(1):
        try:
            return len(base64.b64decode(payload, validate=True))
        except ValueError as exc:
            raise _refuse(f"{where} holds base64 that does not decode") from exc
    return len(payload.encode())


def _ply(data: bytes) -> None:
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise _refuse("not a PLY file: no 'ply' ... 'end_header' header")
    body_start = data.find(b"\n", end) + 1
    header = data[:end].decode("ascii", errors="replace").split("\n")
    body = len(data) - body_start if body_start > 0 else 0
    binary = any(line.startswith("format binary") for line in header)
    lines = data[body_start:].count(b"\n") + 1 if body_start > 0 else 0
    least = 0  # bytes (binary) or lines (ascii) the declared elements need at the least
    count, row = 0, 0

    def close_element() -> None:
        nonlocal least
        least += count * (row if binary else 1)

    for line in header:
        words = line.split()
        if words[:1] == ["element"] and len(words) == 3:
            close_element()
            try:
                count = int(words[2])
            except ValueError as exc:
                raise _refuse(f"a PLY element count is not a number: {line!r}") from exc
            if count < 0:
                raise _refuse(f"a PLY element count is negative: {line!r}")
            row = 0
        elif words[:1] == ["property"] and len(words) >= 3:
            # a list property needs at least its length byte(s); a scalar its size
            row += PLY_SIZES.get(words[2] if words[1] == "list" else words[1], 1)
    close_element()
    have = body if binary else lines
    if least > have:
        unit = "bytes" if binary else "lines"
        raise _refuse(
            f"the PLY header declares at least {least} {unit} of data; the file has {have}"
        )


def _obj(data: bytes) -> None:
    for keyword, name in ((b"v", "vertices"), (b"f", "faces")):
        count = data.count(b"\n" + keyword + b" ") + data.startswith(keyword + b" ")
        if count > OBJ_MAX_ELEMENTS:
            raise _refuse(f"the OBJ has {count} {name}, more than the {OBJ_MAX_ELEMENTS} allowed")


def _stl(data: bytes) -> None:
    # a binary STL gives its triangle count at byte 80; ASCII ones start with "solid"
    if len(data) >= 84 and not data[:5].lower().startswith(b"solid"):
        (count,) = struct.unpack_from("<I", data, 80)
        if 84 + 50 * count != len(data):
            raise _refuse(
                f"the binary STL declares {count} triangles ({84 + 50 * count} bytes); "
                f"the file has {len(data)}"
            )
