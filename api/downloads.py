"""Serving a node file's bytes: downloads as RFC 9110 says (validators, conditional
requests, byte ranges), and the slices of transfer sessions with their acknowledgements."""

from __future__ import annotations

import hashlib
import secrets
from collections.abc import Iterator
from datetime import datetime
from email.utils import format_datetime, parsedate_to_datetime
from typing import Final
from urllib.parse import quote

from starlette.datastructures import Headers
from starlette.requests import Request
from starlette.responses import Response, StreamingResponse

from api import ranges
from api.deps import parse_etags, services_of
from api.prefix import API_PREFIX
from api.problems import problem
from api.responses import file_status, matches
from lom.access import Principal
from lom.errors import OutOfRange
from lom.file_transfer import Ack
from lom.files import FileInfo
from sim_bridge.posing import Posed
from storage import files
from storage.runtime.loop.acks import AckWriter, WindowAck
from storage.runtime.loop.file_reads import FileSource

EAGER_BYTES = 1024 * 1024
"""A body (one range, or the whole file) up to this size is read at once, not streamed."""
INLINE_TYPES: Final = frozenset(
    {
        "application/octet-stream",
        "application/json",
        "text/plain",
        "image/png",
        "image/jpeg",
        "image/gif",
        "image/webp",
        "model/gltf-binary",
        "model/gltf+json",
        "model/stl",
        "model/obj",
        "application/ply",
    }
)
"""Types a browser shows without running anything; any other file (HTML, SVG, XML, script,
whatever a client declared) is sent as an attachment, never rendered on the API's origin."""


def disposition(name: str, media_type: str) -> str:
    """``Content-Disposition`` for a file ``name`` of ``media_type`` (RFC 6266)."""
    kind = "inline" if media_type.strip().lower() in INLINE_TYPES else "attachment"
    plain = "".join(c if c.isascii() and c.isprintable() and c not in '"\\%' else "_" for c in name)
    return f"{kind}; filename=\"{plain}\"; filename*=UTF-8''{quote(name, safe='')}"


def file_headers(info: FileInfo) -> dict[str, str]:
    """What every answer carrying a file's bytes (or standing for them) says of them; the
    nosniff and sandboxing CSP headers are api.hygiene's, on every API answer."""
    return {"Content-Disposition": disposition(info.name, info.media_type)}


async def slice_response(
    reads: FileSource, caller: Principal, node_id: str, index: int, sid: str, n: int, now: datetime
) -> Response:
    """Slice ``n`` of ``caller``'s send session; never cached, since a session is one client's.

    The route and ``api.fast_paths`` both answer through here (storage refuses anyone but
    the opener)."""
    data, headers = await reads.slice(node_id, index, sid, n, now, caller=caller)
    headers["Cache-Control"] = "no-store"
    return Response(data, media_type="application/octet-stream", headers=headers)


async def ack_response(
    acks: AckWriter, caller: Principal, node_id: str, index: int, sid: str, ack: Ack, now: datetime
) -> Response:
    """``caller``'s acknowledgement of a window, in a writing transaction of its own.

    Like a slice, answered here for the route and ``api.fast_paths`` alike."""
    body = await acks.acknowledge(
        WindowAck(node_id, index, sid, ack.window, ack.next_packet, now), caller=caller
    )
    return file_status(body)


def generated(posed: Posed, name: str, path: str) -> files.Stored:
    """Bytes made for this request (a posed mesh), served like a file of the node."""
    info = FileInfo(
        index=posed.source_index,
        name=name,
        media_type=posed.media_type,
        size=len(posed.data),
        sha256=hashlib.sha256(posed.data).hexdigest(),
        etag=posed.etag,
        created_at=posed.updated_at,
        href=path.removeprefix(f"{API_PREFIX}/"),
    )
    return files.Stored(info, posed.data)


