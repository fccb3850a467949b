"""LonMark-style transfer sessions over a node's files, kept in the database.

Because the session (position, acknowledged window, written slices) is a
row, a client can resume after a dropped connection and any server process
can serve its next slice.  Reads pin the file's content (its sha256) at
open; writes collect slices and publish the file atomically at close.
Random-access writes are not offered (the protocol makes them optional):
asking for one answers FS_ACCESS_UNAVAIL.
"""

from __future__ import annotations

import secrets
from datetime import datetime, timedelta

from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session

from lom.errors import Conflict, Gone, Invalid, NotFound, OutOfRange, TooLarge
from lom.file_transfer import (
    DEFAULT_TIMEOUT_MS,
    FileRequest,
    FileStatus,
    FileStatusBody,
    Position,
    SessionOpen,
)
from lom.files import FIRST_FREE, check_name
from storage import files, nodes, orm
from storage.blobs import BlobStore

READS = {FileRequest.OPEN_TO_SEND, FileRequest.OPEN_TO_SEND_RA}


def lookup(session: Session, node_id: str, index: int) -> FileStatusBody:
    """FR_DIRECTORY_LOOKUP: the file's descriptor, without opening anything."""
    count = len(files.directory(session, node_id).files)
    try:
        info = files.get(session, node_id, index).info
    except NotFound as exc:
        raise NotFound(exc.message, loc=("index",), extra={"file_status": "FS_LOOKUP_ERR"}) from exc
    return FileStatusBody(
        status=FileStatus.LOOKUP_OK,
        number_of_files=count,
        selected_file=index,
        name=info.name,
        size=info.size,
        etag=info.etag,
    )


def open_session(
    session: Session,
    blobs: BlobStore,
    node_id: str,
    index: int,
    request: SessionOpen,
    now: datetime,
) -> FileStatusBody:
    if request.request == FileRequest.OPEN_TO_RECEIVE_RA:
        raise Invalid(
            "random-access writes are not offered",
            loc=("request",),
            extra={"file_status": FileStatus.ACCESS_UNAVAIL},
        )
    node_pk = nodes.pk_of(session, node_id)
    timeout = request.receive_timeout_ms or DEFAULT_TIMEOUT_MS
    row = orm.TransferSession(
        id=secrets.token_hex(16),
        node_pk=node_pk,
        file_index=index,
        request=request.request.value,
        slice_size=request.slice_size,
        window=request.window,
        receive_timeout_ms=timeout,
        acked_window=0,
        next_slice=0,
        ended=False,
        created_at=now,
        expires_at=now + timedelta(milliseconds=timeout),
        name=request.name,
        media_type=request.media_type,
        sha256=None,
        size=0,
        rw_ptr=0,
        rw_length=0,
    )
    if request.request in READS:
        try:
            stored = files.get(session, node_id, index)
        except NotFound as exc:
            raise NotFound(
                exc.message, loc=("index",), extra={"file_status": FileStatus.OPEN_FAIL}
            ) from exc
        # pin the content: a file replaced mid-transfer does not change under the reader
        row.sha256 = (
            stored.info.sha256 if stored.content is None else blobs.put(session, stored.content)
        )
        row.size = row.rw_length = stored.size
        row.status = (
            FileStatus.SEEK_WAIT
            if request.request == FileRequest.OPEN_TO_SEND_RA
            else FileStatus.XFER_UNDERWAY
        ).value
    else:
        if index < FIRST_FREE:
            raise Conflict(
                f"file {index} is generated and cannot be written",
                loc=("index",),
                extra={"file_status": FileStatus.ACCESS_UNAVAIL},
            )
        if request.name is None:
            raise Invalid("a receive session names the file it writes", loc=("name",))
        check_name(request.name)
        row.status = FileStatus.XFER_UNDERWAY.value
    session.add(row)
    session.flush()
    return _body(session, node_id, row)


def status(session: Session, node_id: str, index: int, sid: str, now: datetime) -> FileStatusBody:
    row = _session(session, node_id, index, sid, now, refresh=False)
    return _body(session, node_id, row)


