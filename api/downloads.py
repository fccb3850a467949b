"""Serving a node file as RFC 9110 says: validators, conditional requests and byte ranges."""

from __future__ import annotations

import secrets
from collections.abc import Iterator
from email.utils import format_datetime, parsedate_to_datetime

from sqlalchemy.orm import Session
from starlette.datastructures import Headers
from starlette.responses import Response, StreamingResponse

from api import ranges
from api.deps import parse_etags
from api.problems import problem
from api.responses import matches
from lom.files import FileInfo
from storage import files
from storage.blobs import BlobStore
from storage.db import Database

EAGER_BYTES = 1024 * 1024
"""A single range up to this size is read at once and sent whole, not streamed."""


def respond(
    database: Database,
    blobs: BlobStore,
    node_id: str,
    index: int,
    method: str,
    headers: Headers,
    path: str,
) -> Response:
    with database.read() as session:
        stored = files.get(session, node_id, index)
        return _respond(database, blobs, stored, session, method, headers, path)


def _respond(
    database: Database,
    blobs: BlobStore,
    stored: files.Stored,
    session: Session,
    method: str,
    headers: Headers,
    path: str,
) -> Response:
    info = stored.info
    size = info.size
    common = {
        "ETag": f'"{info.etag}"',
        "Accept-Ranges": "bytes",
        "Last-Modified": format_datetime(info.created_at, usegmt=True),
    }
    if matches(info.etag, parse_etags(headers.get("if-none-match"), weak=True)):
        return Response(status_code=304, headers=common)
    wanted: list[ranges.ByteRange] | None = None
    header = headers.get("range")
    # Range means something for GET only (RFC 9110, 14.2)
    if method == "GET" and header is not None and _if_range_holds(headers, info.etag, info):
        try:
            wanted = ranges.parse(header, size)
        except ranges.Unsatisfiable as exc:
            return problem(
                416,
                "Range Not Satisfiable",
                f"{exc}; the file has {size} bytes",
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
        body = _stream(database, blobs, stored, [ranges.ByteRange(0, size)])
        return StreamingResponse(
            body, media_type=info.media_type, headers={**common, "Content-Length": str(size)}
        )
    if len(wanted) == 1:
        (only,) = wanted
        if only.length <= EAGER_BYTES:
            # one read in the transaction already open: a small range costs no streaming
            data = b"".join(files.read(session, blobs, stored, only.start, only.stop))
            return Response(
                data,
                status_code=206,
                media_type=info.media_type,
                headers={**common, "Content-Range": only.content_range(size)},
            )
        return StreamingResponse(
            _stream(database, blobs, stored, wanted),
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
        _multipart(database, blobs, stored, wanted, boundary),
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
    database: Database, blobs: BlobStore, stored: files.Stored, wanted: list[ranges.ByteRange]
) -> Iterator[bytes]:
    with database.read() as session:
        for r in wanted:
            yield from files.read(session, blobs, stored, r.start, r.stop)


def _multipart(
    database: Database,
    blobs: BlobStore,
    stored: files.Stored,
    wanted: list[ranges.ByteRange],
    boundary: str,
) -> Iterator[bytes]:
    media, size = stored.info.media_type, stored.size
    with database.read() as session:
        for r in wanted:
            yield ranges.part_header(boundary, media, r, size)
            yield from files.read(session, blobs, stored, r.start, r.stop)
            yield b"\r\n"
    yield ranges.closing(boundary)
