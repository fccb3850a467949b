"""POST /agents over the seeded laboratory: route, locate and nearest, budgets, bad input."""

import pytest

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
        central = (
            await client.get(
                "/routes",
                params={"from": "lab-office", "to": "seminar-room", "step_free": step_free},
            )
        ).json()
        assert job["status"] == "done"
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

    from storage import agents, orm

    seen: list[int] = []
    real_view = agents.view

    def watching(session, node_id):
        with database.read() as s:  # what GET /agents/{id} would show now
            seen.append(s.scalar(select(orm.AgentJob.visits)))
        return real_view(session, node_id)

    monkeypatch.setattr(agents, "PROGRESS_EVERY", 2)
    monkeypatch.setattr(agents, "view", watching)
    status, job = await send(client, task="locate", tag="tag-9999", **{"from": "lab-access"})
    assert (status, job["status"]) == (201, "failed")
    assert len(seen) == job["visits"] > 2
    assert all(v % 2 == 0 for v in seen)  # written every second visit
    assert seen == sorted(seen)
    assert seen[-1] >= job["visits"] - 2
