"""Run rows at the storage level: room for a run, leadership fenced by the row, replies kept."""

from __future__ import annotations

from typing import Any

import pytest

from lom.errors import Conflict, NotFound, TooMany
from lom.sims import SimCreate, run_number
from storage import events, orm, sim_runs
from storage.types import utcnow


def added(session: Any, robot: str, *, leader: str = "p-1", max_runs: int = 8) -> orm.SimRunRow:
    return sim_runs.add(
        session,
        SimCreate(robot=robot),
        speed=1.0,
        log_offset_s=0.0,
        leader=leader,
        created_at=utcnow(),
        max_runs=max_runs,
    )


def test_a_robot_has_one_live_run_and_the_server_a_most(session):
    first = added(session, "elma")
    with pytest.raises(Conflict, match="has a run already"):
        added(session, "elma")
    added(session, "elma-2")
    with pytest.raises(TooMany, match="LOM_SIM_MAX_RUNS"):
        added(session, "elma-3", max_runs=2)
    sim_runs.fenced_update(session, first.n, "p-1", {"state": "stopped"})
    added(session, "elma")  # an ended run leaves room for the next of its robot


def test_only_the_leader_the_row_names_writes_it(session):
    row = added(session, "elma", leader="p-1")
    with pytest.raises(sim_runs.Fenced):
        sim_runs.fenced_update(session, row.n, "p-2", {"state": "paused"})
    assert sim_runs.get(session, row.id).state == "created"
    sim_runs.fenced_update(session, row.n, "p-1", {"state": "paused"})
    assert sim_runs.get(session, row.id).state == "paused"


def test_an_ended_run_is_claimed_by_nobody(session):
    row = added(session, "elma")
    assert sim_runs.claim(session, row.n) is not None
    assert sim_runs.live_numbers(session) == [row.n]
    sim_runs.fenced_update(session, row.n, "p-1", {"state": "failed"})
    assert sim_runs.claim(session, row.n) is None
    assert sim_runs.live_numbers(session) == []


def test_a_failed_take_over_ends_the_run_and_says_so(session):
    row = sim_runs.claim(session, added(session, "elma").n)
    assert row is not None
    session.info.pop(events.PENDING, None)
    sim_runs.fail(session, row, "cannot be resumed: gone")
    session.flush()
    stored = sim_runs.get(session, row.id)
    assert (stored.state, stored.leader, stored.error) == (
        "failed",
        None,
        "cannot be resumed: gone",
    )
    ((topic, kind, data),) = session.info[events.PENDING]
    assert (topic, kind, data["state"]) == (events.run_topic(row.id), "state", "failed")


@pytest.mark.parametrize(
    "run_id", ["sim-x", "job-1", "sim-", "sim-1234567890", "sim-\u0661"]
)  # an Arabic-Indic one: a digit, not ASCII
def test_what_is_not_a_run_id_is_no_run(session, run_id):
    assert run_number(run_id) is None
    with pytest.raises(NotFound, match="no simulation run"):
        sim_runs.get(session, run_id)


def test_only_a_kept_reply_is_a_reply(session):
    for kind, data in (("passing", {"error": "busy"}), ("reply", {"ok": 1})):
        session.add(orm.Event(topic="reply/k", kind=kind, data=data, at=utcnow()))
    session.add(orm.Event(topic="reply/other", kind="passing", data={"ok": 2}, at=utcnow()))
    session.flush()
    assert sim_runs.stored_reply(session, "reply/k") == {"ok": 1}
    assert sim_runs.stored_reply(session, "reply/other") is None
