"""Posed meshes and robot scenes over the API: valid glTF, the kinematics' transforms, 304s."""

import io
from datetime import timedelta

import numpy as np
import pygltflib
import pytest
import trimesh

from lom.access import SYSTEM, Scope
from models3d import elma_body, kinematics
from sim_bridge.seed import seed
from storage import values
from storage.types import utcnow
from storage.values import BOTH, Value
from tests.conftest import api_client, make_token
from tests.factories import problem_fields
from tests.gltf_validator import assert_valid

pytestmark = pytest.mark.anyio
LEG_NODES = [f"elma-leg-{leg}" for leg in elma_body.LEGS]


@pytest.fixture
def seeded(database, app):
    with database.write() as s:
        seed(s, app.state.services.blobs)


NOW = timedelta(0)


def _set_angles(database, node_id: str, alpha: float, beta: float) -> None:
    """The leg reports new servo positions, as the simulation will."""
    reported = [Value(node_id, "nvoAlphaPos", alpha), Value(node_id, "nvoBetaPos", beta)]
    with database.write() as s:
        done = values.ingest(
            s, reported, actor=SYSTEM, may_set=BOTH, source="sim", now=utcnow(), max_future=NOW
        )
    assert not done.refused


def _local(node: pygltflib.Node) -> np.ndarray:
    m = np.eye(4)
    x, y, z, w = node.rotation or (0.0, 0.0, 0.0, 1.0)
    m[:3, :3] = trimesh.transformations.quaternion_matrix((w, x, y, z))[:3, :3]
    m[:3, 3] = node.translation or (0.0, 0.0, 0.0)
    return m


async def test_the_scene_is_the_chassis_with_six_legs_at_their_current_poses(
    client, database, seeded
):
    _set_angles(database, "elma-leg-l1", 20.0, 10.0)
    _set_angles(database, "elma-leg-r3", -30.0, -5.0)
    got = await client.get("/robots/elma/scene.glb")
    assert got.status_code == 200
    assert got.headers["content-type"] == "model/gltf-binary"
    assert_valid(got.content)
    doc = pygltflib.GLTF2.load_from_bytes(got.content)
    names = [n.name for n in doc.nodes]
    head = doc.nodes[names.index("elma-head")]
    (root,) = doc.scenes[0].nodes
    assert doc.nodes[root].name == "Z-up"  # glTF is +y up: the z-up robot is turned over
    assert doc.nodes[root].children == [names.index("elma-head")]
    assert sorted(names[i] for i in head.children) == LEG_NODES
    angles = {"l1": (20.0, 10.0), "r3": (-30.0, -5.0)}
    for leg, name in zip(elma_body.LEGS, LEG_NODES, strict=True):
        expected = elma_body.leg_transform(leg, *angles.get(leg, (0.0, 0.0)))
        assert np.allclose(_local(doc.nodes[names.index(name)]), expected, atol=1e-9)
    assert len(doc.meshes) == 3  # chassis, left leg, right leg: the vertices are not baked


async def test_a_viewer_polling_gets_304_until_something_moves(client, database, seeded):
    first = await client.get("/robots/elma/scene.glb")
    tag = first.headers["etag"]
    again = await client.get("/robots/elma/scene.glb", headers={"If-None-Match": tag})
    assert (again.status_code, again.content) == (304, b"")
    assert again.headers["etag"] == tag
    _set_angles(database, "elma-leg-l2", 5.0, 5.0)
    moved = await client.get("/robots/elma/scene.glb", headers={"If-None-Match": tag})
    assert moved.status_code == 200
    assert moved.headers["etag"] != tag
    # a mesh file replaced without a revision of its node changes the scene too
    tag = moved.headers["etag"]
    box = trimesh.creation.box().export(file_type="glb")
    put = await client.put(
        "/nodes/elma-leg-l2/files/2",
        params={"name": "box.glb"},
        content=box,
        headers={"content-type": "model/gltf-binary"},
    )
    assert put.status_code == 200
    assert (
        await client.get("/robots/elma/scene.glb", headers={"If-None-Match": tag})
    ).status_code == 200


