"""Simulation runs over the API, stepped inside requests: what they persist and refuse.

Running ones (a driver on its own thread) are tested against a real server in
tests/e2e/test_sims_live.py; here the test's single connection is shared.
"""

from typing import Any

import pytest

from lom.access import Scope
from models3d import elma_body
from sim_bridge.seed import seed
from tests.conftest import api_client, make_token, socket_answer, socket_close_code
from tests.factories import problem_fields

pytestmark = pytest.mark.anyio


@pytest.fixture
def seeded(database, app):
    with database.write() as s:
        seed(s, app.state.services.blobs)


async def create(client, **body) -> dict:
    made = await client.post("/sims", json=body)
    assert made.status_code == 201, made.text
    assert made.headers["location"] == f"/api/v1/sims/{made.json()['id']}"
    return made.json()


async def test_a_stepped_run_poses_the_legs_in_their_localisation_models(client, seeded):
    run = await create(client, controller="afsm", gait="tripod", profile="elma")
    assert run["state"] == "created"

    stepped = await client.post(f"/sims/{run['id']}/step", json={"ticks": 700})

    assert stepped.status_code == 200
    state = stepped.json()
    assert state["state"] == "paused"
    assert state["sim_time_s"] == pytest.approx(7.0)
    for leg in state["legs"]:
        # the stream's and the state's feet are the kinematics of their angles
        assert leg["foot"] == pytest.approx(
            list(elma_body.foot_position(leg["leg"], leg["alpha"], leg["beta"])), abs=1e-9
        )
        stored = (await client.get(f"/nodes/{leg['node']}/nv/nvoAlphaPos")).json()["value"]
        assert stored == pytest.approx(leg["alpha"], abs=0.01)  # SNVT_angle_deg's steps
    # the posed mesh read back over REST is the leg at the simulated angles
    l1 = next(leg for leg in state["legs"] if leg["leg"] == "l1")
    stored = (await client.get("/nodes/elma-leg-l1/nv/nvoBetaPos")).json()["value"]
    assert stored == pytest.approx(l1["beta"], abs=0.01)
    url = "/nodes/elma-leg-l1/localisation/mesh"
    current = await client.get(url, params={"format": "stl", "pose": "current"})
    alpha = (await client.get("/nodes/elma-leg-l1/nv/nvoAlphaPos")).json()["value"]
    explicit = await client.get(url, params={"format": "stl", "alpha": alpha, "beta": stored})
    assert current.status_code == explicit.status_code == 200
    assert current.content == explicit.content
    neutral = await client.get(url, params={"format": "stl", "pose": "neutral"})
    assert neutral.content != current.content  # it did move


async def test_the_pose_log_replays_a_run_as_an_animation(client, seeded):
    run = await create(client, controller="cpg-positioning", gait="tripod")
    await client.post(f"/sims/{run['id']}/step", json={"ticks": 300})
    animation = await client.get("/robots/elma/animation.glb")
    assert animation.status_code == 200
    assert animation.headers["content-type"] == "model/gltf-binary"


async def test_a_lesion_is_the_ground_override_variable(client, seeded):
    run = await create(client)
    put = await client.put(f"/sims/{run['id']}/lesions/r2", json={"contact": "off"})
    assert put.status_code == 200
    stored = (await client.get("/nodes/elma-leg-r2/nv/nviGroundOvr")).json()["value"]
    assert stored == {"value": 0.0, "state": 0}
    state = (await client.post(f"/sims/{run['id']}/step", json={"ticks": 50})).json()
    assert next(leg for leg in state["legs"] if leg["leg"] == "r2")["contact"] is False


async def test_writing_the_variable_directly_reaches_the_run_too(client, seeded):
    run = await create(client)
    put = await client.put(
        "/nodes/elma-leg-l3/nv/nviGroundOvr", json={"value": {"value": 0, "state": 0}}
    )
    assert put.status_code == 200
    state = (await client.post(f"/sims/{run['id']}/step", json={"ticks": 5})).json()
    assert next(leg for leg in state["legs"] if leg["leg"] == "l3")["contact"] is False


async def test_a_write_the_simulation_does_not_carry_is_stored_all_the_same(client, seeded):
    await create(client)
    request = {"object_id": 0, "object_request": "RQ_NORMAL"}
    put = await client.put("/nodes/elma-head/nv/nviRequest", json={"value": request})
    assert put.status_code == 200, put.text
    stored = (await client.get("/nodes/elma-head/nv/nviRequest")).json()["value"]
    assert stored == request


