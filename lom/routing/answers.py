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
LIMITED: Final = (
    "True when the caller's token is limited to some nodes (by id prefix or site): only the "
    "nodes it reaches counted, as if no other existed"
)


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
    limited_to_reach: Annotated[
        bool,
        Field(
            description="True when the caller's token is limited to some nodes (by id prefix "
            "or site): the search used only the nodes it reaches, as if no other existed, so "
            "a route through any other is not found"
        ),
    ] = False


class RouteGraphPublic(Model):
    """The graph the searches use; for a limited token, only the part it reaches."""

    revision: Annotated[int, Field(description="Adjacency revision the graph holds")]
    nodes: Annotated[int, Field(description="Nodes (a limited token's: those it reaches)")]
    arcs: Annotated[
        int, Field(description="Arcs (a limited token's: those with both ends within reach)")
    ]
    landmarks: Annotated[
        int | None,
        Field(description="Landmarks in use (fewer while computing); null for a limited token"),
    ]
    landmarks_wanted: Annotated[int | None, Field(description="Null for a limited token")]
    stale_landmarks: Annotated[int | None, Field(description="Null for a limited token")]
    bytes: Annotated[
        int | None,
        Field(description="Memory held by the graph's arrays; null for a limited token"),
    ]
    limited_to_reach: Annotated[bool, Field(description=LIMITED)] = False
