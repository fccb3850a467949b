"""Nodes through the API: create, read, list, replace, patch, delete, history."""

from __future__ import annotations

from datetime import datetime

import pytest

from storage import nodes
from tests.factories import create, edge, feature, node, problem_fields, tag, unique

pytestmark = pytest.mark.anyio


async def test_create_returns_the_document_with_revision_and_etag(client):
    response = await client.post("/nodes", json=node("room-1", name="Room 1"))
    assert response.status_code == 201
    body = response.json()
    assert body["id"] == "room-1"
    assert body["revision"] == 1
    assert set(body["lom"]) == {
        "performance",
        "control",
        "localisation",
        "static_features",
        "dynamic_features",
        "adjacency",
    }
    assert response.headers["location"] == "/api/v1/nodes/room-1"
    assert response.headers["etag"].startswith('"1.')


async def test_get_returns_what_post_stored_and_post_accepts_it_back(client):
    a = await create(client)
    got = await client.get(f"/nodes/{a['id']}")
    assert got.json() == a
    again = {**got.json(), "id": unique()}
    assert (await client.post("/nodes", json=again)).status_code == 201


async def test_plain_graph_node_with_only_adjacency_is_valid(client):
    b = await create(client)
    response = await client.post(
        "/nodes",
        json={"id": unique(), "name": "A", "lom": {"adjacency": {"edges": [edge(b["id"])]}}},
    )
    assert response.status_code == 201
    assert response.json()["lom"]["adjacency"]["edges"][0]["step_free"] is True


async def test_if_none_match_gives_304(client):
    a = await create(client)
    first = await client.get(f"/nodes/{a['id']}")
    second = await client.get(f"/nodes/{a['id']}", headers={"If-None-Match": first.headers["etag"]})
    assert second.status_code == 304
    assert second.headers["etag"] == first.headers["etag"]


async def test_put_replaces_and_bumps_revision(client):
    a = await create(client, name="Before")
    response = await client.put(f"/nodes/{a['id']}", json={**a, "name": "After"})
    assert response.status_code == 200
    assert response.json()["name"] == "After"
    assert response.json()["revision"] == 2


async def test_put_with_stale_body_revision_is_412(client, snapshot):
    a = await create(client)
    await client.put(f"/nodes/{a['id']}", json={**a, "name": "Second"})
    before = snapshot()
    response = await client.put(f"/nodes/{a['id']}", json={**a, "name": "Third"})
    assert response.status_code == 412
    assert problem_fields(response) == ["revision"]
    assert snapshot() == before


async def test_put_cannot_change_the_id(client):
    a = await create(client)
    response = await client.put(f"/nodes/{a['id']}", json={**a, "id": "other", "revision": None})
    assert response.status_code == 422
    assert problem_fields(response) == ["id"]


async def test_merge_patch_changes_only_what_it_names(client):
    a = await create(client, location={"site": "s", "room": "r1"})
    response = await client.patch(
        f"/nodes/{a['id']}",
        json={"location": {"room": "r2"}, "kind": "access"},
        headers={"content-type": "application/merge-patch+json"},
    )
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["location"]["site"] == "s"
    assert body["location"]["room"] == "r2"
    assert body["kind"] == "access"


async def test_merge_patch_null_removes(client):
    a = await create(client, kind="access")
    response = await client.patch(
        f"/nodes/{a['id']}",
        json={"kind": None},
        headers={"content-type": "application/merge-patch+json"},
    )
    assert response.json()["kind"] is None


async def test_patch_with_other_media_type_is_415(client):
    a = await create(client)
    response = await client.patch(
        f"/nodes/{a['id']}",
        content=b"name=x",
        headers={"content-type": "application/x-www-form-urlencoded"},
    )
    assert response.status_code == 415
    assert response.headers["content-type"].startswith("application/problem+json")