async def test_bandwidth_is_reported_per_window_node_and_variable(client, seeded):
    run = await create(client, controller="cpg-positioning", gait="single")
    await client.post(f"/sims/{run['id']}/step", json={"ticks": 3000})
    report = (await client.get(f"/sims/{run['id']}/bandwidth", params={"window_s": 5})).json()
    assert report["seconds"] == pytest.approx(30.0)
    assert len(report["windows"]) == 6
    assert sum(w["packets"] for w in report["windows"]) == report["total"]["packets"]
    assert "elma-head/nvoAlphaCmdL1" in report["by_variable"]
    assert sum(u["packets"] for u in report["by_node"].values()) == report["total"]["packets"]


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"controller": "telepathy"}, "controller"),
        ({"gait": "gallop"}, "gait"),
        ({"profile": "cheetah"}, "profile"),
        ({"tick_s": 1.0}, "tick_s"),
        ({"seed": -1}, "seed"),
        ({"packet_bits": 8}, "packet_bits"),
        ({"controller": "learning", "gait": "single"}, "gait"),
    ],
)
async def test_bad_runs_are_refused_naming_the_field(client, seeded, snapshot, body, field):
    before = snapshot()
    made = await client.post("/sims", json=body)
    assert made.status_code == 422
    assert made.headers["content-type"] == "application/problem+json"
    assert field in problem_fields(made)
    assert snapshot() == before
    assert (await client.get("/sims")).json() == {"items": []}


async def test_the_packet_size_sets_the_utilisation(client, seeded):
    used = {}
    for bits in (143, 286):
        run = await create(client, controller="cpg-positioning", packet_bits=bits)
        await client.post(f"/sims/{run['id']}/step", json={"ticks": 1000})
        report = (await client.get(f"/sims/{run['id']}/bandwidth")).json()["total"]
        used[bits] = (report["packets"], report["utilisation_pct"])
        await client.delete(f"/sims/{run['id']}")
    assert used[143][0] == used[286][0]  # the same events
    assert used[286][1] == pytest.approx(2 * used[143][1])


@pytest.mark.parametrize(
    ("params", "field"),
    [
        ({"since_s": 1e300}, "since_s"),
        ({"window_s": 0.001}, "window_s"),
        ({"window_s": 0}, "window_s"),
    ],
)
async def test_bandwidth_reports_stay_bounded(client, seeded, params, field):
    run = await create(client)
    await client.post(f"/sims/{run['id']}/step", json={"ticks": 20_000})
    answer = await client.get(f"/sims/{run['id']}/bandwidth", params=params)
    assert answer.status_code == 422
    assert field in problem_fields(answer)


async def test_a_robot_runs_once_at_a_time(client, seeded):
    first = await create(client)
    again = await client.post("/sims", json={})
    assert again.status_code == 409
    assert first["id"] in again.json()["detail"]
    await client.post(f"/sims/{first['id']}/stop")
    assert (await client.post("/sims", json={})).status_code == 201


async def test_an_unknown_robot_run_or_leg_is_404(client, seeded):
    assert (await client.post("/sims", json={"robot": "walle"})).status_code == 404
    assert (await client.get("/sims/sim-999")).status_code == 404
    run = await create(client)
    lesion = await client.put(f"/sims/{run['id']}/lesions/l9", json={"contact": "on"})
    assert lesion.status_code == 422
    assert "leg" in problem_fields(lesion)


@pytest.mark.parametrize(
    ("url", "body", "field"),
    [
        ("step", {"ticks": 0}, "ticks"),
        ("step", {"ticks": 10**9}, "ticks"),
        ("start", {"speed": 0}, "speed"),
        ("start", {"speed": 1e6}, "speed"),
        ("start", {"speed": "ludicrous"}, "speed"),
    ],
)
async def test_bad_control_calls_leave_the_run_as_it_was(client, seeded, url, body, field):
    run = await create(client)
    await client.post(f"/sims/{run['id']}/step", json={"ticks": 100})
    before = (await client.get(f"/sims/{run['id']}")).json()
    answer = await client.post(f"/sims/{run['id']}/{url}", json=body)
    assert answer.status_code == 422
    assert field in problem_fields(answer)
    assert (await client.get(f"/sims/{run['id']}")).json() == before


async def test_writing_an_output_is_refused_and_the_run_carries_on(client, seeded):
    run = await create(client)
    await client.post(f"/sims/{run['id']}/step", json={"ticks": 100})
    refused = await client.put("/nodes/elma-leg-l1/nv/nvoAlphaPos", json={"value": 3})
    assert refused.status_code == 409
    state = (await client.post(f"/sims/{run['id']}/step", json={"ticks": 100})).json()
    assert state["sim_time_s"] == pytest.approx(2.0)


