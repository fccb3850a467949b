"""The SQLite write gate: a process's writers take turns in arrival order."""

import threading
import time

import pytest
from sqlalchemy import select

from storage import orm
from storage.config import Settings
from storage.db import Database, WriteGate, WriteQueueTimeout
from storage.migrate import upgrade
from storage.types import utcnow


def _queued(gate: WriteGate, count: int) -> None:
    deadline = time.monotonic() + 10
    while gate.waiting < count:
        assert time.monotonic() < deadline, "the writers never queued"
        time.sleep(0.001)


def test_writers_enter_in_the_order_they_came() -> None:
    gate = WriteGate()
    order: list[int] = []
    gate.enter(1.0)

    def writer(i: int) -> None:
        with gate.held(10.0):
            order.append(i)

    threads = []
    for i in range(8):
        thread = threading.Thread(target=writer, args=(i,))
        thread.start()
        _queued(gate, i + 1)  # each queued before the next comes
        threads.append(thread)
    others: list[bool] = []
    newcomer = threading.Thread(target=lambda: others.append(gate.try_enter()))
    newcomer.start()
    newcomer.join(10)
    assert others == [False]  # nobody slips in ahead of the queue
    gate.leave()
    for thread in threads:
        thread.join(10)
    assert order == list(range(8))
    assert gate.turns == 8
    assert gate.waiting == 0
    assert gate.try_enter()  # free again
    gate.leave()


def test_a_writer_that_waits_too_long_gives_up_and_leaves_the_queue() -> None:
    gate = WriteGate()
    gate.enter(1.0)
    said: list[BaseException] = []

    def impatient() -> None:
        try:
            gate.enter(0.05)
        except WriteQueueTimeout as exc:
            said.append(exc)

    thread = threading.Thread(target=impatient)
    thread.start()
    thread.join(10)
    assert len(said) == 1
    assert "LOM_SQLITE_WRITE_QUEUE_MS" in str(said[0])
    assert gate.waiting == 0
    assert gate.timeouts == 1
    gate.leave()
    entered: list[bool] = []
    thread = threading.Thread(target=lambda: entered.append(gate.try_enter()))
    thread.start()
    thread.join(10)
    assert entered == [True]  # the one who gave up did not keep a place


def test_a_holder_may_write_again_inside_its_turn() -> None:
    gate = WriteGate()
    others: list[bool] = []
    with gate.held(1.0), gate.held(1.0):
        thread = threading.Thread(target=lambda: others.append(gate.try_enter()))
        thread.start()
        thread.join(10)
    assert others == [False]  # another thread did not get in meanwhile
    assert gate.try_enter()
    gate.leave()


def test_the_gate_counts_its_turns_and_how_long_they_held_it() -> None:
    gate = WriteGate()
    with gate.held(1.0), gate.held(1.0):  # one turn, entered twice
        time.sleep(0.05)
    gate.enter(1.0)
    seen = gate.counts()
    assert seen["writes"] == 2
    assert seen["held_s"] >= 0.05
    assert seen["longest_held_ms"] >= 50
    assert seen["waited"] == 0
    waited = threading.Thread(target=lambda: (gate.enter(10.0), gate.leave()))
    waited.start()
    _queued(gate, 1)
    time.sleep(0.02)
    gate.leave()
    waited.join(10)
    seen = gate.counts()
    assert seen["writes"] == 3  # the one that waited took its turn too
    assert seen["waited"] == 1
    assert seen["longest_wait_ms"] >= 20
    assert seen["timeouts"] == 0
    assert gate.waiting == 0


def test_one_process_writers_never_meet_the_busy_handler(tmp_path) -> None:
    """With no busy timeout at all, every concurrent SQLite write would fail on contention
    but for the gate: sixteen threads writing at once all succeed."""
    url = f"sqlite:///{tmp_path / 'gate.db'}"
    settings = Settings(database_url=url, sqlite_busy_timeout_ms=0)
    database = Database.open(settings)
    upgrade(database.engine)
    other = Database.open(settings)  # a second engine on the file shares the process's gate
    assert database.gate is other.gate is not None
    failures: list[BaseException] = []

    def writer(db: Database, i: int) -> None:
        try:
            for j in range(10):
                with db.write() as session:
                    session.add(
                        orm.AdjacencyChange(revision=i * 100 + j, node_id=f"n-{i}", at=utcnow())
                    )
                    session.flush()
                    time.sleep(0.001)  # hold the lock a while, as a real write does
        except BaseException as exc:
            failures.append(exc)

    threads = [
        threading.Thread(target=writer, args=(database if i % 2 else other, i)) for i in range(16)
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(60)
    try:
        assert failures == []
        with database.read() as session:
            assert len(session.scalars(select(orm.AdjacencyChange)).all()) == 160
    finally:
        database.dispose()
        other.dispose()


def test_what_a_read_writes_is_lost(tmp_path) -> None:
    """Production's read() rolls back: a write there would vanish, so the tests' database
    refuses one outright (below)."""
    database = Database.open(Settings(database_url=f"sqlite:///{tmp_path / 'read.db'}"))
    upgrade(database.engine)
    try:
        with database.read() as session:
            session.add(orm.AdjacencyChange(revision=1, node_id="lost", at=utcnow()))
            session.flush()
        with database.read() as session:
            assert session.scalars(select(orm.AdjacencyChange)).all() == []
    finally:
        database.dispose()


def test_the_tests_database_refuses_a_write_inside_a_read(database) -> None:
    with database.read() as session:
        session.add(orm.AdjacencyChange(revision=1, node_id="lost", at=utcnow()))
        with pytest.raises(AssertionError, match=r"a write inside database\.read"):
            session.flush()
    with database.write() as session:  # a write inside write() is kept, a read inside it too
        session.add(orm.AdjacencyChange(revision=1, node_id="kept", at=utcnow()))
        session.flush()
    with database.read() as session:
        assert [c.node_id for c in session.scalars(select(orm.AdjacencyChange))] == ["kept"]
