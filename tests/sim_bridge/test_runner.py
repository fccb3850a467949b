"""Leading runs: a run that cannot be rebuilt ends as failed, and the claims go on."""

from __future__ import annotations

import pytest
from sqlalchemy import update

from lom.sims import SimCreate
from sim_bridge.runner import Runs
from sim_bridge.seed import seed
from storage import orm

pytestmark = pytest.mark.anyio


async def test_a_run_whose_robot_is_gone_fails_and_the_claims_go_on(database, app):
    with database.write() as session:
        seed(session, app.state.services.blobs)
    made = await app.state.services.runs.create(SimCreate(controller="afsm", seed=1))
    await app.state.services.runs.aclose()  # its process goes, leaving the run to the next
    with database.write() as session:  # and its robot is gone meanwhile
        session.execute(update(orm.SimRunRow).values(robot="gone-robot"))
    heir = Runs(database, app.state.settings, app.state.services.hub)
    try:
        await heir.start()  # claims at once: this raised when the robot's specs were not found
        with database.read() as session:
            row = session.get(orm.SimRunRow, int(made.id.removeprefix("sim-")))
            assert row is not None
            assert (row.state, row.leader) == ("failed", None)
            assert "cannot be resumed" in (row.error or "")
        assert (await heir.get(made.id)).state == "failed"
    finally:
        await heir.aclose()