async def test_a_stopped_run_cannot_be_stepped_or_started(client, seeded):
    run = await create(client)
    stopped = await client.post(f"/sims/{run['id']}/stop")
    assert stopped.json()["state"] == "stopped"
    for url, body in (("step", {"ticks": 1}), ("start", {})):
        answer = await client.post(f"/sims/{run['id']}/{url}", json=body)
        assert answer.status_code == 409
    before = (await client.get("/nodes/elma-leg-l1/nv/nviGroundOvr")).json()
    lesion = await client.put(f"/sims/{run['id']}/lesions/l1", json={"contact": "off"})
    assert lesion.status_code == 409
    assert (await client.get("/nodes/elma-leg-l1/nv/nviGroundOvr")).json() == before
    assert (await client.delete(f"/sims/{run['id']}")).status_code == 204
    assert (await client.get(f"/sims/{run['id']}")).status_code == 404


async def test_a_model_that_breaks_fails_its_run_with_a_clear_answer(client, seeded, monkeypatch):
    from sim_bridge.sim.legs import Leg

    run = await create(client)

    def broken(self: Leg) -> None:
        raise ZeroDivisionError("a servo divided by zero")

    monkeypatch.setattr(Leg, "step", broken)
    answer = await client.post(f"/sims/{run['id']}/step", json={"ticks": 10})
    assert answer.status_code == 409
    assert "ZeroDivisionError" in answer.json()["detail"]
    state = (await client.get(f"/sims/{run['id']}")).json()
    assert state["state"] == "failed"
    assert "divided by zero" in state["error"]


async def test_a_run_socket_with_a_bad_event_id_is_closed_with_4422(client, seeded, app):
    run = await create(client)
    path = f"/api/v1/sims/{run['id']}/ws"
    assert await socket_close_code(app, path, "last_event_id=-3") == 4422


def closed(sent: list[dict[str, Any]]) -> tuple[int, str]:
    """The code and reason of a socket closed before it was accepted."""
    assert sent, "nothing sent"
    assert sent[0]["type"] == "websocket.close", sent
    return sent[0]["code"], sent[0].get("reason", "")


@pytest.mark.parametrize("reads_need_token", [False, True])
async def test_a_run_socket_out_of_reach_is_closed_as_a_missing_run(
    app_with, database, admin_token, reads_need_token
):
    app = app_with(reads_need_token=reads_need_token)
    with database.write() as s:
        seed(s, app.state.services.blobs)
    async with api_client(app, admin_token) as admin:
        run = await create(admin)
    elsewhere = make_token(database, "north", [Scope.read], sites=["north"])
    by_prefix = make_token(database, "elma nodes", [Scope.sim], node_prefixes=["elma-"])
    at_elma = make_token(database, "elma", [Scope.read], sites=["elma"])
    path = f"/api/v1/sims/{run['id']}/ws"

    missing = closed(await socket_answer(app, "/api/v1/sims/sim-999999/ws", admin_token))
    assert missing == (4404, "no simulation run 'sim-999999'")
    for token in (elsewhere, by_prefix):  # a robot is reached by its site
        code, reason = closed(await socket_answer(app, path, token))
        assert (code, reason) == (4404, f"no simulation run {run['id']!r}")
        async with api_client(app, token) as c:
            twin = await c.get(f"/sims/{run['id']}/stream")
        assert twin.status_code == 404
        assert twin.json()["detail"] == reason

    sent = await socket_answer(app, path, at_elma)
    assert sent[0]["type"] == "websocket.accept"
    assert '"event":"state"' in sent[1]["text"]
    assert run["id"] in sent[1]["text"]
    anonymous = await socket_answer(app, path)
    if reads_need_token:
        assert closed(anonymous)[0] == 1008  # refused by the token check, as any request
    else:
        assert anonymous[0]["type"] == "websocket.accept"


async def test_a_limited_token_lists_and_reads_only_the_runs_of_its_robots(
    app, client, seeded, database
):
    run = await create(client)
    north = make_token(database, "north", [Scope.read], sites=["north"])
    by_prefix = make_token(database, "elma nodes", [Scope.read], node_prefixes=["elma-"])
    at_elma = make_token(database, "elma", [Scope.read], sites=["elma", "north"])
    for token in (north, by_prefix):
        async with api_client(app, token) as c:
            assert (await c.get("/sims")).json() == {"items": []}
            assert (await c.get(f"/sims/{run['id']}")).status_code == 404
    async with api_client(app, at_elma) as c:
        assert [r["id"] for r in (await c.get("/sims")).json()["items"]] == [run["id"]]
        assert (await c.get(f"/sims/{run['id']}")).status_code == 200
