"""Device-type registry: versions, life cycle, templates, artefacts, perf:// resolution."""

import base64

import pytest

from lom.access import Scope
from tests.conftest import api_client, make_token
from tests.factories import (
    artefact_body,
    block,
    create,
    device_type,
    node,
    nv,
    problem_fields,
    sha256,
    unique,
)

pytestmark = pytest.mark.anyio
MERGE = {"content-type": "application/merge-patch+json"}
LEG_TEMPLATE = {
    "control": {
        "blocks": [
            block(
                "servo", nv("nviCmd", type_="SNVT_angle_deg"), nv("nvoPos", "out", "SNVT_angle_deg")
            )
        ]
    }
}


async def test_create_list_and_show_versions(client):
    name = unique("dt")
    await device_type(client, name, "1.0.0", release=False, template=LEG_TEMPLATE)
    await device_type(client, name, "1.10.0", release=False)
    await device_type(client, name, "1.2.0", release=False)
    pages = (await client.get("/device-types", params={"limit": 1000})).json()
    listed = {d["name"]: d for d in pages["items"]}
    assert listed[name]["versions"] == ["1.0.0", "1.2.0", "1.10.0"]
    assert listed[name]["latest"] == "1.10.0"
    versions = (await client.get(f"/device-types/{name}")).json()["items"]
    assert [v["state"] for v in versions] == ["draft", "draft", "draft"]
    one = (await client.get(f"/device-types/{name}/versions/1.0.0")).json()
    assert one["template"]["control"]["blocks"][0]["name"] == "servo"


async def test_duplicate_version_is_409_naming_version(client):
    name = unique("dt")
    await device_type(client, name)
    response = await client.post("/device-types", json={"name": name, "version": "1.0.0"})
    assert response.status_code == 409
    assert problem_fields(response) == ["version"]


async def test_life_cycle_draft_released_deprecated(client):
    name = unique("dt")
    await device_type(client, name, release=False)
    patched = await client.patch(
        f"/device-types/{name}/versions/1.0.0", json={"description": "changed"}, headers=MERGE
    )
    assert patched.status_code == 200
    assert patched.json()["description"] == "changed"
    assert (await client.post(f"/device-types/{name}/versions/1.0.0/deprecate")).status_code == 409
    released = await client.post(f"/device-types/{name}/versions/1.0.0/release")
    assert released.json()["state"] == "released"
    assert released.json()["released_at"] is not None
    frozen = await client.patch(
        f"/device-types/{name}/versions/1.0.0", json={"description": "again"}, headers=MERGE
    )
    assert frozen.status_code == 409
    assert (await client.post(f"/device-types/{name}/versions/1.0.0/release")).status_code == 409
    deprecated = await client.post(f"/device-types/{name}/versions/1.0.0/deprecate")
    assert deprecated.json()["state"] == "deprecated"


async def test_template_with_features_or_adjacency_is_refused(client):
    response = await client.post(
        "/device-types",
        json={"name": unique("dt"), "version": "1.0.0", "template": {"adjacency": {"edges": []}}},
    )
    assert response.status_code == 422
    assert problem_fields(response) == ["template.adjacency"]


async def test_template_over_its_own_limit_is_refused(client):
    response = await client.post(
        "/device-types",
        json={
            "name": unique("dt"),
            "version": "1.0.0",
            "max_network_variables": 1,
            "template": LEG_TEMPLATE,
        },
    )
    assert response.status_code == 422
    assert problem_fields(response) == ["template.control"]


async def test_node_from_device_type_gets_the_template_and_latest_release(client):
    name = unique("dt")
    await device_type(client, name, "1.0.0", template=LEG_TEMPLATE, node_kind="leg")
    await device_type(client, name, "2.0.0", release=False)
    response = await client.post("/nodes", json=node(device_type=name))
    assert response.status_code == 201, response.text
    body = response.json()
    assert body["device_type_version"] == "1.0.0"
    assert body["kind"] == "leg"
    assert [v["name"] for v in body["lom"]["control"]["blocks"][0]["network_variables"]] == [
        "nviCmd",
        "nvoPos",
    ]


async def test_node_models_given_override_the_template(client):
    name = unique("dt")
    await device_type(client, name, template=LEG_TEMPLATE)
    response = await client.post("/nodes", json=node(device_type=name, blocks=[]))
    assert response.json()["lom"]["control"]["blocks"] == []


