"""SqliteAcks (written on the event loop) agrees with Acks (a worker thread, SQLAlchemy)."""

import sqlite3
from collections.abc import Iterator
from datetime import timedelta
from functools import partial
from types import SimpleNamespace
from typing import Any

import anyio
import pytest
from sqlalchemy import select, text
from sqlalchemy.exc import OperationalError

from lom.access import SYSTEM, Principal, Scope
from lom.errors import LomError
from lom.file_transfer import FileRequest, SessionOpen
from lom.node import NodeCreate
from storage import files, nodes, orm
from storage.config import Settings
from storage.db import Database
from storage.files import transfers
from storage.files.blobs import DatabaseBlobs
from storage.runtime.loop.acks import Acks, SqliteAcks, WindowAck
from storage.runtime.loop.sqlite_loop import sqlite_path
from storage.types import utcnow
from tests.conftest import fresh_database_url

pytestmark = pytest.mark.anyio
DATA = bytes(range(200)) * 5
OPENER = Principal("0" * 12, "opener", frozenset({Scope.read}))
STRANGER = Principal("1" * 12, "stranger", frozenset(Scope))


@pytest.fixture
def database(tmp_path) -> Iterator[Database]:
    with fresh_database_url("sqlite", tmp_path) as url:
        database = Database.open(Settings(database_url=url))
        with database.write() as s:
            nodes.create_node(s, NodeCreate(id="a", name="A"), actor=SYSTEM)
            files.put(s, DatabaseBlobs(64), "a", 2, name="d.bin", media_type="x/y", data=DATA)
        yield database
        database.dispose()


@pytest.fixture
def acks(database) -> Iterator[tuple[Acks, Acks]]:
    path = sqlite_path(database)
    assert path is not None
    fast = SqliteAcks(database, path)
    yield fast, Acks(database)
    fast.close()


def _open(database: Database, timeout_ms: int = 30_000) -> str:
    body = SessionOpen(request=FileRequest.OPEN_TO_SEND, window=4, receive_timeout_ms=timeout_ms)
    with database.write() as s:
        opened = transfers.open_session(s, DatabaseBlobs(64), "a", 2, body, utcnow(), caller=OPENER)
    assert opened.session is not None
    return opened.session


def _row(database: Database, sid: str) -> Any:
    """The stored row as the ORM reads it (the raw writer must leave it readable)."""
    with database.read() as s:
        row = s.scalars(select(orm.TransferSession).where(orm.TransferSession.id == sid)).one()
        return SimpleNamespace(acked_window=row.acked_window, expires_at=row.expires_at)


async def outcome(call: Any, sid: str = "") -> Any:
    try:
        body = await call
    except LomError as exc:
        return (type(exc), exc.message.replace(sid, "SID"), len(exc.issues), exc.extra)
    return body.model_dump(exclude={"session", "expires_at"})


async def test_the_same_answers_and_errors(database, acks):
    fast, slow = acks
    mine, theirs = _open(database), _open(database)
    now = utcnow()
    steps = [
        ("a", 2, 0, 4),  # the whole window
        ("a", 2, 1, 2),  # a resend from packet 2
        ("a", 2, 0, 4),  # not the current window
        ("a", 2, 1, 5),  # more packets than the window holds
        ("a", 3, 1, 4),  # another file
        ("b", 2, 1, 4),  # another node
        ("a", 2, 1, 4),
    ]
    for node_id, index, window, packet in steps:
        one = await outcome(
            fast.acknowledge(WindowAck(node_id, index, mine, window, packet, now), caller=OPENER),
            mine,
        )
        two = await outcome(
            slow.acknowledge(WindowAck(node_id, index, theirs, window, packet, now), caller=OPENER),
            theirs,
        )
        assert one == two, (node_id, index, window, packet)
    assert _row(database, mine).acked_window == _row(database, theirs).acked_window == 2
    unknown = "0" * 32
    missing = await outcome(fast.acknowledge(WindowAck("a", 2, unknown, 0, 4, now), caller=OPENER))
    assert missing == await outcome(
        slow.acknowledge(WindowAck("a", 2, unknown, 0, 4, now), caller=OPENER)
    )
    # another caller's acknowledgement is a missing session's, and writes nothing
    for ack in (fast, slow):
        refused = await outcome(
            ack.acknowledge(WindowAck("a", 2, mine, 2, 4, now), caller=STRANGER), mine
        )
        assert refused == await outcome(
            ack.acknowledge(WindowAck("a", 2, unknown, 2, 4, now), caller=STRANGER), unknown
        )
    assert _row(database, mine).acked_window == 2


