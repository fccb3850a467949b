"""A node's files: the directory, downloads with ranges, plain uploads, deletion."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Path, Query, Request, Response

from api import downloads
from api.auth import READ, WRITE
from api.deps import BlobsDep, FileReadsDep, SessionDep, SettingsDep
from api.limits import header_int
from api.routes import resource_router
from lom import files as lom_files
from lom.files import Directory, FileInfo
from lom.types import NodeId
from models3d.validate import inspector
from storage import files

router = resource_router(prefix="/nodes/{node_id}/files", tags=["files"])
Index = Annotated[int, Path(ge=0, le=lom_files.MAX_INDEX)]


async def upload_body(request: Request, settings: SettingsDep) -> bytes:
    """The request body, refused with 413 as soon as it passes the file size limit."""
    limit = settings.max_file_bytes
    declared = header_int("Content-Length", request.headers.get("content-length"))
    if declared is not None and declared > limit:
        raise HTTPException(413, f"files are at most {limit} bytes")
    body = bytearray()
    async for chunk in request.stream():
        body += chunk
        if len(body) > limit:
            raise HTTPException(413, f"files are at most {limit} bytes")
    return bytes(body)


UploadBody = Annotated[bytes, Depends(upload_body)]


@router.get("", dependencies=[READ])
def list_files(session: SessionDep, node_id: NodeId) -> Directory:
    """The node's virtual disk: index, name, type, size, sha256 and ETag of each file."""
    return files.directory(session, node_id)


@router.get(
    "/{index}",
    response_class=Response,
    responses={
        200: {"content": {"application/octet-stream": {}}},
        206: {"description": "The ranges asked for"},
        416: {"description": "No range lies in the file"},
    },
    dependencies=[READ],
)
async def get_file(
    request: Request, reads: FileReadsDep, node_id: NodeId, index: Index
) -> Response:
    """The file's bytes, with single and multiple byte ranges, If-Range and If-None-Match.

    ``api.fast_paths`` answers this route ahead of the router; this declaration
    documents it and serves the app built without that middleware.
    """
    return await downloads.respond(reads, node_id, index, request)


@router.put(
    "/{index}",
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "application/octet-stream": {"schema": {"type": "string", "format": "binary"}}
            },
        }
    },
    dependencies=[WRITE],
)
def put_file(
    request: Request,
    session: SessionDep,
    blobs: BlobsDep,
    settings: SettingsDep,
    node_id: NodeId,
    index: Index,
    body: UploadBody,
    name: Annotated[
        str,
        Query(
            min_length=1,
            max_length=lom_files.NAME_LENGTH,
            description="file_info name, at most 16 characters",
        ),
    ],
) -> FileInfo:
    """Store a small file at ``index``; a mesh (by name or type) must load and not be
    degenerate, or nothing is kept: its bounds, units and up axis are kept with it."""
    lom_files.check_name(name)
    media = request.headers.get("content-type", "application/octet-stream").split(";")[0]
    if media in ("", "application/octet-stream"):
        media = lom_files.MEDIA_TYPES.get(lom_files.extension(name), "application/octet-stream")
    facts = inspector(settings)(body, name, media)
    return files.put(
        session,
        blobs,
        node_id,
        index,
        name=name,
        media_type=media,
        data=body,
        mesh=facts,
        quota=settings.node_quota_bytes,
    )


@router.delete("/{index}", status_code=204, dependencies=[WRITE])
def delete_file(session: SessionDep, node_id: NodeId, index: Index) -> Response:
    """Delete the file at ``index`` (the generated files 0 and 1 cannot be deleted)."""
    files.remove(session, node_id, index)
    return Response(status_code=204)