async def test_concurrent_writers_with_if_match_lose_nothing(client, snapshot):
    a = await create(client)
    tag_ = (await client.get(f"/nodes/{a['id']}")).headers["etag"]
    first = await client.patch(
        f"/nodes/{a['id']}",
        json={"name": "first"},
        headers={"If-Match": tag_, "content-type": "application/json"},
    )
    assert first.status_code == 200
    before = snapshot()
    second = await client.patch(
        f"/nodes/{a['id']}",
        json={"name": "second"},
        headers={"If-Match": tag_, "content-type": "application/json"},
    )
    assert second.status_code == 412
    assert problem_fields(second) == ["If-Match"]
    assert snapshot() == before
    assert (await client.get(f"/nodes/{a['id']}")).json()["name"] == "first"


async def test_if_match_star_and_current_tag_succeed(client):
    a = await create(client)
    ok = await client.patch(
        f"/nodes/{a['id']}",
        json={"name": "x"},
        headers={"If-Match": "*", "content-type": "application/json"},
    )
    assert ok.status_code == 200
    ok2 = await client.patch(
        f"/nodes/{a['id']}",
        json={"name": "y"},
        headers={"If-Match": ok.headers["etag"], "content-type": "application/json"},
    )
    assert ok2.status_code == 200


async def test_delete_then_404(client):
    a = await create(client)
    assert (await client.delete(f"/nodes/{a['id']}")).status_code == 204
    response = await client.get(f"/nodes/{a['id']}")
    assert response.status_code == 404
    assert response.headers["content-type"].startswith("application/problem+json")


async def test_delete_refused_while_referenced_unless_detach(client, snapshot):
    b = await create(client)
    a = await create(client, edges=[edge(b["id"])])
    before = snapshot()
    refused = await client.delete(f"/nodes/{b['id']}")
    assert refused.status_code == 409
    assert a["id"] in refused.json()["detail"]
    assert snapshot() == before
    assert (await client.delete(f"/nodes/{b['id']}", params={"detach": "true"})).status_code == 204
    after = (await client.get(f"/nodes/{a['id']}")).json()
    assert after["lom"]["adjacency"]["edges"] == []
    assert after["revision"] == 2


async def test_recreated_node_gets_a_validator_of_its_own(client):
    a = await create(client)
    old = (await client.get(f"/nodes/{a['id']}")).headers["etag"]
    await client.delete(f"/nodes/{a['id']}")
    again = await client.post("/nodes", json=node(a["id"]))
    new = again.headers["etag"]
    assert again.json()["revision"] == 1
    created = datetime.fromisoformat(again.json()["created_at"])
    assert new == f'"{nodes.etag(1, created)}"'
    assert old == f'"{nodes.etag(1, datetime.fromisoformat(a["created_at"]))}"'


async def test_history_records_each_revision_with_its_merge_patch(client):
    a = await create(client, name="One")
    await client.patch(
        f"/nodes/{a['id']}",
        json={"name": "Two"},
        headers={"content-type": "application/merge-patch+json"},
    )
    await client.put(f"/nodes/{a['id']}/lom/adjacency", json={"edges": []})
    history = (await client.get(f"/nodes/{a['id']}/history")).json()
    revisions = [(h["revision"], h["model"]) for h in history["items"]]
    assert revisions == [(1, "node"), (2, "node"), (3, "adjacency")]
    assert history["items"][1]["change"] == {"name": "Two"}


async def test_history_takes_a_time_range(client):
    a = await create(client, name="One")
    for name in ("Two", "Three"):
        await client.patch(
            f"/nodes/{a['id']}", json={"name": name}, headers={"content-type": "application/json"}
        )
    every = (await client.get(f"/nodes/{a['id']}/history")).json()["items"]
    second = every[1]["at"]
    path = f"/nodes/{a['id']}/history"
    since = (await client.get(path, params={"from": second})).json()["items"]
    assert [h["revision"] for h in since] == [2, 3]
    before = (await client.get(path, params={"to": second})).json()["items"]
    assert [h["revision"] for h in before] == [1]
    both = (await client.get(path, params={"from": second, "to": every[2]["at"]})).json()
    assert [h["revision"] for h in both["items"]] == [2]
    backwards = await client.get(path, params={"from": every[2]["at"], "to": second})
    assert backwards.status_code == 422
    assert problem_fields(backwards) == ["from"]


