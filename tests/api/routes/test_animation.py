"""Recorded poses and the glTF animation made of them: valid, and exactly the kinematics."""

import json
import math

import numpy as np
import pygltflib
import pytest
import trimesh
from typer.testing import CliRunner

from models3d import elma_body
from sim_bridge.seed import seed
from tests.factories import problem_fields
from tests.gltf_validator import assert_valid

pytestmark = pytest.mark.anyio
LEGS = ("l1", "r2")
TICKS = 12


@pytest.fixture
def seeded(database, app):
    with database.write() as s:
        seed(s, app.state.services.blobs)


def walk() -> list[dict]:
    return [
        {
            "t": 1.0 + k * 0.04,
            "node": f"elma-leg-{leg}",
            "joints": {"alpha": round(30 * math.sin(k / 3), 3), "beta": round(15 * k / TICKS, 3)},
        }
        for k in range(TICKS)
        for leg in LEGS
    ]


def _sampled(doc: pygltflib.GLTF2, data: bytes, node: str, path: str) -> tuple[list, list]:
    """Times and outputs of the channel animating ``path`` of ``node``."""
    blob = doc.binary_blob()
    names = [n.name for n in doc.nodes]

    def read(index: int) -> np.ndarray:
        accessor = doc.accessors[index]
        view = doc.bufferViews[accessor.bufferView]
        width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[accessor.type]
        raw = blob[view.byteOffset : view.byteOffset + view.byteLength]
        return np.frombuffer(raw, dtype="<f4").reshape(accessor.count, width)

    (animation,) = doc.animations
    for channel in animation.channels:
        if channel.target.node == names.index(node) and channel.target.path == path:
            sampler = animation.samplers[channel.sampler]
            return list(read(sampler.input)[:, 0]), list(read(sampler.output))
    raise AssertionError(f"no {path} channel for {node}")


def _matrix(translation, rotation) -> np.ndarray:
    m = np.eye(4)
    x, y, z, w = rotation
    m[:3, :3] = trimesh.transformations.quaternion_matrix((w, x, y, z))[:3, :3]
    m[:3, 3] = translation
    return m


async def test_a_recorded_walk_replays_exactly(client, seeded):
    recorded = await client.post("/robots/elma/poses", json={"samples": walk()})
    assert (recorded.status_code, recorded.json()) == (201, {"recorded": TICKS * len(LEGS)})
    got = await client.get("/robots/elma/animation.glb")
    assert got.status_code == 200
    assert got.headers["content-type"] == "model/gltf-binary"
    assert_valid(got.content)
    doc = pygltflib.GLTF2.load_from_bytes(got.content)
    for leg in LEGS:
        name = f"elma-leg-{leg}"
        times, turns = _sampled(doc, got.content, name, "rotation")
        _, moves = _sampled(doc, got.content, name, "translation")
        _, lifts = _sampled(doc, got.content, f"{name}/beta", "rotation")
        assert times == pytest.approx([k * 0.04 for k in range(TICKS)], abs=1e-6)  # from 0
        for k, sample in enumerate(s for s in walk() if s["node"] == name):
            hip = _matrix(moves[k], turns[k]) @ _matrix((0, 0, 0), lifts[k])
            foot = (
                hip @ elma_body.mount(elma_body.side(leg)) @ np.array([*elma_body.FOOT_POINT, 1.0])
            )
            expected = elma_body.foot_position(
                leg, sample["joints"]["alpha"], sample["joints"]["beta"]
            )
            assert np.allclose(foot[:3], expected, atol=1e-6)
        # one axis a node: the viewer's slerp between two samples is linear in the angle
        q0, q1 = turns[0], turns[1]
        half = trimesh.transformations.quaternion_slerp((q0[3], *q0[:3]), (q1[3], *q1[:3]), 0.5)
        a0, a1 = [s["joints"]["alpha"] for s in walk() if s["node"] == name][:2]
        mid = elma_body.hip_matrix(leg) @ trimesh.transformations.rotation_matrix(
            math.radians((a0 + a1) / 2), (0, 0, 1)
        )
        halfway = trimesh.transformations.quaternion_matrix(half)[:3, :3]
        assert np.allclose(halfway, mid[:3, :3], atol=1e-6)


async def test_from_and_to_select_the_interval(client, seeded):
    await client.post("/robots/elma/poses", json={"samples": walk()})
    part = await client.get("/robots/elma/animation.glb", params={"from": 1.1, "to": 1.2})
    doc = pygltflib.GLTF2.load_from_bytes(part.content)
    times, _ = _sampled(doc, part.content, "elma-leg-l1", "rotation")
    assert len(times) == 3  # t = 1.12, 1.16, 1.20
    empty = await client.get("/robots/elma/animation.glb", params={"from": 50})
    assert empty.status_code == 404
    bad = await client.get("/robots/elma/animation.glb", params={"from": -1})
    assert bad.status_code == 422


