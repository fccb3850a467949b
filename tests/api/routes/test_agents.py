"""POST /agents over the seeded laboratory: route, locate and nearest, budgets, bad input."""

import re

import pytest

from lom.access import Scope
from tests.conftest import api_client, make_token
from tests.factories import create, edge, feature, tag

pytestmark = pytest.mark.anyio


async def send(client, **task):
    r = await client.post("/agents", json=task)
    return r.status_code, r.json()


async def test_a_route_agent_matches_the_central_search(client, lab):
    for step_free in (False, True):
        status, job = await send(
            client, task="route", to="seminar-room", step_free=step_free, **{"from": "lab-office"}
        )
        assert status == 201
        answer = await client.get(
            "/routes", params={"from": "lab-office", "to": "seminar-room", "step_free": step_free}
        )
        assert answer.status_code == 200, answer.text
        central = answer.json()
        assert job["status"] == "done", job
        assert job["result"]["cost"] == central["cost"]
        assert job["result"]["nodes"] == central["nodes"]
        assert job["result"]["steps"] == central["steps"]
        assert job["trace"][0] == "lab-office"
        assert job["visits"] == len(job["trace"])
        again = (await client.get(f"/agents/{job['id']}")).json()
        assert again == job


async def test_an_agent_locates_a_tag_and_routes_there(client, lab):
    status, job = await send(client, task="locate", tag="tag-1001", **{"from": "seminar-room"})
    assert (status, job["status"]) == (201, "done")
    assert job["result"]["found"] == {"node": "lab-store", "tag": "tag-1001", "feature": None}
    assert job["result"]["nodes"][-1] == "lab-store"
    assert job["result"]["steps"][-1] == "You have arrived at Store room."


async def test_an_agent_finds_the_nearest_telephone(client, lab):
    status, job = await send(client, task="nearest", kind="telephone", **{"from": "seminar-room"})
    assert job["status"] == "done"
    assert job["result"]["found"]["node"] == "lab-office"
    assert job["result"]["found"]["feature"]["guid"] == "urn:lom:cyb:telephone-1"
    status, job = await send(client, task="nearest", kind="exit", **{"from": "lab-access"})
    assert status == 201
    assert job["result"]["found"]["node"] == "corridor-1"
    assert job["result"]["cost"] == 3.0


async def test_too_small_a_budget_says_so(client, lab):
    status, job = await send(
        client, task="locate", tag="tag-1001", budget=3, **{"from": "seminar-room"}
    )
    assert status == 201
    assert job["status"] == "exhausted"
    assert job["visits"] == 3
    assert job["result"] is None
    assert "budget of 3" in job["message"]


async def test_an_out_of_service_node_is_skipped(client, lab):
    r = await client.patch(
        "/nodes/stairs-1",
        json={"in_service": False},
        headers={"Content-Type": "application/merge-patch+json"},
    )
    assert r.status_code == 200
    status, job = await send(client, task="route", to="seminar-room", **{"from": "lab-access"})
    assert job["status"] == "done"
    assert "stairs-1" not in job["result"]["nodes"]
    assert job["result"]["cost"] == 15.0
    status, job = await send(client, task="route", to="stairs-1", **{"from": "lab-access"})
    assert status == 201
    assert job["status"] == "failed"
    assert "out of service" in job["message"]


async def test_an_unknown_tag_is_not_found(client, lab):
    status, job = await send(client, task="locate", tag="tag-9999", **{"from": "lab-access"})
    assert status == 201
    assert job["status"] == "failed"
    assert "tag-9999" in job["message"]


