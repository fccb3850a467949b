"""LonMark-style transfer sessions over a node's files, kept in the database.

Because the session (position, acknowledged window, written slices) is a
row, a client can resume after a dropped connection and any server process
can serve its next slice.  Reads pin the file's content (its sha256) at
open; writes collect slices and publish the file atomically at close.
Random-access writes are not offered (the protocol makes them optional):
asking for one answers FS_ACCESS_UNAVAIL.  Sessions long timed out are
purged when a new one opens.

A session is its opener's alone: every lookup of one takes the caller and
answers anyone else exactly as it answers for an id that does not exist
(:func:`require_opener`), so its id tells a stranger nothing and gets them
nothing.  The id is 128 random bits, the only proof an anonymous opener
holds.
"""

from __future__ import annotations

import secrets
from collections.abc import Mapping, Sequence
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import Select, and_, bindparam, delete, func, select, update
from sqlalchemy.orm import Session

from lom.access import Principal
from lom.errors import Conflict, Invalid, NotFound, OutOfRange, TooLarge
from lom.file_transfer import (
    DEFAULT_TIMEOUT_MS,
    READS,
    FileRequest,
    FileStatus,
    FileStatusBody,
    Position,
    SessionOpen,
    SessionState,
    acknowledgement,
    check_alive,
    renewed_expiry,
    slice_span,
    window_error,
)
from lom.files import FIRST_FREE, Inspector, check_name
from storage import files, nodes, orm
from storage.files.blobs import BlobStore

PURGE_AFTER = timedelta(days=1)
"""How long a timed-out session still answers 410 before it is forgotten (then 404)."""
ID_BYTES = 16
"""A session id's random bytes (128 bits, 32 hex digits)."""
NOBODY = ""
"""The owner of a row that names none: no caller's key is empty, so nobody reaches it."""
_SESSIONS = orm.TransferSession.__table__


def no_session(sid: str) -> NotFound:
    """What a session that does not exist answers, and one the caller did not open."""
    return NotFound(f"no transfer session {sid!r}", loc=("session",))


def session_probe(columns: Sequence[str]) -> Select[Any]:
    """The loop-side readers' one probe for a session, binding ``sid``, ``index`` and
    ``node_id`` (compiled where it runs: :func:`storage.runtime.loop.sqlite_loop.loop_sql`).

    A row whatever is missing (none: no node; one without a session: no
    session), so a stranger's session and a missing one cost the same.
    ``columns`` are the session's, ``node_pk`` the node's.
    """
    node = orm.Node.__table__
    picked = [node.c.pk if c == "node_pk" else _SESSIONS.c[c] for c in columns]
    on = and_(
        _SESSIONS.c.node_pk == node.c.pk,
        _SESSIONS.c.id == bindparam("sid"),
        _SESSIONS.c.file_index == bindparam("index"),
    )
    probe = select(*picked).select_from(node.outerjoin(_SESSIONS, on))
    return probe.where(node.c.id == bindparam("node_id"))


FILE_COUNT = (
    select(func.count())
    .select_from(orm.NodeFile.__table__)
    .where(orm.NodeFile.__table__.c.node_pk == bindparam("node_pk"))
)
"""How many files the node (``node_pk``) has: a status body says it."""


