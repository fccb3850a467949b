"""ELMA's localisation meshes, built from primitives: the chassis and one leg.

Each is one watertight solid: the primitives are united with manifold3d, so
the mesh has no internal faces and a volume.  Dimensions are the named
constants of :mod:`models3d.elma_body`; vertices are in metres.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import trimesh

from models3d import elma_body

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
        _box((elma_body.BODY_LENGTH, elma_body.BODY_WIDTH, elma_body.BODY_HEIGHT), (0.0, 0.0, 0.0)),
        _box(
            (elma_body.HEAD_LENGTH, elma_body.HEAD_WIDTH, elma_body.HEAD_HEIGHT),
            (elma_body.BODY_LENGTH / 2 + elma_body.HEAD_GAP + elma_body.HEAD_LENGTH / 2, 0.0, 0.0),
        ),
        # a neck joins head and body, so the chassis is one solid
        _box(
            (2 * elma_body.HEAD_GAP + 0.01, elma_body.HEAD_WIDTH / 2, elma_body.HEAD_HEIGHT / 2),
            (elma_body.BODY_LENGTH / 2 + elma_body.HEAD_GAP / 2, 0.0, 0.0),
        ),
    ]
    for x, y, z in elma_body.bracket_positions():
        # each bracket reaches out from inside the body's side, so it is fused to it
        overlap = 0.005
        parts.append(
            _box(
                (
                    elma_body.BRACKET_LENGTH,
                    elma_body.BRACKET_REACH + overlap,
                    elma_body.BRACKET_HEIGHT,
                ),
                (x, y - np.sign(y) * overlap / 2, z),
            )
        )
    return _union(parts)


@cache
def leg() -> trimesh.Trimesh:
    """One leg in the side-free leg frame (x outward, z up): hip, upper and lower segment, foot.

    The hip turns about the frame's z axis (alpha) and y axis (beta) at the
    origin; the foot's lowest point is :data:`models3d.elma_body.FOOT_POINT`.
    """
    hip = trimesh.creation.cylinder(
        radius=elma_body.HIP_RADIUS, height=elma_body.HIP_HEIGHT_SIZE, sections=SECTIONS
    )
    upper = _box(
        (elma_body.UPPER_LENGTH, elma_body.UPPER_SECTION, elma_body.UPPER_SECTION),
        (elma_body.UPPER_LENGTH / 2, 0.0, 0.0),
    )
    lower = _box(
        (
            elma_body.LOWER_SECTION,
            elma_body.LOWER_SECTION,
            elma_body.LOWER_LENGTH + elma_body.UPPER_SECTION / 2,
        ),
        (elma_body.UPPER_LENGTH, 0.0, -(elma_body.LOWER_LENGTH - elma_body.UPPER_SECTION / 2) / 2),
    )
    foot = trimesh.creation.icosphere(subdivisions=2, radius=elma_body.FOOT_RADIUS)
    foot.apply_translation((elma_body.UPPER_LENGTH, 0.0, -elma_body.LOWER_LENGTH))
    return _union([hip, upper, lower, foot])


@cache
def mounted_leg(side: elma_body.Side) -> trimesh.Trimesh:
    """The leg placed in a hip frame of ``side`` (see :func:`models3d.elma_body.mount`)."""
    placed = leg().copy()
    placed.apply_transform(elma_body.mount(side))
    return placed