@pytest.mark.parametrize(
    ("task", "status", "field"),
    [
        ({"task": "route", "from": "nowhere", "to": "lab-office"}, 404, "from"),
        ({"task": "route", "from": "lab-access", "to": "nowhere"}, 404, "to"),
        ({"task": "route", "from": "lab-access", "to": "lab-office", "budget": 0}, 422, "budget"),
        ({"task": "route", "from": "lab-access", "to": "lab-office", "budget": -5}, 422, "budget"),
        (
            {"task": "route", "from": "lab-access", "to": "lab-office", "budget": 10**9},
            422,
            "budget",
        ),
        (
            {"task": "route", "from": "lab-access", "to": "lab-office", "avoid": ["stares"]},
            422,
            "avoid",
        ),
        ({"task": "route", "from": "lab-access"}, 422, ""),
        ({"task": "teleport", "from": "lab-access", "to": "lab-office"}, 422, "task"),
        ({"task": "nearest", "from": "lab-access", "kind": "Not A Slug"}, 422, "kind"),
    ],
)
async def test_bad_tasks_are_clear_4xx_and_store_nothing(
    client, lab, snapshot, task, status, field
):
    before = snapshot()
    r = await client.post("/agents", json=task)
    assert r.status_code == status, r.text
    assert r.headers["content-type"] == "application/problem+json"
    assert r.json().get("field", "") == field
    assert snapshot() == before


async def test_an_unknown_agent_is_404(client, lab):
    r = await client.get("/agents/0123456789abcdef")
    assert r.status_code == 404


async def test_a_running_agent_reports_its_visits(client, lab, app, database, monkeypatch):
    from sqlalchemy import select

    from storage import orm
    from storage.runtime import agents

    seen: list[int] = []
    real_view = agents.view

    def watching(session, node_id, reach=None):
        with database.read() as s:  # what GET /agents/{id} would show now
            seen.append(s.scalar(select(orm.AgentJob.visits)))
        return real_view(session, node_id, reach)

    monkeypatch.setattr(agents, "PROGRESS_EVERY", 2)
    monkeypatch.setattr(agents, "view", watching)
    status, job = await send(client, task="locate", tag="tag-9999", **{"from": "lab-access"})
    assert (status, job["status"]) == (201, "failed")
    assert len(seen) == job["visits"] > 2
    assert all(v % 2 == 0 for v in seen)  # written every second visit
    assert seen == sorted(seen)
    assert seen[-1] >= job["visits"] - 2


# -- a token limited to some nodes, and whose a job is ------------------------------------
#
# Tenant t's rooms (prefix ``t.``): a to b costs 2 through a hall outside its reach, 10
# through its own middle room; the hall has a telephone, and so has b.
OUTSIDE = ("o.hall", "Outside hall", "hall-phone")


async def estate(client):
    await create(client, id="o.hall", name="Outside hall", features=[feature("hall-phone")])
    await create(client, id="t.a", name="Room A", edges=[edge("o.hall", 1.0)])
    await create(client, id="t.mid", name="Middle room", edges=[edge("t.a", 5.0)])
    await create(
        client,
        id="t.b",
        name="Room B",
        edges=[edge("o.hall", 1.0), edge("t.mid", 5.0)],
        features=[feature("b-phone")],
        tags=[tag("tag-b")],
    )
    await create(client, id="t.c", name="Room C", edges=[edge("o.hall", 1.0)])


@pytest.fixture
async def tenant(app, database):
    token = make_token(database, "tenant t", [Scope.read], node_prefixes=["t."])
    async with api_client(app, token) as c:
        yield c