async def test_the_timeout_restarts_and_reads_back_through_the_orm(database, acks):
    fast, _ = acks
    sid = _open(database, timeout_ms=1000)
    opened = _row(database, sid).expires_at
    later = opened - timedelta(milliseconds=100)  # more than half the timeout gone
    body = await fast.acknowledge(WindowAck("a", 2, sid, 0, 4, later), caller=OPENER)
    stored = _row(database, sid)
    assert stored.expires_at == body.expires_at == later + timedelta(seconds=1)
    gone = await outcome(
        fast.acknowledge(
            WindowAck("a", 2, sid, 1, 4, stored.expires_at + timedelta(0, 1)), caller=OPENER
        )
    )
    assert gone[3]["file_status"] == "FS_TIMEOUT_ERR"
    assert _row(database, sid).acked_window == 1  # the failed ack wrote nothing


async def test_a_busy_database_sends_the_ack_to_a_worker(database, acks):
    fast, _ = acks
    sid = _open(database)
    # a writer of this process holds SQLite's lock: the ack waits for it in a worker
    async with anyio.create_task_group() as group:
        with database.write() as s:
            s.execute(text("UPDATE nodes SET name = 'A!' WHERE id = 'a'"))
            group.start_soon(
                partial(fast.acknowledge, WindowAck("a", 2, sid, 0, 4, utcnow()), caller=OPENER)
            )
            await anyio.sleep(0.05)
            assert _row(database, sid).acked_window == 0
    assert _row(database, sid).acked_window == 1
    path = database.engine.url.database
    assert path is not None
    other = sqlite3.connect(path, isolation_level=None)  # another process's writer
    other.execute("BEGIN IMMEDIATE")
    async with anyio.create_task_group() as group:
        group.start_soon(
            partial(fast.acknowledge, WindowAck("a", 2, sid, 1, 4, utcnow()), caller=OPENER)
        )
        await anyio.sleep(0.05)
        other.execute("COMMIT")
    other.close()
    assert _row(database, sid).acked_window == 2


class _FailingCommit:
    """A connection whose next COMMIT fails, as on a full disk."""

    def __init__(self, real: sqlite3.Connection) -> None:
        self.real = real

    def execute(self, sql: str, *args: Any) -> Any:
        if sql == "COMMIT":
            raise sqlite3.OperationalError("disk I/O error")
        return self.real.execute(sql, *args)

    def close(self) -> None:
        self.real.close()


async def test_a_failed_commit_loses_the_ack_and_leaves_nobody_locked_out(database, acks):
    fast, _ = acks
    assert isinstance(fast, SqliteAcks)
    sid = _open(database)
    fast.connection._connection = _FailingCommit(fast.connection.get())  # type: ignore[assignment]
    with pytest.raises(OperationalError):
        await fast.acknowledge(WindowAck("a", 2, sid, 0, 4, utcnow()), caller=OPENER)
    assert _row(database, sid).acked_window == 0
    with database.write() as s:  # SQLite's write lock was released with the connection
        s.execute(text("UPDATE nodes SET name = 'A!' WHERE id = 'a'"))
    body = await fast.acknowledge(WindowAck("a", 2, sid, 0, 4, utcnow()), caller=OPENER)
    assert body.window == _row(database, sid).acked_window == 1
