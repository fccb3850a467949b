"""Route budgets through a real server on a 20,000-node generated site.

A heavy k-best route ends within its time budget with the problem while
``/health`` keeps answering (a ratio against the same server idle), and a
client that goes away stops its search: the server's CPU falls idle.
"""

import os
import statistics
import threading
import time

import httpx
import pytest

from bench.abuse import grid_id, health_latencies, write_grid
from tests.conftest import fresh_database_url
from tests.e2e.conftest import serving

pytestmark = pytest.mark.e2e
SIDE = 142
"""142 x 142 = 20,164 rooms, every corridor of difficulty 1: the k best routes tie everywhere."""
HEAVY = {"from": grid_id(0, 0), "to": grid_id(SIDE - 1, SIDE - 1), "k": 10}
TIME_BUDGET_S = 4.0
"""Long enough that a search still running a second after its client left is caught running."""
TICKS = os.sysconf("SC_CLK_TCK")


@pytest.fixture(scope="module")
def server(backend, tmp_path_factory):
    """One server over the grid: out of time after TIME_BUDGET_S, never out of work."""
    env = {"LOM_ROUTE_MAX_SECONDS": str(TIME_BUDGET_S), "LOM_ROUTE_MAX_WORK": str(10**10)}
    with fresh_database_url(backend, tmp_path_factory.mktemp("budgets")) as url:
        write_grid(url, SIDE)
        with serving(url, **env) as base:
            settled(base)
            yield base


def cpu_seconds(pid: int) -> float:
    """User and system CPU the process has used (/proc/<pid>/stat)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def cpu_rate(pid: int, seconds: float) -> float:
    """Cores the process kept busy over the next ``seconds``."""
    before, started = cpu_seconds(pid), time.monotonic()
    time.sleep(seconds)
    return (cpu_seconds(pid) - before) / (time.monotonic() - started)


def settled(base: str) -> None:
    """The graph loaded and its landmarks chosen: no background work left."""
    with httpx.Client(base_url=f"{base}/api/v1", headers=base.headers, timeout=120) as c:
        near = {"from": grid_id(0, 0), "to": grid_id(0, 1)}
        assert c.get("/routes", params=near).status_code == 200
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            status = c.get("/routes/graph").json()
            if status["landmarks"] == status["landmarks_wanted"] and not status["stale_landmarks"]:
                return
            time.sleep(0.1)
    pytest.fail("the landmarks never settled")


def test_a_heavy_k_best_route_ends_in_its_time_budget_while_health_answers(server):
    base = server
    idle = health_latencies(base, 60, pause_s=0.01, headers=base.headers)
    answers: list[tuple[float, httpx.Response]] = []

    def heavy() -> None:
        with httpx.Client(base_url=f"{base}/api/v1", headers=base.headers, timeout=60) as c:
            started = time.monotonic()
            r = c.get("/routes", params=HEAVY)
            answers.append((time.monotonic() - started, r))

    clients = [threading.Thread(target=heavy) for _ in range(4)]  # twice the lane's threads
    for t in clients:
        t.start()
    time.sleep(0.2)
    loaded = health_latencies(base, 60, pause_s=0.01, headers=base.headers)
    for t in clients:
        t.join(timeout=60)
    assert len(answers) == 4
    for took, r in answers:
        assert r.status_code == 503, r.text
        body = r.json()
        assert body["title"] == "Out of time"
        assert body["limit"] == "LOM_ROUTE_MAX_SECONDS"
        assert body["lower"] == ["k", "max_hops"]
        assert r.headers["Retry-After"]
        # the wait for a turn counts: none runs on much past the budget, queued or not
        assert took < TIME_BUDGET_S * 1.5
    idle_median, loaded_median = statistics.median(idle), statistics.median(loaded)
    assert loaded_median < 5 * idle_median + 0.005, (idle_median, loaded_median)


def test_a_client_that_goes_away_stops_its_search(server):
    base = server
    pid = base.process.pid
    resting = cpu_rate(pid, 0.5)
    busy: list[float] = []

    def watch() -> None:
        time.sleep(0.3)
        busy.append(cpu_rate(pid, 0.5))

    watcher = threading.Thread(target=watch)
    watcher.start()
    with (
        httpx.Client(base_url=f"{base}/api/v1", headers=base.headers, timeout=1.0) as c,
        pytest.raises(httpx.ReadTimeout),
    ):
        c.get("/routes", params=HEAVY)  # the client gives up and closes its connection
    watcher.join()
    time.sleep(1.0)  # within a second of the close ...
    after = cpu_rate(pid, 1.0)  # ... the server is idle again
    with httpx.Client(base_url=f"{base}/api/v1", headers=base.headers, timeout=30) as c:
        assert c.get("/health").status_code == 200
    # it was working while the client waited, and stopped long before its deadline
    assert after < busy[0] / 4, (resting, busy, after)
    assert after < max(0.1, 2 * resting), (resting, busy, after)