@pytest.mark.parametrize("file_format", ["gltf", "stl", "obj", "ply"])
async def test_other_formats(client, database, seeded, file_format):
    _set_angles(database, "elma-leg-l1", 35.0, 40.0)
    got = await client.get(f"/robots/elma/scene.{file_format}")
    assert got.status_code == 200
    if file_format == "gltf":
        assert_valid(got.content, ".gltf")
        return
    mesh = trimesh.load(io.BytesIO(got.content), file_type=file_format)
    foot = elma_body.foot_position("l1", 35.0, 40.0)
    assert np.min(np.linalg.norm(mesh.vertices - foot, axis=1)) < 1e-5  # baked in


async def test_a_node_mesh_at_given_current_and_neutral_angles(client, database, seeded):
    _set_angles(database, "elma-leg-r1", 10.0, 0.0)
    current = await client.get("/nodes/elma-leg-r1/localisation/mesh")
    neutral = await client.get("/nodes/elma-leg-r1/localisation/mesh", params={"pose": "neutral"})
    given = await client.get(
        "/nodes/elma-leg-r1/localisation/mesh", params={"alpha": "10", "pose": "neutral"}
    )
    for response in (current, neutral, given):
        assert response.status_code == 200
        assert_valid(response.content)
    assert current.headers["etag"] != neutral.headers["etag"]
    assert current.content == given.content
    node = next(
        n for n in pygltflib.GLTF2.load_from_bytes(given.content).nodes if n.name == "elma-leg-r1"
    )
    expected = kinematics.rotation("z", 10.0) @ kinematics.rotation("y", 0.0)
    assert np.allclose(_local(node), expected, atol=1e-9)
    head = await client.head("/nodes/elma-leg-r1/localisation/mesh")
    assert head.headers["content-length"] == str(len(current.content))
    part = await client.get("/nodes/elma-leg-r1/localisation/mesh", headers={"Range": "bytes=0-3"})
    assert (part.status_code, part.content) == (206, b"glTF")


async def test_bad_poses_formats_and_robots_are_problems(client, seeded):
    beyond = await client.get("/nodes/elma-leg-l1/localisation/mesh", params={"beta": "41"})
    assert beyond.status_code == 422
    assert problem_fields(beyond) == ["beta"]
    assert beyond.json()["max_deg"] == 40.0
    unknown = await client.get("/nodes/elma-leg-l1/localisation/mesh", params={"gamma": "1"})
    assert (unknown.status_code, problem_fields(unknown)) == (422, ["gamma"])
    not_angle = await client.get("/nodes/elma-leg-l1/localisation/mesh", params={"alpha": "x"})
    assert (not_angle.status_code, problem_fields(not_angle)) == (422, ["alpha"])
    fmt = await client.get("/nodes/elma-leg-l1/localisation/mesh", params={"format": "fbx"})
    assert (fmt.status_code, problem_fields(fmt)) == (422, ["format"])
    assert (await client.get("/robots/elma/scene.fbx")).status_code == 422
    nobody = await client.get("/robots/nobody/scene.glb")
    assert nobody.status_code == 404
    assert nobody.headers["content-type"] == "application/problem+json"
    assert (await client.get("/nodes/lab-store/localisation/mesh")).status_code == 404
    assert (await client.get("/nodes/nobody/localisation/mesh")).status_code == 404


async def _point_mesh_at(client, node_id: str, uri: str) -> None:
    localisation = (await client.get(f"/nodes/{node_id}/lom/localisation")).json()
    for rep in localisation["representations"]:
        if rep["kind"] == "mesh":
            rep["uri"] = uri
    put = await client.put(f"/nodes/{node_id}/lom/localisation", json=localisation)
    assert put.status_code == 200, put.text


async def _store(client, node_id: str, index: int, mesh: trimesh.Trimesh, name: str) -> None:
    put = await client.put(
        f"/nodes/{node_id}/files/{index}",
        params={"name": name},
        content=mesh.export(file_type="glb"),
        headers={"content-type": "model/gltf-binary"},
    )
    assert put.status_code == 200, put.text


