"""Adjacency model: neighbouring nodes and how hard it is to get there."""

from __future__ import annotations

from typing import Annotated, Final, Literal

from pydantic import Field, model_validator

from lom.types import Label, Model, NodeId, Slug

NOT_STEP_FREE = frozenset({"stairs", "escalator", "ladder"})
"""Edge kinds that can never be step-free."""

EDGE_KINDS = (
    "door",
    "corridor",
    "stairs",
    "lift",
    "ramp",
    "escalator",
    "opening",
    "outdoor",
    "bus",
)
"""Kinds the spoken route steps know; other slugs are accepted as they are."""

Direction = Literal["both", "one_way"]
MAX_DIFFICULTY: Final = 1e9
"""Largest difficulty an edge may have: a route of 10^9 such edges still sums far below
float64's range (1.8e308), so no sum overflows to infinity and reads as "no route"."""


class Edge(Model):
    to: NodeId
    difficulty: Annotated[
        float,
        Field(
            gt=0,
            le=MAX_DIFFICULTY,
            allow_inf_nan=False,
            description="Cost of going there; > 0 and at most 1e9 (so no route's sum overflows)",
        ),
    ]
    kind: Annotated[Slug, Field(examples=list(EDGE_KINDS))] = "corridor"
    step_free: Annotated[
        bool | None, Field(description="No steps on the way; defaults from kind")
    ] = Field(default=None, validate_default=True)
    direction: Direction = "both"
    label: Label | None = None

    @model_validator(mode="after")
    def _step_free_from_kind(self) -> Edge:
        if self.step_free is None:
            self.step_free = self.kind not in NOT_STEP_FREE
        elif self.step_free and self.kind in NOT_STEP_FREE:
            raise ValueError(f"an edge of kind {self.kind!r} cannot be step-free")
        return self


class AdjacencyModel(Model):
    edges: Annotated[list[Edge], Field(max_length=1024)] = Field(default_factory=list)
