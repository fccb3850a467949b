"""Route answers: the least-difficulty way between two nodes, leg by leg and in words."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated, Final

from pydantic import Field

from lom.routing.steps import Leg, Place, spoken
from lom.types import Model

MAX_K: Final = 10
"""Most alternative routes one request may ask for (Yen's cost grows with k)."""
MAX_HOPS: Final = 10_000


class RouteLeg(Model):
    start: Annotated[str, Field(description="Node the leg starts at")]
    end: Annotated[str, Field(description="Node the leg ends at")]
    kind: str
    difficulty: float
    step_free: bool
    label: str | None = None
    declared_by: Annotated[str, Field(description="Node whose adjacency model holds the edge")]


class Route(Model):
    nodes: list[str]
    cost: Annotated[float, Field(description="Sum of the legs' difficulties")]
    hops: int
    next_hop: Annotated[str | None, Field(description="First node after the start")] = None
    steps: Annotated[list[str], Field(description="Plain sentences, fit to be spoken")]
    legs: list[RouteLeg]


def walk(places: Sequence[Place], legs: Sequence[RouteLeg], backwards: Sequence[bool]) -> Route:
    """The route through ``places`` (both ends included) by ``legs``, with its spoken steps.

    ``backwards`` says, per leg, that it walks a two-way edge against the way
    it was declared.  The cost is summed in walking order, as a search adds it.
    """
    cost = 0.0
    for leg in legs:
        cost += leg.difficulty
    walked = [
        Leg(places[i], places[i + 1], leg.kind, leg.label, reversed=back)
        for i, (leg, back) in enumerate(zip(legs, backwards, strict=True))
    ]
    nodes = [p.id for p in places]
    return Route(
        nodes=nodes,
        cost=cost,
        hops=len(legs),
        next_hop=nodes[1] if len(nodes) > 1 else None,
        steps=spoken(walked) if walked else [f"You are at {places[0].name}."],
        legs=list(legs),
    )


class RouteAnswer(Route):
    """The best route; with ``k`` > 1, ``alternatives`` holds the next best, in order."""

    alternatives: Annotated[
        list[Route], Field(description="With k > 1: the 2nd to k-th best loopless routes")
    ] = Field(default_factory=list)
    adjacency_revision: Annotated[int, Field(description="Adjacency revision searched")]


class RouteGraphPublic(Model):
    revision: Annotated[int, Field(description="Adjacency revision the graph holds")]
    nodes: int
    arcs: int
    landmarks: Annotated[int, Field(description="Landmarks in use (fewer while computing)")]
    landmarks_wanted: int
    stale_landmarks: int
    bytes: Annotated[int, Field(description="Memory held by the graph's arrays")]
