"""Leading runs: two ``Runs`` over one database stand for two server processes.

Each holds its own leases (a flock of its own on SQLite, a connection of its
own on PostgreSQL), so they elect leaders as two processes would.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import AsyncIterator, Callable
from typing import Any

import anyio
import pytest
from anyio import to_thread

from lom.errors import Unavailable
from lom.sims import SimCreate, SimPublic, run_number
from sim_bridge.forwarding import RunOp
from sim_bridge.runner import Runs
from sim_bridge.seed import seed
from storage import events, orm, pose_log
from storage.db import Database
from storage.files.blobs import DatabaseBlobs
from storage.runtime.hub import Hub
from tests.conftest import fresh_database_url, settings_for_tests

pytestmark = pytest.mark.anyio


@pytest.fixture
async def process(database: Any, app: Any) -> AsyncIterator[Callable[[], Runs]]:
    """Make another process's share of the runs, over the app's database and hub."""
    with database.write() as session:
        seed(session, app.state.services.blobs)
    made: list[Runs] = []

    def make() -> Runs:
        made.append(Runs(database, app.state.settings, app.state.services.hub))
        return made[-1]

    yield make
    for runs in made:
        await runs.aclose()


def row_of(database: Any, run: SimPublic) -> orm.SimRunRow:
    with database.read() as session:
        row = session.get(orm.SimRunRow, run_number(run.id))
        assert row is not None
        session.expunge(row)
        return row


async def stepped(runs: Runs, ticks: int = 40) -> SimPublic:
    made = await runs.create(SimCreate(controller="afsm", seed=1))
    return SimPublic.model_validate(await runs.call(made.id, RunOp.step, {"ticks": ticks}))


async def test_a_run_led_by_one_process_is_not_taken_by_another(database, process):
    first, second = process(), process()
    made = await stepped(first)
    n = run_number(made.id)
    assert n is not None

    await second.leadership.claim_once()
    assert await second.leadership.lead_now(n) is None
    assert made.id not in second.leadership.led
    assert row_of(database, made).leader == first.leadership.identity


async def test_the_next_process_goes_on_from_the_last_saved_state(database, process):
    first, second = process(), process()
    made = await stepped(first)
    run = first.leadership.led[made.id]
    values = list(run.sim.bus.values)
    saved_to = run.sampled_to
    # frames written after the saved state (a checkpoint comes only every few seconds)
    await to_thread.run_sync(first.driver.frames, [(run, 20)], 0.0, False)
    with database.read() as session:
        assert (pose_log.last_t(session, made.robot) or 0.0) > saved_to
    await first.aclose()  # the first process goes; its run stays live, unled

    await second.leadership.claim_once()
    taken = second.leadership.led[made.id]
    assert (taken.sim.clock.tick, taken.sim.now) == (made.ticks, made.sim_time_s)
    assert list(taken.sim.bus.values) == values
    row = row_of(database, made)
    assert (row.state, row.leader) == ("paused", second.leadership.identity)
    with database.read() as session:  # the pose log ends where the saved state does
        last = pose_log.last_t(session, made.robot)
        said = events.after(session, 0, topics=frozenset({events.run_topic(made.id)}))
    assert last is not None
    assert last <= taken.sampled_to == saved_to  # the samples past the saved state are gone
    states = [entry.data for entry in said if entry.kind == "state"]
    assert states[-1] == {"state": "paused", "t": made.sim_time_s, "error": None, "resumed": True}

    later = SimPublic.model_validate(await second.call(made.id, RunOp.step, {"ticks": 10}))
    assert later.ticks == made.ticks + 10


async def test_a_leader_that_lost_its_lease_unknowingly_writes_nothing_over_its_successor(
    database, process
):
    first, second = process(), process()
    made = await stepped(first)
    n = run_number(made.id)
    assert n is not None
    first.leadership.leases.release(n)  # lost, say, with a connection it has not noticed
    taken = await second.leadership.lead_now(n)
    assert taken is not None

    with pytest.raises(Unavailable, match="moved to another process"):
        await first.call(made.id, RunOp.step, {"ticks": 10})
    assert made.id not in first.leadership.led  # it gave the run up
    assert first.driver.frame_counts.lost == 1
    row = row_of(database, made)
    assert row.leader == second.leadership.identity
    assert row.public["ticks"] == made.ticks  # the lost frames did not reach the row


async def test_a_process_that_lost_a_lease_gives_the_run_up_and_claims_it_afresh(database, process):
    only = process()
    made = await stepped(only)
    before = only.leadership.led[made.id]
    n = run_number(made.id)
    assert n is not None
    only.leadership.leases.release(n)

    await only.leadership.claim_once()  # not its lease any more: rebuilt from the row
    again = only.leadership.led[made.id]
    assert again is not before
    assert (again.sim.clock.tick, again.state) == (made.ticks, "paused")
    assert n in only.leadership.leases.held()


async def test_a_run_never_stepped_is_taken_over_as_it_was_made(database, process):
    first, second = process(), process()
    made = await first.create(SimCreate(controller="afsm", seed=1))
    await first.aclose()

    await second.leadership.claim_once()
    taken = second.leadership.led[made.id]
    row = row_of(database, made)
    assert (taken.id, taken.n, taken.created_at) == (row.id, row.n, row.created_at)
    assert (taken.log_offset_s, taken.state, taken.sim.clock.tick) == (
        made.log_offset_s,
        "created",
        0,
    )


@pytest.fixture
async def committed(backend: str, tmp_path: Any) -> AsyncIterator[Callable[[], Runs]]:
    """Another process over a committed database: a driver's frames run on worker threads,
    each on a connection of its own, which the test's one connection cannot stand for."""
    with fresh_database_url(backend, tmp_path) as url:
        settings = settings_for_tests(url)
        database = Database.open(settings)
        hub = Hub(database, poll_s=settings.event_poll_s)
        await hub.start()
        with database.write() as session:
            seed(session, DatabaseBlobs(chunk_bytes=settings.blob_chunk_bytes))
        made: list[Runs] = []

        def make() -> Runs:
            made.append(Runs(database, settings, hub))
            return made[-1]

        try:
            yield make
        finally:
            for runs in made:
                await runs.aclose()
            await hub.aclose()
            database.dispose()