async def test_history_pages(client):
    a = await create(client)
    for i in range(4):
        await client.patch(
            f"/nodes/{a['id']}",
            json={"name": f"v{i}"},
            headers={"content-type": "application/json"},
        )
    page = (await client.get(f"/nodes/{a['id']}/history", params={"limit": 2})).json()
    assert [h["revision"] for h in page["items"]] == [1, 2]
    following = await client.get(
        f"/nodes/{a['id']}/history", params={"cursor": page["next_cursor"]}
    )
    rest = following.json()
    assert [h["revision"] for h in rest["items"]] == [3, 4, 5]
    assert rest["next_cursor"] is None
    assert "link" not in following.headers


async def test_list_paginates_with_cursor_and_link(client):
    ids = sorted(unique("p") for _ in range(5))
    for i in ids:
        await client.post("/nodes", json=node(i, kind="probe"))
    seen = []
    params = {"limit": 2, "kind": "probe"}
    while True:
        response = await client.get("/nodes", params=params)
        page = response.json()
        seen += [n["id"] for n in page["items"]]
        if not page["next_cursor"]:
            assert "link" not in response.headers
            break
        assert 'rel="next"' in response.headers["link"]
        params = {**params, "cursor": page["next_cursor"]}
    assert seen == ids


@pytest.mark.parametrize(
    ("params", "expected"),
    [
        ({"name_prefix": "lab"}, {"lab-a", "lab-b"}),
        ({"name_prefix": "LAB"}, {"lab-a", "lab-b"}),
        ({"site": "north"}, {"lab-a"}),
        ({"floor": "2"}, {"lab-b", "office"}),
        ({"kind": "room", "floor": "2"}, {"office"}),
    ],
)
async def test_list_filters(client, params, expected):
    await client.post(
        "/nodes",
        json=node("lab-a", name="Lab A", kind="lab", location={"site": "north", "floor": "1"}),
    )
    await client.post(
        "/nodes",
        json=node("lab-b", name="Lab B", kind="lab", location={"site": "south", "floor": "2"}),
    )
    await client.post(
        "/nodes",
        json=node("office", name="Office", kind="room", location={"site": "south", "floor": "2"}),
    )
    page = (await client.get("/nodes", params={"limit": 1000, **params})).json()
    assert {n["id"] for n in page["items"]} == expected


async def test_bad_cursor_is_422(client):
    response = await client.get("/nodes", params={"cursor": "%%%"})
    assert response.status_code == 422
    assert problem_fields(response) == ["cursor"]


async def test_tag_moves_between_domains_and_records_sightings(client):
    a = await create(client, tags=[tag("tag-x", reader="r1")])
    b = await create(client)
    moved = await client.put(
        f"/nodes/{b['id']}/lom/dynamic-features", json={"tags": [tag("tag-x", reader="r2")]}
    )
    assert moved.status_code == 200, moved.text
    assert (await client.get(f"/nodes/{a['id']}/lom/dynamic-features")).json()["tags"] == []
    found = (await client.get("/features/dynamic", params={"tag": "tag-x"})).json()
    assert found["node"] == b["id"]
    assert [s["node"] for s in found["sightings"]] == [b["id"], a["id"]]
    history = (await client.get(f"/nodes/{a['id']}/history")).json()["items"]
    assert history[-1]["model"] == "dynamic_features"


async def test_static_feature_by_guid(client):
    a = await create(client, features=[feature("urn:x:phone-1", position=[1, 2, 0.5])])
    found = (await client.get("/features/static/urn:x:phone-1")).json()
    assert found["node"] == a["id"]
    assert found["position"] == [1.0, 2.0, 0.5]
    listed = (await client.get("/features/static", params={"kind": "telephone"})).json()
    assert "urn:x:phone-1" in [f["guid"] for f in listed["items"]]