async def respond(reads: FileSource, node_id: str, index: int, request: Request) -> Response:
    return await serve(reads, await reads.find(node_id, index), request)


async def serve(reads: FileSource, stored: files.Stored, request: Request) -> Response:
    """``stored`` (a node file, or bytes made for this request) with validators and ranges."""
    method, headers, path = request.method, request.headers, request.url.path
    max_ranges = services_of(request.app).settings.max_ranges
    info = stored.info
    size = info.size
    common = {
        "ETag": f'"{info.etag}"',
        "Accept-Ranges": "bytes",
        "Last-Modified": format_datetime(info.created_at, usegmt=True),
        **file_headers(info),
    }
    if matches(info.etag, parse_etags(headers.get("if-none-match"), weak=True)):
        return Response(status_code=304, headers=common)
    wanted: list[ranges.ByteRange] | None = None
    header = headers.get("range")
    # Range means something for GET only (RFC 9110, 14.2)
    if method == "GET" and header is not None and _if_range_holds(headers, info.etag, info):
        try:
            wanted = ranges.parse(header, size, max_ranges)
        except ranges.Unsatisfiable as exc:
            return problem(
                416,
                f"{exc}; the file has {size} bytes",
                kind=OutOfRange,
                instance=path,
                headers={**common, "Content-Range": f"bytes */{size}"},
            )
    if method == "HEAD":
        return Response(
            status_code=200,
            media_type=info.media_type,
            headers={**common, "Content-Length": str(size)},
        )
    if wanted is None:
        if size <= EAGER_BYTES:
            data = await reads.read(stored, 0, size)
            return Response(data, media_type=info.media_type, headers=common)
        body = _stream(reads, stored, [ranges.ByteRange(0, size)])
        return StreamingResponse(
            body, media_type=info.media_type, headers={**common, "Content-Length": str(size)}
        )
    if len(wanted) == 1:
        (only,) = wanted
        if only.length <= EAGER_BYTES:
            data = await reads.read(stored, only.start, only.stop)
            return Response(
                data,
                status_code=206,
                media_type=info.media_type,
                headers={**common, "Content-Range": only.content_range(size)},
            )
        return StreamingResponse(
            _stream(reads, stored, wanted),
            status_code=206,
            media_type=info.media_type,
            headers={
                **common,
                "Content-Range": only.content_range(size),
                "Content-Length": str(only.length),
            },
        )
    boundary = secrets.token_hex(12)
    length = ranges.multipart_length(boundary, info.media_type, wanted, size)
    return StreamingResponse(
        _multipart(reads, stored, wanted, boundary),
        status_code=206,
        media_type=f"multipart/byteranges; boundary={boundary}",
        headers={**common, "Content-Length": str(length)},
    )


def _if_range_holds(headers: Headers, tag: str, info: FileInfo) -> bool:
    """If-Range: honour the Range only while the file is what the client last saw."""
    condition = headers.get("if-range")
    if condition is None:
        return True
    condition = condition.strip()
    if condition.startswith('"'):
        return condition == f'"{tag}"'  # strong comparison; a weak tag never matches
    if condition.startswith("W/"):
        return False
    try:
        return parsedate_to_datetime(condition) == info.created_at.replace(microsecond=0)
    except (TypeError, ValueError):
        return False


def _stream(
    reads: FileSource, stored: files.Stored, wanted: list[ranges.ByteRange]
) -> Iterator[bytes]:
    with reads.reading() as read:
        for r in wanted:
            yield from read(stored, r.start, r.stop)


def _multipart(
    reads: FileSource, stored: files.Stored, wanted: list[ranges.ByteRange], boundary: str
) -> Iterator[bytes]:
    media, size = stored.info.media_type, stored.size
    with reads.reading() as read:
        for r in wanted:
            yield ranges.part_header(boundary, media, r, size)
            yield from read(stored, r.start, r.stop)
            yield b"\r\n"
    yield ranges.closing(boundary)
