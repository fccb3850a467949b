"""GET /experiments/{name}: the chapter's experiments over HTTP, cached, with bad input refused."""

import pytest

from lom.access import Scope
from sim_bridge.seed import seed
from tests.conftest import api_client, make_token

pytestmark = pytest.mark.anyio


async def test_gait_runs_on_the_stored_robot_and_is_cached(client, lab, app):
    r = await client.get("/experiments/gait", params={"seconds": 10})
    assert r.status_code == 200
    body = r.json()
    assert body["parameters"] == {"robot": "elma", "seconds": 10.0}
    runs = {(x["profile"], x["gait"]): x for x in body["result"]["runs"]}
    assert runs[("genghis", "tripod")]["chapter_cycle_s"] == 2.4
    assert abs(runs[("genghis", "tripod")]["cycle_s"] - 2.4) < 0.05
    again = await client.get("/experiments/gait", params={"seconds": 10})
    assert again.json() == body  # cached: the same run, the same took_s
    footfalls = {(f["profile"], f["gait"]): f for f in body["series"]["footfalls"]}
    assert set(footfalls) == set(runs)
    tripod = footfalls[("elma", "tripod")]
    assert tripod["chapter_cycle_s"] == 2.9
    assert sorted(tripod["stances"]) == ["l1", "l2", "l3", "r1", "r2", "r3"]
    for spans in tripod["stances"].values():  # each foot down at least once, inside the span
        assert spans
        assert all(
            start >= 0 and start + length <= tripod["shown_s"] + 0.02 for start, length in spans
        )


async def test_bandwidth_gives_a_series_per_run(client, lab):
    body = (await client.get("/experiments/bandwidth", params={"seconds": 10})).json()
    assert len(body["series"]["bandwidth"]) == len(body["result"]["runs"])
    first = body["series"]["bandwidth"][0]
    assert len(first["t"]) == len(first["utilisation_pct"]) > 5


async def test_learning_gives_step_times_and_surfaces(client):
    body = (await client.get("/experiments/learning", params={"seeds": 2, "steps": 50})).json()
    assert body["parameters"] == {"seeds": 2, "steps": 50}
    assert len(body["series"]["mean_step_s"]) == 50
    assert sorted(body["series"]["surfaces"], key=int) == ["1", "5", "10", "50"]
    assert body["result"]["chapter_median_settle_step"] == 50


@pytest.mark.parametrize(
    ("path", "params", "status", "field"),
    [
        ("/experiments/dance", {}, 422, "name"),
        ("/experiments/gait", {"seconds": 5}, 422, "seconds"),
        ("/experiments/gait", {"seconds": "lots"}, 422, "seconds"),
        ("/experiments/learning", {"seeds": 0}, 422, "seeds"),
        ("/experiments/learning", {"steps": 10**6}, 422, "steps"),
        ("/experiments/gait", {"robot": "nobody"}, 404, "robot"),
        ("/experiments/gait", {"colour": "red"}, 422, "colour"),
    ],
)
async def test_bad_input_is_refused(client, lab, path, params, status, field):
    r = await client.get(path, params=params)
    assert r.status_code == status, r.text
    assert r.headers["content-type"] == "application/problem+json"
    assert r.json()["field"] == field


async def test_a_limited_token_runs_them_only_on_robots_it_reaches(app, client, database):
    params = {"robot": "elma", "seconds": 10}
    missing = {}
    for name in ("gait", "bandwidth"):  # nothing seeded yet
        answer = await client.get(f"/experiments/{name}", params=params)
        assert answer.status_code == 404
        missing[name] = answer.json()
    with database.write() as s:
        seed(s, app.state.services.blobs)
    north = make_token(database, "north", [Scope.read], sites=["north"])
    by_prefix = make_token(database, "elma nodes", [Scope.read], node_prefixes=["elma-"])
    for token in (north, by_prefix):  # a robot is reached by its site
        async with api_client(app, token) as c:
            for name in ("gait", "bandwidth"):
                refused = await c.get(f"/experiments/{name}", params=params)
                assert refused.status_code == 404, refused.text
                assert refused.json() == missing[name]  # no telling it is there
            learning = await c.get("/experiments/learning", params={"seeds": 1, "steps": 50})
            assert learning.status_code == 200  # no robot in it
    async with api_client(app, make_token(database, "elma", [Scope.read], sites=["elma"])) as c:
        reached = await c.get("/experiments/gait", params=params)
    assert reached.status_code == 200, reached.text
    assert reached.json()["parameters"] == params


async def test_an_experiment_out_of_time_is_a_503_saying_what_to_lower(app_with, database):
    application = app_with(experiment_max_seconds=0.05)
    token = make_token(database, "reader", [Scope.read])
    async with api_client(application, token) as c:
        r = await c.get("/experiments/learning", params={"seeds": 50, "steps": 2000})
    assert r.status_code == 503
    body = r.json()
    assert body["title"] == "Out of time"
    assert body["limit"] == "LOM_EXPERIMENT_MAX_SECONDS"
    assert body["lower"] == ["seeds", "steps"]
    assert r.headers["Retry-After"]


async def test_the_last_results_are_listed_without_running_anything(app, client, lab, database):
    assert (await client.get("/experiments")).json() == {"items": []}
    gait = (await client.get("/experiments/gait", params={"seconds": 10})).json()
    learning = (await client.get("/experiments/learning", params={"seeds": 1, "steps": 50})).json()
    listed = (await client.get("/experiments")).json()["items"]
    assert listed == [learning, gait]  # the latest first, one of each
    north = make_token(database, "north", [Scope.read], sites=["north"])
    async with api_client(app, north) as c:  # the robot's result is not its to see
        assert (await c.get("/experiments")).json()["items"] == [learning]
