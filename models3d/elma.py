"""ELMA's body frame and where its six hips sit on it.

The body frame has x forward, y to the left and z up, origin at the body's
centre; every length is in metres.  Leg L1 is front left, R3 rear right.
Each hip frame is turned about z so that its x axis points outward, away
from the body: alpha swings about the hip's z axis, beta lifts about its y.
"""

from __future__ import annotations

import math
from typing import Final

BODY_LENGTH: Final = 0.36
"""Front to rear bracket centres plus the bracket depth."""
BODY_WIDTH: Final = 0.16
BODY_HEIGHT: Final = 0.05
HIP_SPACING: Final = 0.15
"""Distance between neighbouring hips along x."""
HIP_OFFSET_Y: Final = BODY_WIDTH / 2
HIP_HEIGHT: Final = 0.0

LEGS: Final = ("l1", "l2", "l3", "r1", "r2", "r3")


def hip_translation(leg: str) -> tuple[float, float, float]:
    """``(3,) float``: the hip's origin in the body frame."""
    side, index = leg[0], int(leg[1])
    x = HIP_SPACING * (2 - index)  # 1 front, 2 middle, 3 rear
    y = HIP_OFFSET_Y if side == "l" else -HIP_OFFSET_Y
    return (x, y, HIP_HEIGHT)


def hip_yaw(leg: str) -> float:
    """Radians about z from the body's x axis to the hip's (outward) x axis."""
    return math.pi / 2 if leg[0] == "l" else -math.pi / 2


def hip_quaternion(leg: str) -> tuple[float, float, float, float]:
    """``(4,) float`` unit quaternion (w, x, y, z) of the hip frame in the body frame."""
    half = hip_yaw(leg) / 2
    return (math.cos(half), 0.0, 0.0, math.sin(half))
