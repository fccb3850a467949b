"""Poses of jointed nodes: a chain of revolute joints after the node's fixed frame.

A node whose localisation model declares joints (an ELMA leg: alpha about z,
then beta about y) is posed by ``T = T_parent_node @ R_1(q_1) @ R_2(q_2) ...``.
Angles are in degrees at this module's edge, as network variables carry
them (SNVT_angle_deg), and in radians inside.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from lom.errors import Invalid
from lom.localisation import Joint, Pose

UNIT_TOL = 1e-9
"""How far from 1 the norm of a quaternion this module returns may be."""


def rotation(axis: str, angle_deg: float) -> NDArray[np.float64]:
    """``(4, 4) float``: a turn of ``angle_deg`` about the x, y or z axis."""
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    m = np.eye(4)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m


def pose_matrix(pose: Pose) -> NDArray[np.float64]:
    """``(4, 4) float``: the pose's frame in its parent's."""
    q = pose.rotation
    m = np.eye(4)
    m[:3, :3] = quaternion_matrix((q.w, q.x, q.y, q.z))
    m[:3, 3] = pose.translation
    return m


def quaternion_matrix(q: Sequence[float]) -> NDArray[np.float64]:
    """``(3, 3) float`` rotation of the unit quaternion ``(w, x, y, z)``."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_quaternion(m: NDArray[np.float64]) -> tuple[float, float, float, float]:
    """``(4,) float`` unit quaternion ``(w, x, y, z)`` of the rotation in ``m[:3, :3]``.

    Shepperd's method: the largest of the four candidates is divided by, so
    no branch loses precision near half turns.
    """
    r = m[:3, :3]
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    if trace > 0:
        s = math.sqrt(trace + 1.0) * 2
        q = (s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s)
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        q = ((r[2, 1] - r[1, 2]) / s, s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s)
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        q = ((r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s)
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        q = ((r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4)
    norm = math.sqrt(sum(c * c for c in q))
    w, x, y, z = (float(c / norm) for c in q)
    return (w, x, y, z) if w >= 0 else (-w, -x, -y, -z)


def check_angles(joints: Sequence[Joint], angles: Mapping[str, float]) -> dict[str, float]:
    """The angle of every joint (its neutral where not given), each within its limits.

    Raises :class:`Invalid` naming the joint for a value beyond its limits, and
    for an angle given to a joint the node does not have.
    """
    names = {j.name for j in joints}
    for name in angles:
        if name not in names:
            raise Invalid(f"the node has no joint {name!r}", loc=(name,))
    out = {}
    for joint in joints:
        value = angles.get(joint.name, joint.neutral_deg)
        if not (math.isfinite(value) and joint.min_deg <= value <= joint.max_deg):
            raise Invalid(
                f"{joint.name} = {value:g}° is beyond the joint's limits "
                f"[{joint.min_deg:g}°, {joint.max_deg:g}°]",
                loc=(joint.name,),
                extra={"min_deg": joint.min_deg, "max_deg": joint.max_deg},
            )
        out[joint.name] = value
    return out


def joint_matrix(joints: Sequence[Joint], angles: Mapping[str, float]) -> NDArray[np.float64]:
    """``(4, 4) float``: the joints' turns, in order, after the node's fixed frame."""
    m = np.eye(4)
    for joint in joints:
        m = m @ rotation(joint.axis, angles[joint.name])
    return m