async def test_bad_recordings_store_nothing(client, seeded, snapshot):
    before = snapshot()
    cases = [
        ({"samples": [{"t": 0, "node": "lab-store", "joints": {}}]}, 404),
        ({"samples": [{"t": -1, "node": "elma-leg-l1", "joints": {}}]}, 422),
        ({"samples": [{"t": 0, "node": "elma-leg-l1", "joints": {"alpha": math.inf}}]}, 422),
        ({"samples": [{"t": 0, "node": "elma-leg-l1", "joints": {"gamma": 3}}]}, 422),
        ({"samples": [*walk(), {"t": 9, "node": "elma-leg-l1", "joints": {"alpha": 300}}]}, 422),
        ({"samples": []}, 422),
    ]
    for body, status in cases:
        response = await client.post(
            "/robots/elma/poses",
            content=json.dumps(body).replace("Infinity", "1e999"),
            headers={"content-type": "application/json"},
        )
        assert response.status_code == status, response.text
    beyond = await client.post(
        "/robots/elma/poses",
        json={"samples": [{"t": 0, "node": "elma-leg-l1", "joints": {"alpha": 36}}]},
    )
    assert problem_fields(beyond) == ["samples[0].joints.alpha"]
    assert (await client.post("/robots/nobody/poses", json={"samples": walk()})).status_code == 404
    assert snapshot() == before


async def test_a_leg_first_sampled_later_starts_neutral_and_float32_instants_merge(client, seeded):
    samples = [
        {"t": 0.0, "node": "elma-leg-l1", "joints": {"alpha": 1}},
        {"t": 1.0, "node": "elma-leg-r2", "joints": {"alpha": 30, "beta": 5}},
        {"t": 20000.0, "node": "elma-leg-l1", "joints": {"alpha": 10}},
        {"t": 20000.0009, "node": "elma-leg-l1", "joints": {"alpha": 12}},  # the same in float32
    ]
    assert (await client.post("/robots/elma/poses", json={"samples": samples})).status_code == 201
    got = await client.get("/robots/elma/animation.glb")
    assert got.status_code == 200
    assert_valid(got.content)
    doc = pygltflib.GLTF2.load_from_bytes(got.content)
    times, turns = _sampled(doc, got.content, "elma-leg-r2", "rotation")
    assert times == pytest.approx([0.0, 1.0])
    neutral = gltf_rotation(elma_body.hip_matrix("r2"))
    assert np.allclose(turns[0], neutral, atol=1e-6)  # at rest until its first sample
    l1_times, l1_turns = _sampled(doc, got.content, "elma-leg-l1", "rotation")
    assert l1_times == [0.0, 20000.0]
    later = gltf_rotation(elma_body.leg_transform("l1", 12.0, 0.0))  # the later of the two wins
    assert np.allclose(l1_turns[1], later, atol=1e-6)


def gltf_rotation(matrix: np.ndarray) -> tuple[float, float, float, float]:
    from models3d.kinematics import matrix_quaternion

    w, x, y, z = matrix_quaternion(matrix)
    return (x, y, z, w)


def test_lom_mesh_animate_turns_a_log_file_into_a_glb(tmp_path, monkeypatch):
    from api.cli import app as cli
    from storage.config import Settings, get_settings
    from storage.db import Database
    from storage.files.blobs import BlobStore
    from storage.migrate import upgrade

    url = f"sqlite:///{tmp_path / 'cli.db'}"
    monkeypatch.setenv("LOM_DATABASE_URL", url)
    get_settings.cache_clear()
    try:
        database = Database.open(Settings(database_url=url))
        upgrade(database.engine)
        with database.write() as s:
            seed(s, BlobStore.from_settings(get_settings()))
        database.dispose()
        log = tmp_path / "walk.jsonl"
        log.write_text("\n".join(json.dumps(s) for s in walk()) + "\n")
        out = tmp_path / "walk.glb"
        done = CliRunner().invoke(cli, ["mesh", "animate", str(log), "--out", str(out)])
        assert done.exit_code == 0, done.output
        assert_valid(out.read_bytes())
        broken = tmp_path / "broken.jsonl"
        broken.write_text(json.dumps(walk()[0]) + "\n{not json}\n")
        failed = CliRunner().invoke(cli, ["mesh", "animate", str(broken), "--out", str(out)])
        assert failed.exit_code == 1
        assert "line[2]" in failed.output
    finally:
        get_settings.cache_clear()