def require_opener(caller: Principal, owner: str | None, missing: NotFound) -> None:
    """Refuse ``caller`` what ``owner`` opened (a session, an upload) exactly as ``missing``."""
    caller.require_owner(owner or NOBODY, missing)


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
    *,
    caller: Principal,
) -> FileStatusBody:
    """A new session, owned by ``caller``: only it may use or close it."""
    if request.request == FileRequest.OPEN_TO_RECEIVE_RA:
        raise Invalid(
            "random-access writes are not offered",
            loc=("request",),
            extra={"file_status": FileStatus.ACCESS_UNAVAIL},
        )
    node_pk = nodes.pk_of(session, node_id)
    session.execute(
        delete(orm.TransferSession).where(orm.TransferSession.expires_at < now - PURGE_AFTER)
    )
    timeout = request.receive_timeout_ms or DEFAULT_TIMEOUT_MS
    row = orm.TransferSession(
        id=secrets.token_hex(ID_BYTES),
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
        token_id=caller.key,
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
    return _body(session, row)


def status(
    session: Session, node_id: str, index: int, sid: str, now: datetime, *, caller: Principal
) -> FileStatusBody:
    row = _session(session, node_id, index, sid, now, caller, refresh=False)
    return _body(session, row)


def set_position(
    session: Session,
    node_id: str,
    index: int,
    sid: str,
    position: Position,
    now: datetime,
    *,
    caller: Principal,
) -> FileStatusBody:
    """SNVT_file_pos for a random-access read: where to start and how much to send."""
    row = _session(session, node_id, index, sid, now, caller)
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
    return _body(session, row)


def read_slice(
    session: Session,
    blobs: BlobStore,
    node_id: str,
    index: int,
    sid: str,
    n: int,
    now: datetime,
    *,
    caller: Principal,
) -> tuple[bytes, dict[str, str]]:
    """Slice ``n`` of the transfer and the headers that place it.

    A read writes nothing: as on LonWorks, the receive timeout runs from the
    receiver's last word (open, position, ack), not from each slice sent.
    """
    row = _session(session, node_id, index, sid, now, caller, refresh=False, lock=False)
    span = slice_span(state_of(_values(row)), n)
    assert row.sha256 is not None
    data = b"".join(blobs.read(session, row.sha256, span.start, span.stop))
    return data, span.headers(len(data), row.slice_size)


def acknowledge(
    session: Session,
    node_id: str,
    index: int,
    sid: str,
    window: int,
    next_packet: int,
    now: datetime,
    *,
    caller: Principal,
) -> FileStatusBody:
    """The receiver's word on a window: all of it (next_packet = window size) or resend from P.

    Core statements rather than the ORM: an acknowledgement comes with every
    window, and this way it costs half as much.
    """
    # the node first, then its session: as in _session, a missing session and another
    # caller's are the same two lookups and the same error
    node_pk = nodes.pk_of(session, node_id)
    found = session.execute(
        select(_SESSIONS)
        .where(
            _SESSIONS.c.id == sid,
            _SESSIONS.c.node_pk == node_pk,
            _SESSIONS.c.file_index == index,
        )
        .with_for_update()
    ).one_or_none()
    if found is None:
        raise no_session(sid)
    values = dict(found._mapping)
    require_opener(caller, values["token_id"], no_session(sid))
    changes = acknowledgement(state_of(values), window, next_packet, now)
    if changes:
        session.execute(
            update(orm.TransferSession)
            .where(orm.TransferSession.id == sid)
            .values(**changes)
            .execution_options(synchronize_session=False)
        )
        values.update(changes)
    return _body(session, values)


def write_slice(
    session: Session,
    node_id: str,
    index: int,
    sid: str,
    n: int,
    data: bytes,
    now: datetime,
    max_bytes: int,
    *,
    caller: Principal,
) -> tuple[FileStatusBody, dict[str, str]]:
    row = _session(session, node_id, index, sid, now, caller)
    if row.request in READS:
        raise Conflict(
            "this session sends; it takes no slices",
            loc=("n",),
            extra={"file_status": FileStatus.ACCESS_UNAVAIL},
        )
    if len(data) > row.slice_size:
        raise TooLarge(f"a slice is at most {row.slice_size} bytes", loc=("body",))
    if row.ended or n != row.next_slice:
        raise window_error(state_of(_values(row)), f"slice {n} is out of sequence")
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
    return _body(session, row), headers


def close(
    session: Session,
    blobs: BlobStore,
    node_id: str,
    index: int,
    sid: str,
    now: datetime,
    *,
    caller: Principal,
    discard: bool,
    inspect: Inspector,
    quota: int | None = None,
) -> FileStatusBody:
    """FR_CLOSE_FILE (a write is published atomically) or FR_CLOSE_DELETE_FILE (discarded).

    A written mesh must pass ``inspect`` first: a broken one raises, the
    request rolls back, and the session stays open to be discarded.
    """
    row = _session(session, node_id, index, sid, now, caller)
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
        media = row.media_type or "application/octet-stream"
        info = files.put(
            session,
            blobs,
            node_id,
            row.file_index,
            name=row.name,
            media_type=media,
            data=data,
            mesh=inspect(data, row.name, media),
            quota=quota,
        )
        etag = info.etag
    body = _body(session, row)
    session.execute(delete(orm.TransferSession).where(orm.TransferSession.id == row.id))
    return body.model_copy(
        update={"status": FileStatus.XFER_OK, "etag": etag or body.etag, "session": None}
    )


def _session(
    session: Session,
    node_id: str,
    index: int,
    sid: str,
    now: datetime,
    caller: Principal,
    *,
    refresh: bool = True,
    lock: bool = True,
) -> orm.TransferSession:
    """The session ``caller`` opened as ``sid``; anyone else's is as missing as no session."""
    node_pk = nodes.pk_of(session, node_id)
    query = select(orm.TransferSession).where(
        orm.TransferSession.id == sid,
        orm.TransferSession.node_pk == node_pk,
        orm.TransferSession.file_index == index,
    )
    row = session.scalars(query.with_for_update() if lock else query).one_or_none()
    if row is None:
        raise no_session(sid)
    require_opener(caller, row.token_id, no_session(sid))  # before its timeout (410)
    state = state_of(_values(row))
    # the request rolls back on this error, so the row stays as it was: expired by its time
    check_alive(state, now)
    renewed = renewed_expiry(state, now) if refresh else None
    if renewed is not None:
        row.expires_at = renewed
    return row


def _values(row: orm.TransferSession) -> dict[str, Any]:
    """The row's columns by name, as a Core select gives them."""
    return {column.key: getattr(row, column.key) for column in _SESSIONS.columns}


def state_of(values: Mapping[str, Any]) -> SessionState:
    return SessionState(
        id=values["id"],
        request=FileRequest(values["request"]),
        status=FileStatus(values["status"]),
        slice_size=values["slice_size"],
        window=values["window"],
        acked_window=values["acked_window"],
        next_slice=values["next_slice"],
        rw_ptr=values["rw_ptr"],
        rw_length=values["rw_length"],
        receive_timeout_ms=values["receive_timeout_ms"],
        expires_at=values["expires_at"],
    )


def _body(session: Session, row: orm.TransferSession | Mapping[str, Any]) -> FileStatusBody:
    values = row if isinstance(row, Mapping) else _values(row)
    count = session.execute(FILE_COUNT, {"node_pk": values["node_pk"]}).scalar_one()
    return status_body(values, int(count))


def status_body(v: Mapping[str, Any], stored_files: int) -> FileStatusBody:
    """The file status of a session row; ``stored_files`` counts the node's stored files."""
    return FileStatusBody(
        status=FileStatus(v["status"]),
        number_of_files=stored_files + len(files.GENERATED),
        selected_file=v["file_index"],
        name=v["name"],
        size=v["size"],
        etag=files.etag(v["sha256"]) if v["sha256"] else None,
        session=v["id"],
        request=FileRequest(v["request"]),
        slice_size=v["slice_size"],
        window_size=v["window"],
        window=v["acked_window"],
        next_slice=v["next_slice"],
        rw_ptr=v["rw_ptr"],
        rw_length=v["rw_length"],
        expires_at=v["expires_at"],
    )