async def test_a_running_run_taken_over_is_driven_by_its_new_leader(committed):
    first, second = committed(), committed()
    made = await first.create(SimCreate(controller="afsm", seed=1))
    await first.call(made.id, RunOp.step, {"ticks": 10})
    await first.call(made.id, RunOp.start, {"speed": 1.0})
    await first.aclose()  # its row still says running: the next leader goes on with it

    await second.leadership.claim_once()
    taken = second.leadership.led[made.id]
    assert taken.state == "running"
    from_tick = taken.sim.clock.tick
    with anyio.fail_after(10):
        while taken.sim.clock.tick < from_tick + 20:  # 0.2 simulated s at speed 1
            await anyio.sleep(0.05)
    paused = SimPublic.model_validate(await second.call(made.id, RunOp.pause))
    assert paused.ticks >= from_tick + 20
    assert (await committed().get(made.id)).ticks == paused.ticks  # its row, read elsewhere


async def test_a_process_closing_waits_for_the_claim_under_way(committed):
    """A claim runs on a worker thread, on a connection of the database's: a process that
    closed without waiting for it would dispose of the database under it."""
    runs = committed()
    await runs.start()
    entered, release = threading.Event(), threading.Event()
    healthy = runs.leadership.leases.healthy

    def slow_check() -> bool:
        entered.set()
        release.wait(10)
        return healthy()

    runs.leadership.leases.healthy = slow_check  # type: ignore[method-assign]
    assert await to_thread.run_sync(entered.wait, 10)  # the next claim is under way
    closing = asyncio.get_running_loop().create_task(runs.aclose())
    await anyio.sleep(0.3)
    assert not closing.done()
    release.set()
    with anyio.fail_after(10):
        await closing


async def test_a_call_forwarded_while_the_run_changes_hands_reaches_the_new_leader(committed):
    """The heir holds the lease but does not lead the run yet when the call is sent, so it
    does not take the call; once the row names it, the call is sent to it again."""
    first, caller, heir = committed(), committed(), committed()
    made = await first.create(SimCreate(controller="afsm", seed=1))
    await first.call(made.id, RunOp.step, {"ticks": 10})
    await first.aclose()  # the leader goes: its run stays live
    n = run_number(made.id)
    assert await to_thread.run_sync(heir.leadership.leases.acquire, n)  # taking it over
    heir.listen()
    calling = asyncio.get_running_loop().create_task(caller.call(made.id, RunOp.pause))
    await anyio.sleep(0.3)  # sent to a leader that is gone, and to no one else
    assert not calling.done()
    assert await heir.leadership.lead_now(n) is not None
    with anyio.fail_after(10):  # well within the forward timeout
        paused = SimPublic.model_validate(await calling)
    assert paused.state == "paused"
    assert paused.ticks == 10
