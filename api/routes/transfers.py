"""LonMark-style file transfer sessions: open, slices by number, window acks, close.

A session answers only the caller that opened it (storage checks it); to
anyone else it is a 404, as if it did not exist.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Path, Query, Request, Response

from api import downloads
from api.auth import READ, WRITE, CallerDep, demand
from api.deps import AcksDep, BlobsDep, FileReadsDep, SessionDep, SettingsDep
from api.responses import file_status
from api.routes import resource_router
from lom import files as lom_files
from lom.access import Scope
from lom.errors import Invalid
from lom.file_transfer import MAX_SLICE, Ack, FileRequest, FileStatusBody, Position, SessionOpen
from lom.types import NodeId
from models3d.validate import inspector
from storage import quotas
from storage.files import transfers
from storage.types import utcnow

router = resource_router(prefix="/nodes/{node_id}/files/{index}/sessions", tags=["file transfer"])
Index = Annotated[int, Path(ge=0, le=lom_files.MAX_INDEX)]
SessionId = Annotated[str, Path(pattern=r"^[0-9a-f]{32}$")]
SliceNumber = Annotated[int, Path(ge=0, le=2**31 - 1)]


async def slice_body(request: Request) -> bytes:
    """A written slice: application/octet-stream, refused early when far too large."""
    media = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if media != "application/octet-stream":
        raise HTTPException(415, "send slices as application/octet-stream")
    body = await request.body()
    if len(body) > MAX_SLICE:
        raise HTTPException(413, f"a slice is at most {MAX_SLICE} bytes")
    return body


@router.post(
    "",
    status_code=201,
    responses={200: {"model": FileStatusBody}, 201: {"model": FileStatusBody}},
    dependencies=[READ],
)
def open_session(
    request: Request,
    session: SessionDep,
    blobs: BlobsDep,
    node_id: NodeId,
    index: Index,
    body: SessionOpen,
    caller: CallerDep,
    settings: SettingsDep,
) -> Response:
    """Open a transfer (or look a file up): the answer is the file status, and the session URL."""
    if body.request in (FileRequest.OPEN_TO_RECEIVE, FileRequest.OPEN_TO_RECEIVE_RA):
        demand(caller, Scope.write)  # the server receives: the caller writes the file
    if body.request == FileRequest.DIRECTORY_LOOKUP:
        return file_status(transfers.lookup(session, node_id, index))
    if body.slice_size > settings.max_slice_bytes:
        raise Invalid(f"slices are at most {settings.max_slice_bytes} bytes", loc=("slice_size",))
    if body.window > settings.max_window:
        raise Invalid(f"windows are at most {settings.max_window} slices", loc=("window",))
    now = utcnow()
    quotas.check_transfers(
        session,
        caller.key,
        settings.max_transfers_per_token,
        now,
        anonymous_limit=settings.anonymous_max_transfers,
    )
    opened = transfers.open_session(session, blobs, node_id, index, body, now, caller=caller)
    return file_status(opened, 201, {"Location": f"{request.url.path}/{opened.session}"})


@router.get("/{sid}", response_model=FileStatusBody, dependencies=[READ])
def get_session(
    session: SessionDep, caller: CallerDep, node_id: NodeId, index: Index, sid: SessionId
) -> Response:
    """The session's file status (the nvoFileStatus a LonWorks initiator polls)."""
    return file_status(transfers.status(session, node_id, index, sid, utcnow(), caller=caller))


@router.put("/{sid}/position", response_model=FileStatusBody, dependencies=[READ])
def set_session_position(
    session: SessionDep,
    caller: CallerDep,
    node_id: NodeId,
    index: Index,
    sid: SessionId,
    body: Position,
) -> Response:
    """SNVT_file_pos for a random-access read."""
    return file_status(
        transfers.set_position(session, node_id, index, sid, body, utcnow(), caller=caller)
    )


@router.get(
    "/{sid}/slices/{n}",
    response_class=Response,
    responses={200: {"content": {"application/octet-stream": {}}}},
    dependencies=[READ],
)
async def read_slice(
    reads: FileReadsDep,
    caller: CallerDep,
    node_id: NodeId,
    index: Index,
    sid: SessionId,
    n: SliceNumber,
) -> Response:
    """Slice ``n``; shorter than the slice size (or empty) when it is the last.

    Reading writes nothing: the receive timeout runs from the last open,
    position or ack.  ``api.fast_paths`` answers this route ahead of the router.
    """
    return await downloads.slice_response(reads, caller, node_id, index, sid, n, utcnow())


@router.put(
    "/{sid}/slices/{n}",
    response_model=FileStatusBody,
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
def write_slice(
    session: SessionDep,
    settings: SettingsDep,
    caller: CallerDep,
    node_id: NodeId,
    index: Index,
    sid: SessionId,
    n: SliceNumber,
    data: Annotated[bytes, Depends(slice_body)],
) -> Response:
    """Write slice ``n`` of a receive session; a short slice ends the file."""
    body, headers = transfers.write_slice(
        session, node_id, index, sid, n, data, utcnow(), settings.max_file_bytes, caller=caller
    )
    return file_status(body, headers=headers)


@router.post("/{sid}/ack", response_model=FileStatusBody, dependencies=[READ])
async def acknowledge_slices(
    acks: AcksDep, caller: CallerDep, node_id: NodeId, index: Index, sid: SessionId, body: Ack
) -> Response:
    """The receiver acknowledges a window (next_packet = window size) or asks for a resend.

    ``api.fast_paths`` answers this route ahead of the router: a window's
    acknowledgement costs as much as its slices otherwise.
    """
    return await downloads.ack_response(acks, caller, node_id, index, sid, body, utcnow())


@router.delete("/{sid}", response_model=FileStatusBody, dependencies=[READ])
def close_session(
    session: SessionDep,
    settings: SettingsDep,
    blobs: BlobsDep,
    caller: CallerDep,
    node_id: NodeId,
    index: Index,
    sid: SessionId,
    discard: Annotated[bool, Query(description="FR_CLOSE_DELETE_FILE")] = False,
) -> Response:
    """Close: a written file is published atomically with its new ETag, or discarded.

    A written mesh must load and not be degenerate, or the close is refused (422)."""
    return file_status(
        transfers.close(
            session,
            blobs,
            node_id,
            index,
            sid,
            utcnow(),
            caller=caller,
            discard=discard,
            inspect=inspector(settings),
            quota=settings.node_quota_bytes,
        )
    )
