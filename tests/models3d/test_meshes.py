"""ELMA's procedural meshes: one watertight solid each, built to the named dimensions."""

import itertools

import numpy as np
import pytest

from models3d import elma_body, meshes


@pytest.mark.parametrize("build", [meshes.chassis, meshes.leg])
def test_each_model_is_one_watertight_solid(build):
    mesh = build()
    assert mesh.is_watertight
    assert mesh.is_volume
    assert mesh.volume > 0
    assert len(mesh.split(only_watertight=False)) == 1


def test_the_chassis_carries_head_body_and_eight_brackets():
    bounds = meshes.chassis().bounds
    assert bounds[0][0] == pytest.approx(-elma_body.BODY_LENGTH / 2)
    front = elma_body.BODY_LENGTH / 2 + elma_body.HEAD_GAP + elma_body.HEAD_LENGTH
    assert bounds[1][0] == pytest.approx(front)
    assert bounds[1][1] == pytest.approx(elma_body.BODY_WIDTH / 2 + elma_body.BRACKET_REACH)
    assert len(elma_body.bracket_positions()) == 8
    # every hip lies between two brackets of its side
    for leg in elma_body.LEGS:
        x, y, _ = elma_body.hip_translation(leg)
        same_side = sorted(bx for bx, by, _ in elma_body.bracket_positions() if by * y > 0)
        assert any(a < x < b for a, b in itertools.pairwise(same_side))


def test_the_leg_reaches_its_foot_point():
    mesh = meshes.leg()
    lowest = mesh.vertices[np.argmin(mesh.vertices[:, 2])]
    assert lowest[2] == pytest.approx(elma_body.FOOT_POINT[2], abs=1e-6)
    assert lowest[0] == pytest.approx(elma_body.FOOT_POINT[0], abs=1e-6)
    assert mesh.bounds[1][0] == pytest.approx(
        elma_body.UPPER_LENGTH + elma_body.FOOT_RADIUS, abs=1e-3
    )


@pytest.mark.parametrize("side", ["l", "r"])
def test_a_mounted_leg_hangs_down_in_the_body(side):
    leg = "l2" if side == "l" else "r2"
    placed = meshes.mounted_leg(side).copy()
    placed.apply_transform(elma_body.hip_matrix(leg))
    centre = placed.bounds.mean(axis=0)
    assert np.sign(centre[1]) == (1 if side == "l" else -1)  # outward
    assert placed.bounds[0][2] == pytest.approx(elma_body.FOOT_POINT[2], abs=1e-6)  # down