async def test_unknown_device_type_or_version_is_422(client, snapshot):
    before = snapshot()
    r1 = await client.post("/nodes", json=node(device_type="no-such-type"))
    assert r1.status_code == 422
    assert problem_fields(r1) == ["device_type"]
    name = unique("dt")
    await device_type(client, name)
    before = snapshot()
    r2 = await client.post("/nodes", json=node(device_type=name, device_type_version="9.9.9"))
    assert r2.status_code == 422
    assert problem_fields(r2) == ["device_type_version"]
    assert snapshot() == before


async def test_the_limit_on_network_variables_comes_from_the_device_type(client, snapshot):
    name = unique("dt")
    await device_type(client, name, max_network_variables=2)
    before = snapshot()
    response = await client.post(
        "/nodes",
        json=node(device_type=name, blocks=[block("b", nv("nviA"), nv("nviB"), nv("nviC"))]),
    )
    assert response.status_code == 422
    assert problem_fields(response) == ["lom.control"]
    assert "at most 2" in response.json()["detail"]
    assert snapshot() == before


async def test_neuron_nodes_without_a_type_allow_63_variables(client):
    ok = await client.post(
        "/nodes", json=node(blocks=[block("b", *(nv(f"nvi{i}") for i in range(63)))])
    )
    assert ok.status_code == 201
    too_many = await client.post(
        "/nodes", json=node(blocks=[block("b", *(nv(f"nvi{i}") for i in range(64)))])
    )
    assert too_many.status_code == 422


async def test_artefacts_register_fetch_release_and_resolve(client):
    name = unique("dt")
    await device_type(client, name)
    content = b'{"blocks": ["servo"]}'
    created = await client.post(
        f"/device-types/{name}/performance-models", json=artefact_body("servo", "1.0.0", content)
    )
    assert created.status_code == 201, created.text
    meta = created.json()
    assert meta["sha256"] == sha256(content)
    assert meta["ref"] == f"perf://{name}/servo@1.0.0"
    fetched = await client.get("/" + meta["href"])  # relative to the API root
    assert fetched.content == content
    assert fetched.headers["etag"] == f'"{sha256(content)}"'
    resolved = await client.get("/resolve", params={"ref": meta["ref"]})
    assert resolved.json()["href"] == meta["href"]
    base = f"/device-types/{name}/performance-models/servo/versions/1.0.0"
    replaced = await client.put(base, json=artefact_body("servo", "1.0.0", b"{}"))
    assert replaced.json()["sha256"] == sha256(b"{}")
    assert (await client.post(base + "/release")).json()["state"] == "released"
    immutable = await client.put(base, json=artefact_body("servo", "1.0.0", content))
    assert immutable.status_code == 409
    assert (await client.post(base + "/deprecate")).json()["state"] == "deprecated"
    assert (await client.get("/resolve", params={"ref": meta["ref"]})).json()[
        "state"
    ] == "deprecated"


async def test_bad_artefacts_and_references(client):
    name = unique("dt")
    await device_type(client, name)
    bad64 = await client.post(
        f"/device-types/{name}/performance-models",
        json={**artefact_body(), "content_base64": "***"},
    )
    assert bad64.status_code == 422
    assert problem_fields(bad64) == ["content_base64"]
    no_type = await client.post("/device-types/nobody/performance-models", json=artefact_body())
    assert no_type.status_code == 404
    assert (await client.get("/resolve", params={"ref": "perf://a/b@1.0.0"})).status_code == 404
    malformed = await client.get("/resolve", params={"ref": "not-a-ref"})
    assert malformed.status_code == 422
    assert problem_fields(malformed) == ["ref"]


async def test_a_node_reference_must_resolve_with_its_sha256(client, snapshot):
    name = unique("dt")
    await device_type(client, name)
    content = b"model"
    await client.post(
        f"/device-types/{name}/performance-models", json=artefact_body("m", "1.0.0", content)
    )
    ref = f"perf://{name}/m@1.0.0"
    good = await create(
        client, lom={"performance": {"reference": {"ref": ref, "sha256": sha256(content)}}}
    )
    assert good["lom"]["performance"]["reference"]["ref"] == ref
    before = snapshot()
    wrong_sha = await client.post(
        "/nodes",
        json=node(lom={"performance": {"reference": {"ref": ref, "sha256": sha256(b"other")}}}),
    )
    assert wrong_sha.status_code == 422
    assert problem_fields(wrong_sha) == ["lom.performance.reference.sha256"]
    missing = await client.post(
        "/nodes",
        json=node(
            lom={
                "performance": {
                    "reference": {"ref": f"perf://{name}/m@2.0.0", "sha256": sha256(content)}
                }
            }
        ),
    )
    assert problem_fields(missing) == ["lom.performance.reference.ref"]
    assert snapshot() == before


