"""Saved simulation states: versioned plain data, read back across formats, never code."""

from __future__ import annotations

import logging
import pickle
import random
import zlib
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import orjson
import pytest

from lom.sims import SimCreate
from sim_bridge import checkpoint
from sim_bridge.seed import seed
from sim_bridge.sim.run import RunConfig, Simulation
from sim_bridge.sim_run import SimRun, fresh_simulation
from sim_bridge.specs import seed_specs
from storage import orm

FORMAT_1 = Path(__file__).parent / "data" / "learning-seed11-3s.format1.checkpoint"
"""Written by format 1's code: a learning run of the seed's ELMA, seed 11, at t = 3 s."""


def row_of(request: SimCreate, saved: bytes | None) -> orm.SimRunRow:
    now = datetime(2026, 1, 1, tzinfo=UTC)
    return orm.SimRunRow(
        n=1,
        robot=request.robot,
        request=request.model_dump(mode="json"),
        state="running",
        speed=1.0,
        log_offset_s=0.0,
        public={},
        checkpoint=saved,
        created_at=now,
        updated_at=now,
    )


@pytest.mark.parametrize(
    ("controller", "gait", "profile"),
    [
        ("afsm", "tripod", "elma"),
        ("afsm", "tripod", "genghis"),
        ("afsm", "single", "elma"),
        ("learning", "tripod", "elma"),
        ("cpg-positioning", "single", "elma"),
        ("cpg-sequencing", "tripod", "elma"),
        ("cpg-heartbeat", "tripod", "genghis"),
    ],
)
def test_a_resumed_run_equals_one_that_never_stopped(controller, gait, profile):
    config = RunConfig(controller=controller, gait=gait, profile=profile, seed=5)
    whole = Simulation(config, seed_specs(), random.Random(5))
    whole.run_for(2.5)
    saved = checkpoint.dumps(whole)
    whole.run_for(3.0)

    resumed = checkpoint.simulation(checkpoint.loads(saved))
    assert resumed.now == 2.5
    resumed.run_for(3.0)

    assert resumed.to_state() == whole.to_state()
    assert resumed.record is not None
    assert whole.record is not None
    assert resumed.record.data == whole.record.data  # every leg change, tick by tick


def test_a_checkpoint_is_json_with_a_format_and_no_code():
    sim = Simulation(RunConfig(controller="learning", seed=1), seed_specs())
    sim.run_for(1.0)
    document = orjson.loads(zlib.decompress(checkpoint.dumps(sim)))

    assert document["format"] == checkpoint.FORMAT
    version, internal, _ = document["sim"]["rng"]
    assert (version, tuple(internal)) == sim.rng.getstate()[:2]


def test_format_1_is_read_back_and_goes_on_deterministically():
    request = SimCreate(controller="learning", seed=11)
    run = SimRun.restored(row_of(request, FORMAT_1.read_bytes()))
    assert run.sim.now == pytest.approx(3.0)
    assert (run.sampled_to, run.window_start) == (2.95, 250)
    run.sim.run_for(4.0)

    never_stopped = fresh_simulation(request, seed_specs())
    never_stopped.run_for(7.0)
    assert run.sim.to_state() == never_stopped.to_state()
    assert any(leg.learner and leg.learner.updates for leg in run.sim.legs)


def test_a_saved_run_keeps_its_last_ten_seconds_of_packets():
    request = SimCreate(seed=2)
    sim = fresh_simulation(request, seed_specs())
    run = SimRun(
        id="sim-1", n=1, robot="elma", request=request, sim=sim, log_offset_s=0.0,
        created_at=datetime(2026, 1, 1, tzinfo=UTC),
    )  # fmt: skip
    sim.run_for(15.0)
    with run.lock:
        restored = SimRun.restored(row_of(request, run.checkpoint()))

    ticks = restored.sim.bus.log_ticks
    assert len(ticks) < len(sim.bus.log_ticks)
    assert ticks[0] >= sim.clock.tick - 1000
    assert list(ticks) == [t for t in sim.bus.log_ticks if t >= ticks[0]]


def saved_with(**changes: Any) -> bytes:
    sim = Simulation(RunConfig(), seed_specs())
    document = orjson.loads(zlib.decompress(checkpoint.dumps(sim)))
    document.update(changes)
    return zlib.compress(orjson.dumps(document))


@pytest.mark.parametrize(
    "raw",
    [
        zlib.compress(pickle.dumps({"sim": None})),
        b"not compressed at all",
        zlib.compress(b"[1, 2]"),
        saved_with(format=checkpoint.FORMAT + 1),
        saved_with(format=0),
        zlib.compress(b" " * (checkpoint.MAX_BYTES + 1)),
    ],
    ids=["pickle", "raw", "not-an-object", "newer", "older-unknown", "inflates-too-far"],
)
def test_what_is_not_a_readable_checkpoint_is_refused(raw):
    with pytest.raises(checkpoint.Unreadable):
        checkpoint.simulation(checkpoint.loads(raw))


def test_a_checkpoint_that_does_not_describe_a_run_is_refused():
    document = checkpoint.loads(saved_with())
    del document["sim"]["legs"][0]["alpha"]
    with pytest.raises(checkpoint.Unreadable):
        checkpoint.simulation(document)


def test_a_migration_brings_an_older_format_forward(monkeypatch):
    """The chain the next format will use: each function takes its format one step on."""
    current = orjson.loads(zlib.decompress(saved_with()))
    older = {**current, "format": 0, "seed_was": current["config"].pop("seed")}

    def from_0(document: dict[str, Any]) -> dict[str, Any]:
        document["config"]["seed"] = document.pop("seed_was")
        return document

    monkeypatch.setitem(checkpoint.MIGRATIONS, 0, from_0)
    document = checkpoint.loads(zlib.compress(orjson.dumps(older)))
    assert document["format"] == checkpoint.FORMAT
    assert checkpoint.simulation(document).config.seed == 0


def test_an_old_pickled_state_restarts_the_run_from_its_request(database, app, caplog):
    """The decision for pickles left in a database: dropped with a warning, never loaded."""
    request = SimCreate(controller="afsm", seed=4)
    with database.write() as session:
        seed(session, app.state.services.blobs)
        row = row_of(request, zlib.compress(pickle.dumps({"sim": "anything"})))
        row.log_offset_s = 20.0
        session.add(row)
        session.flush()
        with caplog.at_level(logging.WARNING, logger="sim_bridge.sim_run"):
            run = SimRun.restored(row)

    assert "saved state is dropped" in caplog.text
    assert run.sim.now == 0.0
    assert run.sampled_to == 19.5  # the samples of earlier runs are kept
    assert run.sim.to_state() == fresh_simulation(request, seed_specs()).to_state()
