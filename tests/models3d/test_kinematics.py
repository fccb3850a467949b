"""Leg poses: the formula, its senses on both sides, joint limits, quaternions."""

import itertools
import math

import numpy as np
import pytest

from lom.errors import Invalid
from lom.localisation import Joint
from models3d import elma_body, kinematics

ALPHA = Joint(name="alpha", axis="z", min_deg=-35, max_deg=35, variable="nvoAlphaPos")
BETA = Joint(name="beta", axis="y", min_deg=-40, max_deg=40)


@pytest.mark.parametrize("leg", elma_body.LEGS)
def test_positive_alpha_swings_forward_and_positive_beta_lifts(leg):
    rest = elma_body.foot_position(leg, 0, 0)
    assert elma_body.foot_position(leg, 20, 0)[0] > rest[0]
    assert elma_body.foot_position(leg, -20, 0)[0] < rest[0]
    assert elma_body.foot_position(leg, 0, 20)[2] > rest[2]
    assert elma_body.foot_position(leg, 0, -20)[2] < rest[2]
    assert math.copysign(1, rest[1]) == (1 if leg[0] == "l" else -1)


@pytest.mark.parametrize("leg", elma_body.LEGS)
def test_the_foot_circles_the_hip_at_its_reach(leg):
    hip = np.array(elma_body.hip_translation(leg))
    reach = math.hypot(elma_body.FOOT_POINT[0], elma_body.FOOT_POINT[2])
    for alpha, beta in itertools.product((-35, 0, 17.5, 35), (-40, 0, 40)):
        foot = elma_body.foot_position(leg, alpha, beta)
        assert np.linalg.norm(foot - hip) == pytest.approx(reach, abs=1e-9)


def test_the_formula_is_hip_then_alpha_then_beta():
    for leg in elma_body.LEGS:
        expected = (
            elma_body.hip_matrix(leg)
            @ kinematics.rotation("z", 12.0)
            @ kinematics.rotation("y", -7.0)
        )
        assert np.allclose(elma_body.leg_transform(leg, 12.0, -7.0), expected, atol=1e-12)
        assert np.allclose(
            kinematics.joint_matrix([ALPHA, BETA], {"alpha": 12.0, "beta": -7.0}),
            kinematics.rotation("z", 12.0) @ kinematics.rotation("y", -7.0),
        )


@pytest.mark.parametrize("angles", list(itertools.product(range(-180, 181, 30), repeat=2)))
def test_quaternions_round_trip_and_are_unit(angles):
    m = kinematics.rotation("z", angles[0]) @ kinematics.rotation("x", angles[1])
    q = kinematics.matrix_quaternion(m)
    assert math.fsum(c * c for c in q) == pytest.approx(1.0, abs=kinematics.UNIT_TOL)
    assert np.allclose(kinematics.quaternion_matrix(q), m[:3, :3], atol=1e-12)


def test_limits_are_checked_and_named():
    assert kinematics.check_angles([ALPHA, BETA], {"alpha": 35}) == {"alpha": 35, "beta": 0.0}
    with pytest.raises(Invalid) as beyond:
        kinematics.check_angles([ALPHA, BETA], {"alpha": 10, "beta": 40.5})
    assert beyond.value.issues[0].loc == ("beta",)
    assert beyond.value.extra == {"min_deg": -40, "max_deg": 40}
    with pytest.raises(Invalid) as unknown:
        kinematics.check_angles([ALPHA], {"gamma": 1})
    assert unknown.value.issues[0].loc == ("gamma",)
    with pytest.raises(Invalid):
        kinematics.check_angles([ALPHA], {"alpha": math.nan})


def test_a_joint_keeps_its_neutral_within_its_limits():
    with pytest.raises(ValueError, match="neutral"):
        Joint(name="alpha", axis="z", min_deg=0, max_deg=10, neutral_deg=20)
