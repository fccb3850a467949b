"""The chapter's experiments as a resource: what a request asks for and what it gets back."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field

from lom.types import Model, Slug

ExperimentName = Literal["gait", "bandwidth", "learning"]


class ExperimentQuery(Model):
    robot: Annotated[Slug, Field(description="gait, bandwidth: the robot's site")] = "elma"
    seconds: Annotated[
        float, Field(ge=10, le=300, description="Simulated seconds a run (single step: 3x)")
    ] = 60.0
    seeds: Annotated[int, Field(ge=1, le=50, description="learning: seeds")] = 20
    steps: Annotated[int, Field(ge=50, le=2000, description="learning: steps a seed")] = 1000


class ExperimentPublic(Model):
    name: ExperimentName
    parameters: dict[str, Any]
    result: Annotated[
        dict[str, Any], Field(description="Each measured value next to the chapter's (`chapter_*`)")
    ]
    series: Annotated[dict[str, Any], Field(description="What the plots draw")]
    took_s: Annotated[float, Field(description="Wall seconds the run took (cached after)")]