async def test_a_limited_tokens_agent_walks_only_the_nodes_it_reaches(client, tenant):
    await estate(client)
    route = {"task": "route", "from": "t.a", "to": "t.b"}
    status, full = await send(client, **route)
    assert (status, full["result"]["nodes"], full["limited_to_reach"]) == (
        201,
        ["t.a", "o.hall", "t.b"],
        False,
    )
    assert "o.hall" in full["trace"]
    answers = [
        await tenant.post("/agents", json=task)
        for task in (
            route,
            {"task": "nearest", "from": "t.a", "kind": "telephone"},
            {"task": "locate", "from": "t.a", "tag": "tag-b"},
            {"task": "route", "from": "t.a", "to": "t.c"},  # only through the hall
        )
    ]
    jobs = [r.json() for r in answers]
    assert [r.status_code for r in answers] == [201] * 4
    assert [j["status"] for j in jobs] == ["done", "done", "done", "failed"]
    assert (jobs[0]["result"]["nodes"], jobs[0]["result"]["cost"]) == (["t.a", "t.mid", "t.b"], 10)
    assert jobs[1]["result"]["found"]["feature"]["guid"] == "b-phone"
    assert jobs[2]["result"]["found"]["node"] == "t.b"
    assert jobs[3]["message"] == "node t.c is not reachable from t.a"
    for answer, job in zip(answers, jobs, strict=True):
        assert job["limited_to_reach"] is True
        assert all(n.startswith("t.") for n in job["trace"]), job["trace"]
        assert job["visits"] == len(job["trace"])
        assert not any(word in answer.text for word in OUTSIDE), answer.text
        again = await tenant.get(f"/agents/{job['id']}")
        assert again.json() == job


def as_missing(response, job_id):
    """The answer with the job's id blanked out, to compare with another id's."""
    return (
        response.status_code,
        response.headers["content-type"],
        response.text.replace(job_id, "ID"),
    )


async def test_an_agent_job_is_read_by_its_sender_alone(app, client, tenant, database):
    await estate(client)
    other = make_token(database, "tenant u", [Scope.read], node_prefixes=["t."])  # same reach
    status, job = await send(tenant, task="route", to="t.b", **{"from": "t.a"})
    assert status == 201
    mine = await tenant.get(f"/agents/{job['id']}")
    assert (mine.status_code, mine.json()) == (200, job)
    missing_id = "0" * 32
    missing = as_missing(await client.get(f"/agents/{missing_id}"), missing_id)
    assert missing[0] == 404
    async with api_client(app, other) as u, api_client(app, None) as nobody:
        for stranger in (client, u, nobody):
            assert as_missing(await stranger.get(f"/agents/{job['id']}"), job["id"]) == missing


async def test_an_anonymous_agent_is_read_by_whoever_holds_its_random_id(app, client, tenant):
    await estate(client)
    async with api_client(app, None) as nobody:
        sent = [await send(nobody, task="route", to="t.b", **{"from": "t.a"}) for _ in range(2)]
        ids = [job["id"] for _, job in sent]
        assert all(re.fullmatch(r"[0-9a-f]{32}", i) for i in ids)  # 128 random bits
        assert ids[0] != ids[1]
        got = await nobody.get(f"/agents/{ids[0]}")
        assert (got.status_code, got.json()) == (200, sent[0][1])
    assert sent[0][1]["limited_to_reach"] is False
    missing = as_missing(await client.get(f"/agents/{'0' * 32}"), "0" * 32)
    for holder in (client, tenant):  # a token is not anonymous: the job is not its own
        assert as_missing(await holder.get(f"/agents/{ids[0]}"), ids[0]) == missing


async def test_a_site_tokens_agent_walks_only_its_site(app, client, database):
    north = {"site": "north"}
    await create(client, id="hall", name="Hall")
    await create(client, id="n-1", name="North 1", location=north, edges=[edge("hall", 1.0)])
    await create(client, id="n-2", name="North 2", location=north, edges=[edge("n-1", 4.0)])
    await create(client, id="n-3", name="North 3", location=north, edges=[edge("n-2", 4.0)])
    r = await client.put(  # the hall's own way to n-3, one way: n-3 has none back
        "/nodes/hall/lom/adjacency",
        json={"edges": [edge("n-3", 1.0, direction="one_way")]},
        headers={"If-Match": (await client.get("/nodes/hall/lom/adjacency")).headers["ETag"]},
    )
    assert r.status_code == 200, r.text
    status, full = await send(client, task="route", to="n-3", **{"from": "n-1"})
    assert full["result"]["nodes"] == ["n-1", "hall", "n-3"]
    token = make_token(database, "north", [Scope.read], sites=["north"])
    async with api_client(app, token) as north_only:
        status, job = await send(north_only, task="route", to="n-3", **{"from": "n-1"})
    assert (status, job["status"], job["limited_to_reach"]) == (201, "done", True)
    assert job["result"]["nodes"] == ["n-1", "n-2", "n-3"]
    assert set(job["trace"]) <= {"n-1", "n-2", "n-3"}