async def test_content_base64_must_be_strict_base64(client):
    name = unique("dt")
    await device_type(client, name)
    payload = base64.b64encode(b"x").decode() + "!"
    response = await client.post(
        f"/device-types/{name}/performance-models",
        json={**artefact_body(), "content_base64": payload},
    )
    assert response.status_code == 422


async def _registry_writes(client, name):
    """Every registry write, each aimed at a draft an admin made (type ``name``, artefact m)."""
    await device_type(client, name, release=False, template=LEG_TEMPLATE)
    made = await client.post(f"/device-types/{name}/performance-models", json=artefact_body("m"))
    assert made.status_code == 201, made.text
    artefact = f"/device-types/{name}/performance-models/m/versions/1.0.0"
    return [
        ("POST", "/device-types", {"name": unique("dt"), "version": "1.0.0"}, {}),
        (
            "PATCH",
            f"/device-types/{name}/versions/1.0.0",
            {"template": {"control": {"blocks": [block("injected")]}}},
            MERGE,
        ),
        ("POST", f"/device-types/{name}/performance-models", artefact_body("m2"), {}),
        ("PUT", artefact, artefact_body("m", content=b"injected"), {}),
    ]


async def test_registry_writes_need_the_registry_scope_and_an_unlimited_token(
    app, client, database, snapshot
):
    name = unique("dt")
    writes = await _registry_writes(client, name)
    refused = {
        "a limited write token": make_token(database, "tenant", [Scope.write], sites=["north"]),
        "a limited registry token": make_token(
            database, "tenant registrar", [Scope.registry], node_prefixes=["north."]
        ),
        "a plain write token": make_token(database, "integrator", [Scope.write, Scope.sim]),
    }
    before = snapshot()
    for who, token in refused.items():
        async with api_client(app, token) as c:
            for method, path, body, headers in writes:
                answer = await c.request(method, path, json=body, headers=headers)
                assert answer.status_code == 403, (who, method, path, answer.text)
                assert answer.headers["content-type"] == "application/problem+json"
    assert snapshot() == before
    template = (await client.get(f"/device-types/{name}/versions/1.0.0")).json()["template"]
    assert template["control"]["blocks"][0]["name"] == "servo"  # nothing injected

    registrar = make_token(database, "registrar", [Scope.registry])
    async with api_client(app, registrar) as c:
        for method, path, body, headers in writes:
            answer = await c.request(method, path, json=body, headers=headers)
            assert answer.status_code in (200, 201), (method, path, answer.text)
        template = (await c.get(f"/device-types/{name}/versions/1.0.0")).json()["template"]
        assert template["control"]["blocks"][0]["name"] == "injected"
        release = await c.post(f"/device-types/{name}/versions/1.0.0/release")
        assert release.status_code == 403  # releasing stays the admin's
        assert "'admin' scope" in release.json()["detail"]


async def test_a_limited_admin_may_not_release_or_deprecate(app, client, database, snapshot):
    name = unique("dt")
    await device_type(client, name, "1.0.0")
    await device_type(client, name, "2.0.0", release=False)
    artefacts = f"/device-types/{name}/performance-models"
    for model in ("draft", "released"):
        made = await client.post(artefacts, json=artefact_body(model))
        assert made.status_code == 201, made.text
    assert (await client.post(f"{artefacts}/released/versions/1.0.0/release")).status_code == 200
    paths = [
        f"/device-types/{name}/versions/2.0.0/release",
        f"/device-types/{name}/versions/1.0.0/deprecate",
        f"{artefacts}/draft/versions/1.0.0/release",
        f"{artefacts}/released/versions/1.0.0/deprecate",
    ]
    limited = make_token(database, "site admin", [Scope.admin], sites=["north"])
    before = snapshot()
    async with api_client(app, limited) as c:
        for path in paths:
            answer = await c.post(path)
            assert answer.status_code == 403, (path, answer.text)
            assert "spans every node" in answer.json()["detail"]
        assert (await c.get(f"/device-types/{name}")).status_code == 200  # reading is open
    assert snapshot() == before
    for path in paths:  # the same, by an admin limited to nothing
        assert (await client.post(path)).status_code == 200, path