async def test_meshes_with_the_same_file_name_stay_apart(client, seeded):
    await _store(client, "elma-leg-l1", 3, trimesh.creation.box(extents=(1, 1, 1)), "chassis-2.glb")
    await _store(client, "elma-leg-l2", 3, trimesh.creation.icosphere(radius=2.0), "chassis.glb")
    await _point_mesh_at(client, "elma-leg-l1", "nodes/elma-leg-l1/files/3")
    await _point_mesh_at(client, "elma-leg-l2", "nodes/elma-leg-l2/files/3")
    doc = pygltflib.GLTF2.load_from_bytes((await client.get("/robots/elma/scene.glb")).content)
    names = [m.name for m in doc.meshes]
    assert len(names) == len(set(names)) == 5
    by_node = {n.name: doc.meshes[n.mesh].primitives[0] for n in doc.nodes if n.mesh is not None}
    extent = {
        node: doc.accessors[primitive.attributes.POSITION].max[0]
        for node, primitive in by_node.items()
    }
    assert extent["elma-leg-l1"] == pytest.approx(0.5)  # its own box, not the ball
    assert extent["elma-leg-l2"] == pytest.approx(2.0, abs=0.01)


async def test_a_mesh_outside_the_robot_and_circular_poses_are_refused(client, seeded):
    await _store(client, "lab-store", 5, trimesh.creation.box(), "box.glb")
    await _point_mesh_at(client, "elma-leg-l1", "nodes/lab-store/files/5")
    outside = await client.get("/robots/elma/scene.glb")
    assert outside.status_code == 422
    assert "not part of robot" in outside.json()["detail"]
    await _point_mesh_at(client, "elma-leg-l1", "nodes/elma-leg-l1/files/2")
    head = (await client.get("/nodes/elma-head/lom/localisation")).json()
    head["pose"]["parent"] = "elma-leg-l1"
    assert (await client.put("/nodes/elma-head/lom/localisation", json=head)).status_code == 200
    circle = await client.get("/robots/elma/scene.glb")
    assert circle.status_code == 422
    assert "circle" in circle.json()["detail"]


async def test_a_mesh_in_millimetres_is_drawn_in_metres(client, seeded):
    await _store(client, "elma-leg-l1", 3, trimesh.creation.box(extents=(100, 100, 100)), "mm.glb")
    localisation = (await client.get("/nodes/elma-leg-l1/lom/localisation")).json()
    for rep in localisation["representations"]:
        if rep["kind"] == "mesh":
            rep["uri"], rep["units"] = "nodes/elma-leg-l1/files/3", "mm"
    assert (
        await client.put("/nodes/elma-leg-l1/lom/localisation", json=localisation)
    ).status_code == 200
    got = await client.get("/nodes/elma-leg-l1/localisation/mesh", params={"format": "stl"})
    mesh = trimesh.load(io.BytesIO(got.content), file_type="stl")
    assert np.allclose(mesh.extents, (0.1, 0.1, 0.1), atol=1e-6)


async def test_a_token_out_of_a_robots_reach_gets_none_of_its_poses_scene_or_animation(
    app, client, database, seeded, snapshot
):
    samples = {"samples": [{"t": 1.0, "node": "elma-leg-l1", "joints": {"alpha": 5.0}}]}
    assert (await client.post("/robots/elma/poses", json=samples)).status_code == 201
    calls = [
        ("GET", "/robots/elma/scene.glb"),
        ("GET", "/robots/elma/scene.stl"),
        ("GET", "/robots/elma/animation.glb"),
        ("POST", "/robots/elma/poses"),
    ]
    north = make_token(database, "north", [Scope.sim], sites=["north"])
    by_prefix = make_token(database, "elma nodes", [Scope.sim], node_prefixes=["elma-"])
    before = snapshot()
    for token in (north, by_prefix):  # a robot is reached by its site, not its nodes' ids
        async with api_client(app, token) as c:
            for method, path in calls:
                answer = await c.request(method, path, json=samples if method == "POST" else None)
                assert answer.status_code == 403, (method, path, answer.text)
                assert answer.json()["field"] == "robot"
            assert (await c.head("/robots/elma/scene.glb")).status_code == 403
    assert snapshot() == before
    async with api_client(app, make_token(database, "elma", [Scope.sim], sites=["elma"])) as c:
        for method, path in calls:
            answer = await c.request(method, path, json=samples if method == "POST" else None)
            assert answer.status_code in (200, 201), (method, path, answer.text)
