"""Routes and agents through real uvicorn processes: edits seen across processes, agent jobs."""

import time

import httpx
import psutil
import pytest

from tests.e2e.conftest import seeded_database, serving
from tests.e2e.test_sims_live import wait_for

pytestmark = pytest.mark.e2e
TO_SEMINAR = {"from": "lab-access", "to": "seminar-room"}


def test_an_edit_through_one_process_reroutes_the_other_at_once(two_servers):
    one, two = two_servers
    with (
        httpx.Client(base_url=f"{one}/api/v1", headers=one.headers) as a,
        httpx.Client(base_url=f"{two}/api/v1", headers=two.headers) as b,
    ):
        assert a.get("/routes", params=TO_SEMINAR).json()["cost"] == 13.0
        assert b.get("/routes", params=TO_SEMINAR).json()["cost"] == 13.0
        r = b.patch(
            "/nodes/stairs-1",
            json={"in_service": False},
            headers={"Content-Type": "application/merge-patch+json"},
        )
        assert r.status_code == 200
        assert a.get("/routes", params=TO_SEMINAR).json()["cost"] == 15.0
        r = a.patch(
            "/nodes/stairs-1",
            json={"in_service": True},
            headers={"Content-Type": "application/merge-patch+json"},
        )
        assert r.status_code == 200
        assert b.get("/routes", params=TO_SEMINAR).json()["cost"] == 13.0


def test_agent_jobs_run_in_the_background_and_report_progress(backend, tmp_path):
    with (
        seeded_database(backend, tmp_path) as url,
        serving(url, LOM_AGENT_WAIT_S="0") as base,
        httpx.Client(base_url=f"{base}/api/v1", headers=base.headers) as c,
    ):
        r = c.post("/agents", json={"task": "locate", "from": "seminar-room", "tag": "tag-1001"})
        assert r.status_code in (201, 202)
        job = r.json()
        assert r.headers["Location"] == f"/api/v1/agents/{job['id']}"
        deadline = time.monotonic() + 30
        while job["status"] == "running" and time.monotonic() < deadline:
            time.sleep(0.05)
            job = c.get(r.headers["Location"].removeprefix("/api/v1")).json()
        assert job["status"] == "done"
        assert job["result"]["found"]["node"] == "lab-store"
        assert job["visits"] == len(job["trace"])


def agent_workers(server: psutil.Process) -> list[psutil.Process]:
    """The server's agent worker processes (spawned by multiprocessing)."""
    return [
        p
        for p in server.children(recursive=True)
        if any("spawn_main" in part for part in p.cmdline())
    ]


def test_a_dead_agent_worker_is_replaced_and_workers_end_with_their_server(backend, tmp_path):
    locate = {"task": "locate", "from": "seminar-room", "tag": "tag-1001"}
    with (
        seeded_database(backend, tmp_path) as url,
        serving(url) as base,
        httpx.Client(base_url=f"{base}/api/v1", headers=base.headers) as c,
    ):
        server = psutil.Process(base.process.pid)

        def walked() -> dict:
            """A job sent and followed to its end: a worker's first walk (its start, its
            imports) may take longer than POST /agents waits, which is no failure."""
            job = c.post("/agents", json=locate).json()
            return wait_for(
                lambda: (now := c.get(f"/agents/{job['id']}").json())["status"] != "running" and now
            )

        assert walked()["status"] == "done"
        workers = agent_workers(server)
        assert workers, "agents walk in worker processes"
        for worker in workers:
            worker.kill()
        psutil.wait_procs(workers, timeout=10)
        job = walked()
        assert (job["status"], job["result"]["found"]["node"]) == ("done", "lab-store")
        workers = agent_workers(server)
        assert workers
        base.process.kill()  # no shutdown: the workers notice their parent is gone
        _, alive = psutil.wait_procs(workers, timeout=10)
        assert not alive


def test_agents_walking_when_their_server_stops_end_failed_saying_so(backend, tmp_path):
    from bench.abuse import grid_id, write_grid  # the bench's site, written as import would
    from storage import orm
    from storage.config import Settings
    from storage.db import Database

    with seeded_database(backend, tmp_path) as url:
        write_grid(url, 100)  # 10,000 rooms: a walk through them all takes seconds
        lost = {"task": "locate", "from": grid_id(0, 0), "tag": "nowhere"}  # visits them all
        with (
            serving(url, LOM_AGENT_WAIT_S="0") as base,
            httpx.Client(base_url=f"{base}/api/v1", headers=base.headers) as c,
        ):
            jobs = [c.post("/agents", json=lost).json() for _ in range(3)]
            assert [j["status"] for j in jobs] == ["running"] * 3  # two walk, one waits
            base.process.terminate()  # a clean shutdown, while they walk
            base.process.wait(timeout=30)
        database = Database.open(Settings(database_url=url))
        try:
            with database.read() as s:
                for job in jobs:
                    row = s.get(orm.AgentJob, job["id"])
                    assert row is not None
                    assert (row.status, row.message) == ("failed", "the server stopped the agent")
        finally:
            database.dispose()
