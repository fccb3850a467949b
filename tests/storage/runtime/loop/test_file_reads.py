"""SqliteFileReads (raw connection, on the event loop) agrees with FileReads (ORM session).

The app fixture reads through the test's uncommitted transaction, which only
the ORM path can see; here the data is committed to a SQLite file, so both
readers see it and every answer and every error can be compared.
"""

from collections.abc import Iterator
from datetime import timedelta
from typing import Any

import pytest
from sqlalchemy import update

from lom.access import SYSTEM, Principal, Scope
from lom.errors import LomError, NotFound
from lom.file_transfer import FileRequest, SessionOpen
from lom.node import NodeCreate
from storage import files, nodes, orm
from storage.config import Settings
from storage.db import Database, make_engine
from storage.files import transfers
from storage.files.blobs import DatabaseBlobs
from storage.runtime.loop.file_reads import FileReads, SqliteFileReads
from storage.runtime.loop.sqlite_loop import sqlite_path
from storage.types import utcnow
from tests.conftest import fresh_database_url

pytestmark = pytest.mark.anyio
DATA = bytes((i * 7 + 3) % 256 for i in range(1000))
OPENER = Principal("0" * 12, "opener", frozenset({Scope.read}))
STRANGER = Principal("1" * 12, "stranger", frozenset(Scope))


@pytest.fixture
def readers(tmp_path) -> Iterator[tuple[FileReads, FileReads, Database]]:
    with fresh_database_url("sqlite", tmp_path) as url:
        database = Database(make_engine(Settings(database_url=url)))
        blobs = DatabaseBlobs(64)
        with database.write() as s:
            nodes.create_node(s, NodeCreate(id="a", name="A"), actor=SYSTEM)
            files.put(s, blobs, "a", 2, name="d.bin", media_type="application/x-d", data=DATA)
        path = sqlite_path(database)
        assert path is not None
        fast = SqliteFileReads(database, blobs, path)
        yield fast, FileReads(database, blobs), database
        fast.close()
        database.dispose()


async def outcome(call: Any) -> Any:
    try:
        return await call
    except LomError as exc:
        return (type(exc), exc.message, exc.issues, exc.extra)


@pytest.mark.parametrize(("node", "index"), [("a", 2), ("a", 3), ("b", 2), ("a", 0), ("a", 1)])
async def test_find(readers, node, index):
    fast, slow, _ = readers
    assert await outcome(fast.find(node, index)) == await outcome(slow.find(node, index))


async def test_every_range_crossing_chunks(readers):
    fast, slow, _ = readers
    stored = await fast.find("a", 2)
    for start in (0, 1, 63, 64, 65, 127, 500, 999, 1000):
        for length in (0, 1, 32, 64, 65, 200, 1000):
            stop = min(start + length, len(DATA))
            got = await fast.read(stored, start, stop)
            assert got == await slow.read(stored, start, stop) == DATA[start:stop]


def _open(database: Database, request: FileRequest, index: int = 2, **fields: Any) -> str:
    with database.write() as s:
        body = SessionOpen(request=request, window=4, **fields)
        opened = transfers.open_session(
            s, DatabaseBlobs(64), "a", index, body, utcnow(), caller=OPENER
        )
    assert opened.session is not None
    return opened.session


async def test_slices_and_their_errors(readers):
    fast, slow, database = readers
    now = utcnow()
    send = _open(database, FileRequest.OPEN_TO_SEND)
    cases = [("a", 2, send, n) for n in (0, 3, 4, 31, 32)]
    cases += [("b", 2, send, 0), ("a", 3, send, 0), ("a", 2, "0" * 32, 0)]
    ra = _open(database, FileRequest.OPEN_TO_SEND_RA)
    receive = _open(database, FileRequest.OPEN_TO_RECEIVE, 5, name="w.bin")
    cases += [("a", 2, ra, 0), ("a", 5, receive, 0)]
    for case in cases:
        mine = await outcome(fast.slice(*case, now, caller=OPENER))
        assert mine == await outcome(slow.slice(*case, now, caller=OPENER)), case
    unknown = "0" * 32
    for index, sid in ((2, send), (2, ra), (5, receive)):  # another's is as missing as none
        for reader in (fast, slow):
            theirs = await outcome(reader.slice("a", index, sid, 0, now, caller=STRANGER))
            missing = await outcome(reader.slice("a", index, unknown, 0, now, caller=STRANGER))
            assert repr(theirs).replace(sid, unknown) == repr(missing)
            assert theirs[0] is NotFound
    with database.write() as s:
        for window in range(7):
            transfers.acknowledge(s, "a", 2, send, window, 4, now, caller=OPENER)
    last = await fast.slice("a", 2, send, 31, now, caller=OPENER)
    assert last == await slow.slice("a", 2, send, 31, now, caller=OPENER)
    assert last[0] == DATA[992:]
    assert last[1]["Slice-Final"] == "?1"
    with database.write() as s:
        s.execute(update(orm.TransferSession).values(expires_at=now - timedelta(seconds=1)))
    late = await outcome(fast.slice("a", 2, send, 31, now, caller=OPENER))
    assert late == await outcome(slow.slice("a", 2, send, 31, now, caller=OPENER))
    assert late[3]["file_status"] == "FS_TIMEOUT_ERR"
