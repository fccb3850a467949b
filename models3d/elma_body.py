"""ELMA's body frame, where its six hips sit on it, and the dimensions of its parts.

The body frame has x forward, y to the left and z up, origin at the body's
centre; every length is in metres.  Leg L1 is front left, R3 rear right.

Each hip frame is placed so that one formula poses every leg the same way,
``T = T_body_hip @ Rz(alpha) @ Ry(beta)``, with alpha > 0 swinging the foot
forward and beta > 0 lifting it, on both sides:

* left hips: x outward, y forward, z down; the leg lies along +x and hangs
  towards +z;
* right hips: x inward, y backward, z up; the leg lies along -x and hangs
  towards -z.

(With x outward and z up on both sides, a positive turn about z swings a
left foot back and a right one forward, and a positive turn about y lowers
the foot: the two sides cannot share a sense otherwise.)  The leg's mesh is
built once in a side-free *leg frame* (x outward, z up) and placed in its hip
frame by :func:`mount`.
"""

from __future__ import annotations

import math
from typing import Final, Literal

import numpy as np
from numpy.typing import NDArray

from models3d.kinematics import quaternion_matrix, rotation

Side = Literal["l", "r"]

HIP_SPACING: Final = 0.15
"""Distance between neighbouring hips along x."""
BRACKETS_PER_SIDE: Final = 4
"""Eight brackets carry the six legs: each hip hangs between two neighbours."""
BRACKET_LENGTH: Final = 0.012
"""Along x."""
BRACKET_REACH: Final = 0.045
"""Outward from the body's side."""
BRACKET_HEIGHT: Final = 0.03

BODY_LENGTH: Final = HIP_SPACING * (BRACKETS_PER_SIDE - 1) + BRACKET_LENGTH
"""Along x, front bracket to rear bracket, bracket depth included."""
BODY_WIDTH: Final = 0.16
BODY_HEIGHT: Final = 0.05
HEAD_LENGTH: Final = 0.08
HEAD_WIDTH: Final = 0.10
HEAD_HEIGHT: Final = 0.06
HEAD_GAP: Final = 0.005
"""Between the body's front face and the head: the two solids do not touch."""

HIP_OFFSET_Y: Final = BODY_WIDTH / 2 + 0.025
"""Hips sit outside the body, between their brackets."""
HIP_HEIGHT: Final = 0.0

HIP_RADIUS: Final = 0.018
HIP_HEIGHT_SIZE: Final = 0.04
UPPER_LENGTH: Final = 0.10
"""Hip axis to the knee, along the leg frame's x."""
UPPER_SECTION: Final = 0.02
LOWER_LENGTH: Final = 0.12
"""Knee to the foot's centre, straight down the leg frame's -z."""
LOWER_SECTION: Final = 0.018
FOOT_RADIUS: Final = 0.014

FOOT_POINT: Final = (UPPER_LENGTH, 0.0, -(LOWER_LENGTH + FOOT_RADIUS))
"""``(3,) float``: the foot's lowest point at beta = 0, in the leg frame."""

LEGS: Final = ("l1", "l2", "l3", "r1", "r2", "r3")


def side(leg: str) -> Side:
    return "l" if leg[0] == "l" else "r"


def hip_translation(leg: str) -> tuple[float, float, float]:
    """``(3,) float``: the hip's origin in the body frame."""
    index = int(leg[1])
    x = HIP_SPACING * (2 - index)  # 1 front, 2 middle, 3 rear
    y = HIP_OFFSET_Y if side(leg) == "l" else -HIP_OFFSET_Y
    return (x, y, HIP_HEIGHT)


def hip_quaternion(leg: str) -> tuple[float, float, float, float]:
    """``(4,) float`` unit quaternion (w, x, y, z) of the hip frame in the body frame."""
    if side(leg) == "l":
        # half a turn about (1, 1, 0): x -> +y (out), y -> +x (forward), z -> -z (down)
        h = math.sqrt(0.5)
        return (0.0, h, h, 0.0)
    # a quarter turn about z: x -> +y (in), y -> -x (back), z -> +z (up)
    h = math.sqrt(0.5)
    return (h, 0.0, 0.0, h)


def mount(leg_side: Side) -> NDArray[np.float64]:
    """``(4, 4) float``: the leg frame (x outward, z up) in the hip frame of ``leg_side``."""
    m = np.eye(4)
    if leg_side == "l":
        m[1, 1] = m[2, 2] = -1.0  # half a turn about x: out stays +x, up becomes -z
    else:
        m[0, 0] = m[1, 1] = -1.0  # half a turn about z: out becomes -x, up stays +z
    return m


def bracket_positions() -> list[tuple[float, float, float]]:
    """``(8, 3) float``: bracket centres in the body frame, four a side around the hips."""
    out = []
    for y_sign in (1.0, -1.0):
        for k in range(BRACKETS_PER_SIDE):
            x = HIP_SPACING * (k - (BRACKETS_PER_SIDE - 1) / 2)
            y = y_sign * (BODY_WIDTH / 2 + BRACKET_REACH / 2)
            out.append((x, y, HIP_HEIGHT))
    return out


def hip_matrix(leg: str) -> NDArray[np.float64]:
    """``(4, 4) float``: T_body_hip, the hip frame in the body frame."""
    m = np.eye(4)
    m[:3, :3] = quaternion_matrix(hip_quaternion(leg))
    m[:3, 3] = hip_translation(leg)
    return m


def leg_transform(leg: str, alpha_deg: float, beta_deg: float) -> NDArray[np.float64]:
    """``(4, 4) float``: ``T_body_hip @ Rz(alpha) @ Ry(beta)``, the posed hip frame."""
    return hip_matrix(leg) @ rotation("z", alpha_deg) @ rotation("y", beta_deg)


def foot_position(leg: str, alpha_deg: float, beta_deg: float) -> NDArray[np.float64]:
    """``(3,) float``: forward kinematics, the foot's lowest point in the body frame."""
    point = np.array([*FOOT_POINT, 1.0])
    foot: NDArray[np.float64] = (
        leg_transform(leg, alpha_deg, beta_deg) @ mount(side(leg)) @ point
    )[:3]
    return foot
