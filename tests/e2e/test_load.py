"""Nothing lost under load: bench/load.py's mixed load, shortened, through a real server.

The load (LOM reads, value batches, slice reads with acknowledgements, routes,
If-Match patches on a hot set of nodes, a running simulation) is bench/load.py's own,
with its locust users; only the site and the time are smaller.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sqlite3
import time

import httpx
import pytest
from sqlalchemy import select
from typer.testing import CliRunner

from api.cli import app as cli
from bench import load
from bench._databases import prepared
from storage import events, orm
from storage.config import Settings
from storage.db import Database
from tests.conftest import fresh_database_url
from tests.e2e.conftest import seeded_database, serving
from tests.e2e.test_sims_live import wait_for

pytestmark = pytest.mark.e2e
NODES = 300
SECONDS = 6
USERS = 12


def test_the_mixed_load_gets_no_503_and_loses_no_frame(backend, tmp_path):
    with fresh_database_url(backend, tmp_path) as url:
        prepared(url, NODES)
        args = argparse.Namespace(nodes=NODES, seconds=SECONDS, users=USERS, rate=500, batch=20)
        rows, end = load.loaded(url, args, tmp_path)
    total = load.total(rows)
    by_name = {r["Name"]: r for r in rows}
    assert int(total["Request Count"]) > 100, "the load did not run"
    assert int(by_name["PATCH If-Match"]["Request Count"]) > 0
    assert int(by_name["POST values"]["Request Count"]) > 0  # each applied whole, or a failure
    assert int(total["Failure Count"]) == 0, rows  # a 503 (or any unintended error) fails
    assert end["losses"]["frames_lost"] == 0
    assert end["sim_time_s"] > 0


def test_frames_the_database_refused_are_merged_into_the_next(tmp_path):
    """Another process holds SQLite's write lock for a while: the run's frames of that
    time fail, are held and carried by the next, so every bandwidth window and every
    pose sample of that time is written after all, and the counters say so."""
    with (
        seeded_database("sqlite", tmp_path) as url,
        serving(url, LOM_SQLITE_BUSY_TIMEOUT_MS="20") as server,
        httpx.Client(base_url=f"{server}/api/v1", headers=server.headers, timeout=30) as api,
    ):
        run = api.post("/sims", json={"robot": "elma"}).json()["id"]
        assert api.post(f"/sims/{run}/start", json={"speed": 1}).status_code == 200
        wait_for(lambda: api.get(f"/sims/{run}").json()["sim_time_s"] > 1.5)
        other = sqlite3.connect(url.removeprefix("sqlite:///"), isolation_level=None)
        other.execute("BEGIN IMMEDIATE")  # another process writing, for 2.5 s
        time.sleep(2.5)
        other.execute("ROLLBACK")
        other.close()
        wait_for(lambda: api.get("/health").json()["losses"]["frames_merged"] > 0)
        time.sleep(1.5)  # frames after the lock: written as they come
        stopped = api.post(f"/sims/{run}/stop").json()
        losses = api.get("/health").json()["losses"]
        said = CliRunner().invoke(cli, ["status", "--server", str(server)])
    assert said.exit_code == 0, said.output  # 1 would say frames were lost
    assert json.loads(said.output)["losses"]["frames_merged"] == losses["frames_merged"]
    assert losses["frames_lost"] == 0
    assert losses["frames_merged"] >= 10  # 25 frames a second were refused for 2.5 s
    database = Database.open(Settings(database_url=url))
    try:
        with database.read() as session:
            windows = session.scalars(
                select(orm.Event.data)
                .where(orm.Event.topic == events.run_topic(run), orm.Event.kind == "bandwidth")
                .order_by(orm.Event.seq)
            ).all()
            times = session.scalars(
                select(orm.PoseSample.t)
                .where(orm.PoseSample.node_id == "elma-leg-l1")
                .order_by(orm.PoseSample.t)
            ).all()
    finally:
        database.dispose()
    # every simulated second's bandwidth window, none missing for the frames refused
    assert [round(w["t"]) for w in windows] == list(range(1, len(windows) + 1))
    assert len(windows) >= int(stopped["sim_time_s"]) - 1
    # the legs' pose samples every 1/25 s, no gap where the lock was
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert times
    assert max(gaps) < 0.1, max(gaps)
