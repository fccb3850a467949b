"""ELMA's localisation meshes, built from primitives: the chassis and one leg.

Each is one watertight solid: the primitives are united with manifold3d, so
the mesh has no internal faces and a volume.  Dimensions are the named
constants of :mod:`models3d.elma`; vertices are in metres.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import trimesh

from models3d import elma

SECTIONS = 32
"""Segments around a cylinder or sphere: smooth enough to look round, small on the wire."""


def _box(
    extents: tuple[float, float, float], centre: tuple[float, float, float]
) -> trimesh.Trimesh:
    box: trimesh.Trimesh = trimesh.creation.box(extents=extents)
    box.apply_translation(centre)
    return box


def _union(parts: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    solid: trimesh.Trimesh = trimesh.boolean.union(parts, engine="manifold")
    if not solid.is_volume:  # manifold3d unites solids into a solid: this is a bug here
        raise AssertionError("the union of the parts is not a closed volume")
    return solid


@cache
def chassis() -> trimesh.Trimesh:
    """The head node's model in the body frame: head, body and the eight leg brackets."""
    parts = [
        _box((elma.BODY_LENGTH, elma.BODY_WIDTH, elma.BODY_HEIGHT), (0.0, 0.0, 0.0)),
        _box(
            (elma.HEAD_LENGTH, elma.HEAD_WIDTH, elma.HEAD_HEIGHT),
            (elma.BODY_LENGTH / 2 + elma.HEAD_GAP + elma.HEAD_LENGTH / 2, 0.0, 0.0),
        ),
        # a neck joins head and body, so the chassis is one solid
        _box(
            (2 * elma.HEAD_GAP + 0.01, elma.HEAD_WIDTH / 2, elma.HEAD_HEIGHT / 2),
            (elma.BODY_LENGTH / 2 + elma.HEAD_GAP / 2, 0.0, 0.0),
        ),
    ]
    for x, y, z in elma.bracket_positions():
        # each bracket reaches out from inside the body's side, so it is fused to it
        overlap = 0.005
        parts.append(
            _box(
                (elma.BRACKET_LENGTH, elma.BRACKET_REACH + overlap, elma.BRACKET_HEIGHT),
                (x, y - np.sign(y) * overlap / 2, z),
            )
        )
    return _union(parts)


@cache
def leg() -> trimesh.Trimesh:
    """One leg in the side-free leg frame (x outward, z up): hip, upper and lower segment, foot.

    The hip turns about the frame's z axis (alpha) and y axis (beta) at the
    origin; the foot's lowest point is :data:`models3d.elma.FOOT_POINT`.
    """
    hip = trimesh.creation.cylinder(
        radius=elma.HIP_RADIUS, height=elma.HIP_HEIGHT_SIZE, sections=SECTIONS
    )
    upper = _box(
        (elma.UPPER_LENGTH, elma.UPPER_SECTION, elma.UPPER_SECTION),
        (elma.UPPER_LENGTH / 2, 0.0, 0.0),
    )
    lower = _box(
        (elma.LOWER_SECTION, elma.LOWER_SECTION, elma.LOWER_LENGTH + elma.UPPER_SECTION / 2),
        (elma.UPPER_LENGTH, 0.0, -(elma.LOWER_LENGTH - elma.UPPER_SECTION / 2) / 2),
    )
    foot = trimesh.creation.icosphere(subdivisions=2, radius=elma.FOOT_RADIUS)
    foot.apply_translation((elma.UPPER_LENGTH, 0.0, -elma.LOWER_LENGTH))
    return _union([hip, upper, lower, foot])


@cache
def mounted_leg(side: elma.Side) -> trimesh.Trimesh:
    """The leg placed in a hip frame of ``side`` (see :func:`models3d.elma.mount`)."""
    placed = leg().copy()
    placed.apply_transform(elma.mount(side))
    return placed
