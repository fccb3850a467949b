"""A simulation running in a real server: the stream, lesions, pausing, persisted poses."""

import json
import time
from collections.abc import Iterator

import httpx
import pytest
from websockets.sync.client import connect

from models3d import elma_body

pytestmark = pytest.mark.e2e


def events(client: httpx.Client, url: str) -> Iterator[tuple[str, dict]]:
    """Server-sent events as (event, data), parsed as the spec says."""
    with client.stream("GET", url, timeout=30) as response:
        assert response.status_code == 200
        assert response.headers["content-type"].startswith("text/event-stream")
        kind, data = "message", []
        for line in response.iter_lines():
            if line == "":
                if data:
                    yield kind, json.loads("\n".join(data))
                kind, data = "message", []
            elif line.startswith("event:"):
                kind = line[6:].strip()
            elif line.startswith("data:"):
                data.append(line[5:].strip())


def wait_for(check, seconds: float = 20.0):
    """Poll until ``check()`` is truthy (a liveness wait, not a performance bound)."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        found = check()
        if found:
            return found
        time.sleep(0.05)
    raise AssertionError("the condition did not come true")


@pytest.fixture
def api(server) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=f"{server}/api/v1", headers=server.headers, timeout=30) as client:
        yield client


def test_a_running_simulation_streams_poses_that_match_the_kinematics(api):
    run = api.post("/sims", json={"controller": "afsm", "gait": "tripod"}).json()
    assert api.post(f"/sims/{run['id']}/start", json={"speed": 2}).json()["state"] == "running"
    poses, times, nv_seen = 0, [], False
    for kind, data in events(api, f"/sims/{run['id']}/stream"):
        if kind == "pose":
            poses += 1
            times.append(data["t"])
            for leg in data["legs"]:
                expected = elma_body.foot_position(leg["leg"], leg["alpha"], leg["beta"])
                assert leg["foot"] == pytest.approx(list(expected), abs=1e-9)
        elif kind == "nv":
            nv_seen = True
        if poses >= 30 and nv_seen:
            break
    assert times == sorted(times)
    assert times[-1] > times[0]
    # the server keeps answering while it runs
    assert api.get("/nodes/elma-head/lom").status_code == 200

    paused = api.post(f"/sims/{run['id']}/pause").json()
    assert paused["state"] == "paused"
    assert api.get(f"/sims/{run['id']}").json()["sim_time_s"] == paused["sim_time_s"]
    for leg in paused["legs"]:  # the last frame was persisted: REST reads the same pose
        stored = api.get(f"/nodes/{leg['node']}/nv/nvoAlphaPos").json()["value"]
        assert stored == pytest.approx(leg["alpha"], abs=0.011)
    assert api.post(f"/sims/{run['id']}/stop").json()["state"] == "stopped"


def test_a_lesion_reaches_a_running_simulation(api):
    run = api.post("/sims", json={"controller": "afsm", "gait": "tripod"}).json()
    api.post(f"/sims/{run['id']}/start", json={"speed": 4})
    assert api.put(f"/sims/{run['id']}/lesions/l2", json={"contact": "off"}).status_code == 200

    def l2_off() -> bool:
        legs = api.get(f"/sims/{run['id']}").json()["legs"]
        return not next(leg for leg in legs if leg["leg"] == "l2")["contact"]

    wait_for(l2_off)
    state = api.get(f"/sims/{run['id']}").json()
    assert state["state"] == "running"
    api.delete(f"/sims/{run['id']}")


def test_bad_calls_leave_a_running_simulation_undisturbed(api):
    run = api.post("/sims", json={"robot": "elma-2", "gait": "single"}).json()
    api.post(f"/sims/{run['id']}/start", json={"speed": 3})
    refused = [
        api.post(f"/sims/{run['id']}/start", json={"speed": -1}),
        api.post(f"/sims/{run['id']}/step", json={"ticks": 10}),  # running: 409
        api.put(f"/sims/{run['id']}/lesions/x9", json={"contact": "on"}),
        api.put("/nodes/elma-2-leg-l1/nv/nvoAlphaPos", json={"value": 1}),
        api.post("/sims", json={"robot": "elma-2"}),
    ]
    assert [r.status_code for r in refused] == [422, 409, 422, 409, 409]
    assert all(r.headers["content-type"] == "application/problem+json" for r in refused)
    before = api.get(f"/sims/{run['id']}").json()["sim_time_s"]
    wait_for(lambda: api.get(f"/sims/{run['id']}").json()["sim_time_s"] > before + 0.5)
    assert api.get(f"/sims/{run['id']}").json()["state"] == "running"
    api.delete(f"/sims/{run['id']}")


def test_racing_creations_of_one_robot_make_one_run(api, server):
    from concurrent.futures import ThreadPoolExecutor

    def create(_: int) -> int:
        with httpx.Client(
            base_url=f"{server}/api/v1", headers=server.headers, timeout=30
        ) as client:
            return client.post("/sims", json={"robot": "elma-2"}).status_code

    with ThreadPoolExecutor(4) as pool:
        codes = sorted(pool.map(create, range(4)))
    assert codes == [201, 409, 409, 409]
    for run in api.get("/sims").json()["items"]:
        api.delete(f"/sims/{run['id']}")


def test_a_stream_ends_when_its_run_stops(api, server):
    run = api.post("/sims", json={"robot": "elma-2"}).json()
    api.post(f"/sims/{run['id']}/start", json={"speed": 1})
    seen = []
    for kind, _ in events(api, f"/sims/{run['id']}/stream"):
        seen.append(kind)
        if seen.count("pose") == 3:
            with httpx.Client(
                base_url=f"{server}/api/v1", headers=server.headers, timeout=30
            ) as other:
                other.post(f"/sims/{run['id']}/stop")
    assert seen[-1] == "state"  # the stream closed itself after saying the run stopped
    api.delete(f"/sims/{run['id']}")


def test_runs_of_two_robots_go_on_side_by_side(api, server):
    with httpx.Client(base_url=f"{server}/api/v1", headers=server.headers, timeout=30) as client:
        made = [client.post("/sims", json={"robot": r}).json()["id"] for r in ("elma", "elma-2")]
        for run in made:
            client.post(f"/sims/{run}/start", json={"speed": 5})

        def both_moved() -> bool:
            return all(client.get(f"/sims/{run}").json()["sim_time_s"] > 1.0 for run in made)

        wait_for(both_moved)
        for run in made:
            client.delete(f"/sims/{run}")


def test_the_websocket_carries_the_same_frames(api, server):
    run = api.post("/sims", json={"controller": "cpg-sequencing", "gait": "pair"}).json()
    api.post(f"/sims/{run['id']}/start", json={"speed": "max"})
    url = server.replace("http://", "ws://") + f"/api/v1/sims/{run['id']}/ws"
    with connect(url, open_timeout=10) as socket:
        first = json.loads(socket.recv(timeout=10))
        assert first["event"] == "state"
        kinds = set()
        while "pose" not in kinds or "bandwidth" not in kinds:
            kinds.add(json.loads(socket.recv(timeout=10))["event"])
    state = api.post(f"/sims/{run['id']}/stop").json()
    assert state["sim_time_s"] > 1.0  # as fast as it goes: well ahead of the wall
    assert state["bandwidth"]["packets_per_s"] > 0