async def test_a_limited_tokens_agent_cannot_tell_which_edge_kinds_exist_outside_its_reach(
    app, client, tenant
):
    await estate(client)  # the vault's secret tunnel: a custom kind, only outside t's reach
    await create(client, id="o.vault", name="Vault", edges=[edge("o.hall", 1.0, "secret-tunnel")])
    task = {"task": "route", "from": "t.a", "to": "t.b"}
    status, _ = await send(client, **task, avoid=["secret-tunnel"])
    assert status == 201
    unknown = await client.post("/agents", json={**task, "avoid": ["no-such-kind"]})
    assert (unknown.status_code, unknown.json()["field"]) == (422, "avoid")
    assert unknown.json()["detail"] == "unknown edge kind 'no-such-kind'"
    answers = [
        await tenant.post("/agents", json={**task, "avoid": [kind]})
        for kind in ("secret-tunnel", "no-such-kind")
    ]
    assert [r.status_code for r in answers] == [201, 201]
    secret, none = (r.json() for r in answers)
    assert secret["task"]["avoid"] == ["secret-tunnel"]
    blank = {"id", "task", "created_at", "updated_at"}  # its own id and times, its kind
    assert {k: v for k, v in secret.items() if k not in blank} == {
        k: v for k, v in none.items() if k not in blank
    }
    assert {**secret["task"], "avoid": None} == {**none["task"], "avoid": None}
    assert (secret["status"], secret["result"]["nodes"]) == ("done", ["t.a", "t.mid", "t.b"])
    assert not any(word in answers[0].text for word in OUTSIDE)


async def test_a_job_whose_row_names_no_sender_is_nobodys(app, client, database):
    from sqlalchemy import update

    from storage import orm

    await estate(client)
    async with api_client(app, None) as nobody:
        status, job = await send(nobody, task="route", to="t.b", **{"from": "t.a"})
        assert status == 201
        assert (await nobody.get(f"/agents/{job['id']}")).status_code == 200
        with database.write() as s:  # as a job from before jobs had owners
            s.execute(
                update(orm.AgentJob).where(orm.AgentJob.id == job["id"]).values(token_id=None)
            )
        missing = as_missing(await nobody.get(f"/agents/{'0' * 32}"), "0" * 32)
        for caller in (nobody, client):  # neither the anonymous nor an admin
            assert as_missing(await caller.get(f"/agents/{job['id']}"), job["id"]) == missing


def test_a_job_is_never_anyones_by_omission():
    import inspect

    from storage.runtime.agents import AgentJobs

    for method, name in ((AgentJobs.submit, "sender"), (AgentJobs.start, "reach")):
        parameter = inspect.signature(method).parameters[name]
        assert parameter.kind is inspect.Parameter.KEYWORD_ONLY
        assert parameter.default is inspect.Parameter.empty


async def test_an_agent_out_of_wall_time_stops_exhausted_naming_the_setting(
    app_with, lab, database
):
    application = app_with(agent_max_seconds=1e-6)
    token = make_token(database, "reader", [Scope.read])
    async with api_client(application, token) as c:
        status, job = await send(c, task="locate", tag="tag-1001", **{"from": "seminar-room"})
    assert status == 201
    assert job["status"] == "exhausted"
    assert job["result"] is None
    assert "LOM_AGENT_MAX_SECONDS" in job["message"]
    assert job["visits"] <= 1


def test_an_agents_budget_has_a_maximum_in_the_openapi_document(app):
    budget = app.openapi()["components"]["schemas"]["AgentTask"]["properties"]["budget"]
    assert budget["anyOf"][0]["maximum"] == 10_000_000
