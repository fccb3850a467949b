"""Forward kinematics of the feet in plain floats: the simulation poses six legs every tick.

``models3d.elma_body.foot_position`` composes ``(4, 4)`` matrices with numpy, some
20 µs a call; this closed form of the same chain,
``T_body_hip @ Rz(alpha) @ Ry(beta) @ mount @ FOOT_POINT``, costs a few
trigonometric calls and agrees with it to rounding (tested).
"""

from __future__ import annotations

import math

import numpy as np

from models3d import elma_body


class FootKinematics:
    """The foot of one leg in the body frame (metres), from alpha and beta in degrees."""

    __slots__ = ("_q", "_r", "_t")

    def __init__(self, leg: str) -> None:
        hip = elma_body.hip_matrix(leg)
        point = elma_body.mount(elma_body.side(leg)) @ np.array([*elma_body.FOOT_POINT, 1.0])
        self._q = tuple(float(v) for v in point[:3])
        self._r = tuple(tuple(float(v) for v in row) for row in hip[:3, :3])
        self._t = tuple(float(v) for v in hip[:3, 3])

    def __call__(self, alpha_deg: float, beta_deg: float) -> tuple[float, float, float]:
        qx, qy, qz = self._q
        a, b = math.radians(alpha_deg), math.radians(beta_deg)
        cb, sb, ca, sa = math.cos(b), math.sin(b), math.cos(a), math.sin(a)
        x1, z1 = qx * cb + qz * sb, -qx * sb + qz * cb
        x2, y2 = x1 * ca - qy * sa, x1 * sa + qy * ca
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._r
        tx, ty, tz = self._t
        return (
            r00 * x2 + r01 * y2 + r02 * z1 + tx,
            r10 * x2 + r11 * y2 + r12 * z1 + ty,
            r20 * x2 + r21 * y2 + r22 * z1 + tz,
        )