def set_position(
    session: Session, node_id: str, index: int, sid: str, position: Position, now: datetime
) -> FileStatusBody:
    """SNVT_file_pos for a random-access read: where to start and how much to send."""
    row = _session(session, node_id, index, sid, now)
    if row.request != FileRequest.OPEN_TO_SEND_RA:
        raise Conflict(
            "only a random-access read takes a position",
            loc=("rw_ptr",),
            extra={"file_status": FileStatus.ACCESS_UNAVAIL},
        )
    if position.rw_ptr > row.size:
        raise OutOfRange(
            f"rw_ptr {position.rw_ptr} is past the end ({row.size} bytes)",
            loc=("rw_ptr",),
            extra={"file_status": FileStatus.SEEK_INVALID, "size": row.size},
        )
    row.rw_ptr = position.rw_ptr
    row.rw_length = min(position.rw_length, row.size - position.rw_ptr)
    row.acked_window = row.next_slice = 0
    row.status = FileStatus.XFER_UNDERWAY.value
    return _body(session, node_id, row)


def read_slice(
    session: Session, blobs: BlobStore, node_id: str, index: int, sid: str, n: int, now: datetime
) -> tuple[bytes, dict[str, str]]:
    """Slice ``n`` of the transfer and the headers that place it."""
    row = _session(session, node_id, index, sid, now)
    if row.request not in READS:
        raise Conflict(
            "this session receives; it has no slices to read",
            loc=("n",),
            extra={"file_status": FileStatus.ACCESS_UNAVAIL},
        )
    if row.status == FileStatus.SEEK_WAIT:
        raise Conflict(
            "set the position first (PUT .../position)",
            loc=("n",),
            extra={"file_status": FileStatus.SEEK_WAIT},
        )
    final = row.rw_length // row.slice_size
    if n > final:
        raise OutOfRange(
            f"slice {n} is past the end; the last is {final}",
            loc=("n",),
            extra={"file_status": FileStatus.SEEK_INVALID, "last_slice": final},
        )
    if n // row.window != row.acked_window:
        raise _window_error(row, f"slice {n} is outside the current window")
    start = row.rw_ptr + n * row.slice_size
    stop = min(start + row.slice_size, row.rw_ptr + row.rw_length)
    assert row.sha256 is not None
    data = b"".join(blobs.read(session, row.sha256, start, stop)) if stop > start else b""
    headers = {
        "Slice-Offset": str(start),
        "Slice-Window": str(n // row.window),
        "Slice-Packet": str(n % row.window),
    }
    if len(data) < row.slice_size:
        headers["Slice-Final"] = "?1"
    return data, headers


def acknowledge(
    session: Session,
    node_id: str,
    index: int,
    sid: str,
    window: int,
    next_packet: int,
    now: datetime,
) -> FileStatusBody:
    """The receiver's word on a window: all of it (next_packet = window size) or resend from P."""
    row = _session(session, node_id, index, sid, now)
    if window != row.acked_window:
        raise _window_error(row, f"window {window} is not the current one")
    if not 0 <= next_packet <= row.window:
        raise Invalid(f"next_packet runs from 0 to {row.window}", loc=("next_packet",))
    if next_packet == row.window:
        row.acked_window += 1
    return _body(session, node_id, row)


def write_slice(
    session: Session,
    node_id: str,
    index: int,
    sid: str,
    n: int,
    data: bytes,
    now: datetime,
    max_bytes: int,
) -> tuple[FileStatusBody, dict[str, str]]:
    row = _session(session, node_id, index, sid, now)
    if row.request in READS:
        raise Conflict(
            "this session sends; it takes no slices",
            loc=("n",),
            extra={"file_status": FileStatus.ACCESS_UNAVAIL},
        )
    if len(data) > row.slice_size:
        raise TooLarge(f"a slice is at most {row.slice_size} bytes", loc=("body",))
    if row.ended or n != row.next_slice:
        raise _window_error(row, f"slice {n} is out of sequence")
    if row.size + len(data) > max_bytes:
        raise TooLarge(f"files are at most {max_bytes} bytes", loc=("body",))
    session.add(orm.TransferSlice(session_id=row.id, seq=n, data=data))
    row.size += len(data)
    row.next_slice += 1
    row.ended = len(data) < row.slice_size
    headers = {"Slice-Next": str(row.next_slice)}
    if row.ended or row.next_slice % row.window == 0:
        row.acked_window = row.next_slice // row.window
        headers["Slice-Ack"] = f"window={n // row.window}; next_packet={n % row.window + 1}"
    session.flush()
    return _body(session, node_id, row), headers


def close(
    session: Session,
    blobs: BlobStore,
    node_id: str,
    index: int,
    sid: str,
    now: datetime,
    *,
    discard: bool,
) -> FileStatusBody:
    """FR_CLOSE_FILE (a write is published atomically) or FR_CLOSE_DELETE_FILE (discarded)."""
    row = _session(session, node_id, index, sid, now)
    etag = None
    if row.request not in READS and not discard:
        data = b"".join(
            session.scalars(
                select(orm.TransferSlice.data)
                .where(orm.TransferSlice.session_id == row.id)
                .order_by(orm.TransferSlice.seq)
            )
        )
        assert row.name is not None
        info = files.put(
            session,
            blobs,
            node_id,
            row.file_index,
            name=row.name,
            media_type=row.media_type or "application/octet-stream",
            data=data,
        )
        etag = info.etag
    body = _body(session, node_id, row)
    session.execute(delete(orm.TransferSession).where(orm.TransferSession.id == row.id))
    return body.model_copy(
        update={"status": FileStatus.XFER_OK, "etag": etag or body.etag, "session": None}
    )


def _session(
    session: Session, node_id: str, index: int, sid: str, now: datetime, *, refresh: bool = True
) -> orm.TransferSession:
    node_pk = nodes.pk_of(session, node_id)
    row = session.scalars(
        select(orm.TransferSession)
        .where(
            orm.TransferSession.id == sid,
            orm.TransferSession.node_pk == node_pk,
            orm.TransferSession.file_index == index,
        )
        .with_for_update()
    ).one_or_none()
    if row is None:
        raise NotFound(f"no transfer session {sid!r}", loc=("session",))
    if now > row.expires_at:
        # the request rolls back on this error, so the row stays as it was: expired by its time
        raise Gone(
            f"session {sid} timed out after {row.receive_timeout_ms} ms",
            loc=("session",),
            extra={"file_status": FileStatus.TIMEOUT_ERR},
        )
    timeout = timedelta(milliseconds=row.receive_timeout_ms)
    # refresh only once half the timeout has gone: most slices then write nothing
    if refresh and row.expires_at - now < timeout / 2:
        row.expires_at = now + timeout
    return row


def _window_error(row: orm.TransferSession, message: str) -> Conflict:
    expected = row.next_slice if row.request not in READS else row.acked_window * row.window
    return Conflict(
        f"{message}; expected slice {expected}",
        loc=("n",),
        extra={
            "file_status": FileStatus.WINDOW_ERR,
            "expected_slice": expected,
            "expected_offset": row.rw_ptr + expected * row.slice_size,
        },
    )


def _body(session: Session, node_id: str, row: orm.TransferSession) -> FileStatusBody:
    count = (
        session.scalar(
            select(func.count())
            .select_from(orm.NodeFile)
            .where(orm.NodeFile.node_pk == row.node_pk)
        )
        or 0
    )
    return FileStatusBody(
        status=FileStatus(row.status),
        number_of_files=int(count) + len(files.GENERATED),
        selected_file=row.file_index,
        name=row.name,
        size=row.size,
        etag=files.etag(row.sha256) if row.sha256 else None,
        session=row.id,
        request=FileRequest(row.request),
        slice_size=row.slice_size,
        window_size=row.window,
        window=row.acked_window,
        next_slice=row.next_slice,
        rw_ptr=row.rw_ptr,
        rw_length=row.rw_length,
        expires_at=row.expires_at,
    )
