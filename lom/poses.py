"""Recorded poses: a robot's joint angles over (simulated) time, the input of animations.

A log is a sequence of samples, one per node and instant: ``t`` in seconds of
the recording's own clock (the simulation's fixed-step clock, never wall
time), the node, and the angles in degrees of the joints that moved.  As a
file it is JSON Lines, one sample per line.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Annotated

from pydantic import Field, ValidationError

from lom.errors import Invalid, from_validation
from lom.types import Model, NodeId, Slug

MAX_SAMPLES = 100_000
"""Per request or file: an hour of six legs at 25 Hz is 540,000, so record in parts."""


class PoseSample(Model):
    t: Annotated[float, Field(ge=0, allow_inf_nan=False, description="Seconds")]
    node: NodeId
    joints: Annotated[
        dict[Slug, Annotated[float, Field(ge=-360, le=360, allow_inf_nan=False)]],
        Field(max_length=8, description="Angles in degrees"),
    ]


class PoseRecording(Model):
    samples: Annotated[list[PoseSample], Field(min_length=1, max_length=MAX_SAMPLES)]


def read_lines(lines: Iterable[str]) -> Iterator[PoseSample]:
    """Samples from JSON Lines; a bad line is an :class:`Invalid` naming its number."""
    count = 0
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        count += 1
        if count > MAX_SAMPLES:
            raise Invalid(f"a log holds at most {MAX_SAMPLES} samples", loc=("line", number))
        try:
            yield PoseSample.model_validate_json(line)
        except ValidationError as exc:
            raise from_validation(exc, ("line", number)) from exc
