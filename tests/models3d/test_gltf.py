"""GLB and glTF written from a packed template: valid, and true to the kinematics."""

import io
import itertools
import math

import numpy as np
import pygltflib
import pytest
import trimesh

from models3d import elma_body, gltf, kinematics, meshes
from tests.gltf_validator import assert_valid

LEG_NODES = [f"elma-leg-{leg}" for leg in elma_body.LEGS]
Y_UP = kinematics.rotation("x", -90.0)
"""The scene root every GLB and glTF hangs under: the LOM's +z up turned to glTF's +y."""
GRID = list(itertools.product((-35.0, -10.0, 0.0, 22.5, 35.0), (-40.0, 0.0, 15.0, 40.0)))


@pytest.fixture(scope="module")
def template() -> gltf.SceneTemplate:
    parts = [
        gltf.Part("chassis", meshes.chassis()),
        gltf.Part("leg-left", meshes.mounted_leg("l")),
        gltf.Part("leg-right", meshes.mounted_leg("r")),
    ]
    legs = [gltf.Node(name, f"leg-{'left' if name[-2] == 'l' else 'right'}") for name in LEG_NODES]
    return gltf.SceneTemplate(
        parts, [gltf.Node("elma-head", "chassis", tuple(LEG_NODES)), *legs], ["elma-head"]
    )


def posed(alpha: float, beta: float) -> dict[str, gltf.Transform]:
    return {
        name: gltf.Transform.of(elma_body.leg_transform(leg, alpha, beta))
        for name, leg in zip(LEG_NODES, elma_body.LEGS, strict=True)
    }


def _global(doc: pygltflib.GLTF2, index: int) -> np.ndarray:
    parents = {c: i for i, n in enumerate(doc.nodes) for c in (n.children or [])}
    chain = []
    while index is not None:
        chain.append(index)
        index = parents.get(index)
    m = np.eye(4)
    for i in reversed(chain):
        node = doc.nodes[i]
        local = np.eye(4)
        x, y, z, w = node.rotation or (0, 0, 0, 1)
        assert math.fsum(c * c for c in (x, y, z, w)) == pytest.approx(1.0, abs=1e-9)
        local[:3, :3] = trimesh.transformations.quaternion_matrix((w, x, y, z))[:3, :3]
        local[:3, 3] = node.translation or (0, 0, 0)
        m = m @ local
    return m


def test_every_output_passes_the_khronos_validator(template):
    transforms = posed(20.0, -10.0)
    assert_valid(template.glb(transforms), ".glb")
    assert_valid(template.gltf(transforms), ".gltf")
    track = gltf.Track(
        "elma-leg-l1",
        [0.0, 0.5, 1.0],
        [gltf.Transform.of(elma_body.leg_transform("l1", a, 0.0)) for a in (0.0, 30.0, 0.0)],
    )
    assert_valid(template.glb(transforms, [track]), ".glb")


@pytest.mark.parametrize(("alpha", "beta"), GRID)
def test_forward_kinematics_is_the_gltf_global_transform_of_the_foot(template, alpha, beta):
    doc = pygltflib.GLTF2.load_from_bytes(template.glb(posed(alpha, beta)))
    names = [n.name for n in doc.nodes]
    for leg, name in zip(elma_body.LEGS, LEG_NODES, strict=True):
        world = _global(doc, names.index(name))
        foot = world @ elma_body.mount(elma_body.side(leg)) @ np.array([*elma_body.FOOT_POINT, 1.0])
        expected = Y_UP @ np.array([*elma_body.foot_position(leg, alpha, beta), 1.0])
        assert np.allclose(foot[:3], expected[:3], atol=1e-6)


def test_trimesh_and_pygltflib_read_back_the_same_nodes_and_transforms(template):
    transforms = posed(12.0, 30.0)
    data = template.glb(transforms)
    doc = pygltflib.GLTF2.load_from_bytes(data)
    assert [n.name for n in doc.nodes] == ["elma-head", *LEG_NODES, gltf.UP_ROOT]
    assert doc.scenes[0].nodes == [len(doc.nodes) - 1]
    scene = trimesh.load(io.BytesIO(data), file_type="glb")
    for leg, name in zip(elma_body.LEGS, LEG_NODES, strict=True):
        matrix, _ = scene.graph[name]
        assert np.allclose(matrix, Y_UP @ elma_body.leg_transform(leg, 12.0, 30.0), atol=1e-6)
        assert np.allclose(
            _global(doc, doc.nodes.index(next(n for n in doc.nodes if n.name == name))),
            matrix,
            atol=1e-6,
        )


@pytest.mark.parametrize("file_type", ["stl", "obj", "ply"])
def test_baked_exports_move_the_vertices(template, file_type):
    mesh = template.baked(posed(35.0, 40.0))
    data = template.export(posed(35.0, 40.0), file_type)
    loaded = trimesh.load(io.BytesIO(data), file_type=file_type)
    assert len(loaded.faces) == len(mesh.faces)
    # the foot of L1 is where the kinematics put it
    foot = elma_body.foot_position("l1", 35.0, 40.0)
    assert np.min(np.linalg.norm(loaded.vertices - foot, axis=1)) < 1e-5
