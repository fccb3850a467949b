"""The demo: ELMA's seven nodes and the laboratory."""

import json

import pytest
from sqlalchemy import select

from models3d import elma_body
from sim_bridge.seed import seed
from storage import nodes, orm
from storage.nodes import rows

pytestmark = pytest.mark.anyio
LEG_VARIABLES = {
    "nviAlphaCmd",
    "nviBetaCmd",
    "nvoAlphaPos",
    "nvoBetaPos",
    "nvoGroundContact",
    "nviGroundOvr",
    "nviLegTrigger",
    "nviSeqCount",
    "nviHeartbeat",
    "nvoLegState",
}


@pytest.fixture
def seeded(database, app):
    with database.write() as s:
        report = seed(s, app.state.services.blobs)
    return report


async def test_seed_writes_the_robot_and_the_lab_once(database, app, seeded):
    assert seeded.nodes_created == 19
    with database.write() as s:
        assert seed(s, app.state.services.blobs) is None


async def test_each_leg_has_the_variables_the_simulation_drives(client, seeded):
    for leg in elma_body.LEGS:
        names = {v["name"] for v in (await client.get(f"/nodes/elma-leg-{leg}/nv")).json()["items"]}
        assert names >= LEG_VARIABLES
        perf = (await client.get(f"/nodes/elma-leg-{leg}/lom/performance")).json()
        resolved = await client.get("/resolve", params={"ref": perf["reference"]["ref"]})
        assert resolved.json()["sha256"] == perf["reference"]["sha256"]
        pose = (await client.get(f"/nodes/elma-leg-{leg}/lom/localisation")).json()["pose"]
        assert pose["parent"] == "elma-head"
        assert tuple(pose["translation"]) == pytest.approx(elma_body.hip_translation(leg))


async def test_brain_commands_reach_every_leg(client, seeded):
    head = (await client.get("/nodes/elma-head/nv")).json()["items"]
    targets = {c["node"] for v in head for c in v["connections"]}
    assert targets == {f"elma-leg-{leg}" for leg in elma_body.LEGS}
    assert len(head) <= 63


async def test_a_lesion_is_a_write_to_the_ground_override(client, seeded):
    response = await client.put(
        "/nodes/elma-leg-l2/nv/nviGroundOvr", json={"value": {"value": 0, "state": 0}}
    )
    assert response.status_code == 200, response.text


async def test_the_laboratory_access_node_has_five_neighbours_and_features(client, seeded):
    access = (await client.get("/nodes/lab-access")).json()
    assert len(access["lom"]["adjacency"]["edges"]) == 5
    phone = (await client.get("/features/static", params={"kind": "telephone"})).json()["items"]
    assert [p["node"] for p in phone] == ["lab-office"]
    people = (await client.get("/features/dynamic", params={"kind": "person"})).json()["items"]
    assert len(people) == 2
    lights = await client.put(
        "/nodes/lab-access/nv/nviLights", json={"value": {"value": 100, "state": 1}}
    )
    assert lights.json()["delivered_to"] == [{"node": "lab-light-1", "nv": "nviLamp"}]


async def test_cached_documents_agree_with_the_rows(database, seeded):
    with database.read() as s:
        for node in s.scalars(select(orm.Node)):
            assert rows.document_from_rows(s, node) == json.loads(node.document), node.id
            found = nodes.document(s, node.id)
            document, offset = found.body, found.lom_offset
            lom = json.dumps(json.loads(node.document)["lom"], separators=(",", ":")).encode()
            assert rows.lom_slice(document, offset) == lom


async def test_each_elma_node_holds_its_mesh_and_the_legs_their_joints(client, seeded):
    from tests.gltf_validator import assert_valid

    leg_type = (await client.get("/device-types/elma-leg/versions/1.0.0")).json()
    type_joints = leg_type["template"]["localisation"]["joints"]
    assert [(j["name"], j["axis"], j["max_deg"]) for j in type_joints] == [
        ("alpha", "z", 35.0),
        ("beta", "y", 40.0),
    ]
    checked = set()
    for node_id in ["elma-head", *(f"elma-leg-{leg}" for leg in elma_body.LEGS)]:
        localisation = (await client.get(f"/nodes/{node_id}/lom/localisation")).json()
        (mesh,) = [r for r in localisation["representations"] if r["kind"] == "mesh"]
        got = await client.get(mesh["uri"].removeprefix("/api/v1"))
        assert got.status_code == 200
        assert got.headers["content-type"] == "model/gltf-binary"
        if got.headers["etag"] not in checked:
            assert_valid(got.content)
            checked.add(got.headers["etag"])
        if node_id != "elma-head":
            assert localisation["joints"] == type_joints
    assert len(checked) == 3  # the chassis, a left leg, a right leg


async def test_more_robots_are_copies_wired_among_themselves(database, app, seeded, client):
    from sim_bridge.seed import seed_copies

    with database.write() as s:
        assert seed_copies(s, app.state.services.blobs, 3) == ["elma-2", "elma-3"]
    head = (await client.get("/nodes/elma-3-head")).json()
    assert head["location"]["site"] == "elma-3"
    triggers = [
        nv["connections"]
        for block in head["lom"]["control"]["blocks"]
        for nv in block["network_variables"]
        if nv["name"] == "nvoTriggerL1"
    ]
    assert triggers == [[{"node": "elma-3-leg-l1", "nv": "nviLegTrigger"}]]
    scene = await client.get("/robots/elma-3/scene.glb")
    assert scene.status_code == 200
    run = await client.post("/sims", json={"robot": "elma-2"})
    assert run.status_code == 201
    assert {leg["node"] for leg in run.json()["legs"]} == {
        f"elma-2-leg-{leg}" for leg in ("l1", "l2", "l3", "r1", "r2", "r3")
    }
