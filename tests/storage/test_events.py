"""The event log and each process's hub: commit order, replay, nothing from a rollback."""

from __future__ import annotations

import asyncio
from typing import Any

import pytest

from storage import events
from storage.db import Database
from storage.runtime.hub import Hub

pytestmark = pytest.mark.anyio


@pytest.fixture
def committed(engine: Any) -> Any:
    """A database whose writes commit (the hub reads on its own connections), emptied after."""
    database = Database(engine)
    yield database
    with database.write() as s:
        s.execute(events.orm.Event.__table__.delete())


def rolled_back(database: Database) -> None:
    with database.write() as s:
        events.emit(s, "node/a", "nv", {"n": "never"})
        raise RuntimeError("rolled back")


def emit(database: Database, *entries: tuple[str, str, dict[str, Any]]) -> None:
    with database.write() as s:
        for topic, kind, data in entries:
            events.emit(s, topic, kind, data)


async def test_a_subscriber_gets_committed_entries_in_order_and_nothing_rolled_back(committed):
    hub = Hub(committed, poll_s=0.05)
    await hub.start()
    try:
        sub = await hub.subscribe(frozenset({"node/a"}))
        emit(committed, ("node/a", "nv", {"n": 1}), ("node/b", "nv", {"n": 2}))
        with pytest.raises(RuntimeError, match="rolled back"):
            rolled_back(committed)
        emit(committed, ("node/a", "lom", {"n": 3}))
        got = [await sub.get(5), await sub.get(5)]
        assert [(e.kind, e.data["n"]) for e in got if e] == [("nv", 1), ("lom", 3)]
        assert got[0]
        assert got[1]
        assert got[0].seq < got[1].seq
        with pytest.raises(TimeoutError):
            await sub.get(0.2)  # not node/b's, not the rolled-back one
    finally:
        await hub.aclose()


async def test_a_subscription_after_an_id_replays_then_goes_live_without_a_gap(committed):
    emit(committed, *[("run/x", "pose", {"i": i}) for i in range(5)])
    hub = Hub(committed, poll_s=0.05)
    await hub.start()
    try:
        with committed.read() as s:
            first = events.after(s, 0, topics=frozenset({"run/x"}))
        sub = await hub.subscribe(frozenset({"run/x"}), after=first[1].seq)
        emit(committed, ("run/x", "pose", {"i": 5}))
        seen = []
        for _ in range(4):
            entry = await sub.get(5)
            assert entry is not None
            seen.append(entry.data["i"])
        assert seen == [2, 3, 4, 5]
    finally:
        await hub.aclose()


async def test_a_subscriber_that_falls_behind_is_let_go_marked_lagged(committed, monkeypatch):
    from storage.runtime import hub as hub_module

    monkeypatch.setattr(hub_module, "QUEUE", 3)
    hub = Hub(committed, poll_s=0.05)
    await hub.start()
    try:
        sub = await hub.subscribe(frozenset({"run/y"}))
        emit(committed, *[("run/y", "pose", {"i": i}) for i in range(10)])
        await hub.sync()
        got = [e async for e in sub]
        assert sub.lagged
        assert len(got) < 10
    finally:
        await hub.aclose()


async def test_listeners_hear_every_process_and_sync_is_a_barrier(committed, engine):
    other = Database(engine)  # another process, as far as the hub can tell: it is not woken
    heard: list[int] = []
    hub = Hub(committed, poll_s=30)
    await hub.start()
    try:
        hub.listen(lambda e: e.topic == events.TOKENS, lambda e: heard.append(e.data["i"]))
        emit(other, (events.TOKENS, "revoked", {"i": 1}))
        if committed.postgres:  # NOTIFY wakes the hub however the commit came
            for _ in range(100):
                if heard:
                    break
                await asyncio.sleep(0.05)
        await hub.sync()
        assert heard == [1]
    finally:
        await hub.aclose()


async def test_a_client_too_far_behind_gets_the_newest_entries_not_the_oldest(
    committed, monkeypatch
):
    from storage.runtime import hub as hub_module

    monkeypatch.setattr(hub_module, "REPLAY_LIMIT", 3)
    emit(committed, *[("run/z", "pose", {"i": i}) for i in range(6)])
    hub = Hub(committed, poll_s=0.05)
    await hub.start()
    try:
        sub = await hub.subscribe(frozenset({"run/z"}), after=0)
        got = [await sub.get(5) for _ in range(3)]
        assert [e.data["i"] for e in got if e] == [3, 4, 5]
    finally:
        await hub.aclose()


SAVED = "node/savepoints"


def failing_savepoint(session: Any) -> None:
    with events.savepoint(session):
        events.emit(session, SAVED, "nv", {"n": "in the failed savepoint"})
        raise RuntimeError("this batch alone")


def told(session: Any) -> list[str]:
    return [e.data["n"] for e in events.after(session, 0, topics=frozenset({SAVED}))]


def test_a_savepoint_keeps_the_entries_around_it_and_forgets_its_own(committed):
    with committed.write() as s:
        events.emit(s, SAVED, "nv", {"n": "before"})
        with pytest.raises(RuntimeError):
            failing_savepoint(s)
        with events.savepoint(s):
            events.emit(s, SAVED, "nv", {"n": "in a released savepoint"})
        # a released savepoint appends nothing yet (nor takes the log's lock): the commit does
        assert told(s) == []
    with committed.read() as s:
        assert told(s) == ["before", "in a released savepoint"]
