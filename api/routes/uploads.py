"""tus 1.0.0 resumable uploads (core, creation, checksum, termination, expiration).

An upload answers only the caller that created it (storage checks it); to
anyone else it is a 404, as if it did not exist.
"""

from __future__ import annotations

from email.utils import format_datetime
from typing import Annotated

from fastapi import Depends, Header, HTTPException, Path, Request, Response

from api.auth import READ, WRITE, CallerDep
from api.deps import BlobsDep, SessionDep, SettingsDep
from api.limits import header_int
from api.problems import problem
from api.routes import resource_router
from api.tus import TUS_VERSION
from lom.errors import BadRequest, Invalid
from lom.types import NodeId
from models3d.validate import inspector
from storage import quotas
from storage.files import uploads
from storage.types import utcnow

EXTENSIONS = "creation,checksum,termination,expiration"
OFFSET_STREAM = "application/offset+octet-stream"
UploadId = Annotated[str, Path(pattern=r"^[0-9a-f]{32}$")]


async def tus_resumable(request: Request) -> None:
    """Every request but OPTIONS names the protocol version it speaks (412 otherwise)."""
    if request.method != "OPTIONS" and request.headers.get("tus-resumable") != TUS_VERSION:
        raise HTTPException(
            412, f"this server speaks tus {TUS_VERSION}", headers={"Tus-Version": TUS_VERSION}
        )


TUS = Depends(tus_resumable)
router = resource_router(prefix="/nodes/{node_id}/uploads", tags=["uploads (tus)"])


def _headers(**extra: str) -> dict[str, str]:
    return {"Tus-Resumable": TUS_VERSION, **extra}


@router.options("", status_code=204, dependencies=[READ, TUS])
def upload_options(settings: SettingsDep, node_id: NodeId) -> Response:
    """What this tus server offers."""
    return Response(
        status_code=204,
        headers=_headers(
            **{
                "Tus-Version": TUS_VERSION,
                "Tus-Extension": EXTENSIONS,
                "Tus-Max-Size": str(settings.max_file_bytes),
                "Tus-Checksum-Algorithm": ",".join(uploads.CHECKSUMS),
            }
        ),
    )


@router.post("", status_code=201, dependencies=[WRITE, TUS])
def create_upload(
    request: Request,
    session: SessionDep,
    blobs: BlobsDep,
    settings: SettingsDep,
    caller: CallerDep,
    node_id: NodeId,
    upload_length: Annotated[str | None, Header(alias="Upload-Length")] = None,
    upload_metadata: Annotated[str, Header(alias="Upload-Metadata", max_length=2000)] = "",
) -> Response:
    """Start an upload; ``Upload-Metadata`` carries ``filename`` and optionally ``index``.

    An upload of no bytes is published at once.
    """
    length = header_int("Upload-Length", upload_length)
    if length is None:
        raise BadRequest(
            "Upload-Length is a whole number of bytes", loc=("Upload-Length",), part="header"
        )
    quotas.check_transfers(
        session,
        caller.key,
        settings.max_transfers_per_token,
        utcnow(),
        anonymous_limit=settings.anonymous_max_transfers,
    )
    row, finished = uploads.create(
        session,
        blobs,
        node_id,
        length=length,
        metadata_header=upload_metadata,
        now=utcnow(),
        max_bytes=settings.max_file_bytes,
        expires_s=settings.upload_expires_s,
        check=inspector(settings),
        quota=settings.node_quota_bytes,
        caller=caller,
    )
    if finished is not None and finished.refused is not None:
        return _refused(request, finished.refused)
    return Response(
        status_code=201,
        headers=_headers(
            **{
                "Location": f"{request.url.path}/{row.id}",
                "Upload-Expires": format_datetime(row.expires_at, usegmt=True),
                "Upload-Offset": str(row.offset),
                "Lom-File-Index": str(row.file_index),
            }
        ),
    )


def _refused(request: Request, refused: Invalid) -> Response:
    # returned, not raised: the upload's removal must commit with this answer
    return problem(
        422,
        refused.message,
        kind=type(refused),
        instance=request.url.path,
        headers=_headers(),
        **refused.extra,  # a limit's setting and measured value
    )


@router.head("/{uid}", dependencies=[READ, TUS])
def upload_offset(
    session: SessionDep, caller: CallerDep, node_id: NodeId, uid: UploadId
) -> Response:
    """How much has arrived: the client resumes from ``Upload-Offset`` (the length when done)."""
    row = uploads.get(session, node_id, uid, utcnow(), caller=caller)
    return Response(
        status_code=200,
        headers=_headers(
            **{
                "Upload-Offset": str(row.offset),
                "Upload-Length": str(row.length),
                "Upload-Metadata": row.metadata_header,
                "Cache-Control": "no-store",
                "Upload-Expires": format_datetime(row.expires_at, usegmt=True),
            }
        ),
    )


async def chunk_body(request: Request, settings: SettingsDep) -> bytes:
    """A tus chunk: application/offset+octet-stream, no larger than a file may be."""
    media = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if media != OFFSET_STREAM:
        raise HTTPException(415, f"send chunks as {OFFSET_STREAM}")
    body = bytearray()
    async for piece in request.stream():
        body += piece
        if len(body) > settings.max_file_bytes:
            raise HTTPException(413, f"files are at most {settings.max_file_bytes} bytes")
    return bytes(body)


@router.patch("/{uid}", dependencies=[WRITE, TUS])
def append_upload(
    request: Request,
    session: SessionDep,
    blobs: BlobsDep,
    settings: SettingsDep,
    caller: CallerDep,
    node_id: NodeId,
    uid: UploadId,
    data: Annotated[bytes, Depends(chunk_body)],
    upload_offset: Annotated[str, Header(alias="Upload-Offset")] = "",
    upload_checksum: Annotated[str | None, Header(alias="Upload-Checksum")] = None,
) -> Response:
    """Append a chunk at ``Upload-Offset``; the last one publishes the file."""
    at = header_int("Upload-Offset", upload_offset or None)
    if at is None:
        raise BadRequest("Upload-Offset is a whole number", loc=("Upload-Offset",), part="header")
    done = uploads.append(
        session,
        blobs,
        node_id,
        uid,
        offset=at,
        data=data,
        checksum=upload_checksum,
        now=utcnow(),
        check=inspector(settings),
        caller=caller,
        quota=settings.node_quota_bytes,
    )
    if done.refused is not None:
        return _refused(request, done.refused)
    return Response(status_code=204, headers=_headers(**{"Upload-Offset": str(done.offset)}))


@router.delete("/{uid}", status_code=204, dependencies=[WRITE, TUS])
def delete_upload(
    session: SessionDep, caller: CallerDep, node_id: NodeId, uid: UploadId
) -> Response:
    """Abandon the upload and what it received; a finished one is forgotten, its file kept."""
    uploads.terminate(session, node_id, uid, utcnow(), caller=caller)
    return Response(status_code=204, headers=_headers())
