"""Simulation runs over the API: what creates one, what controls it, what it reports.

Schema family: ``SimCreate`` is the body of ``POST /sims``; ``SimStart`` and
``SimStep`` control a run; ``LesionSet`` overrides a leg's ground contact;
``SimPublic`` is what every call returns.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from pydantic import BeforeValidator, Field

from lom.types import Model, NodeId, Slug

Controller = Literal["cpg-positioning", "cpg-sequencing", "cpg-heartbeat", "afsm", "learning"]
GaitName = Literal["tripod", "pair", "single"]
ProfileName = Literal["elma", "genghis"]
RunState = Literal["created", "running", "paused", "stopped", "failed"]
LegName = Literal["l1", "l2", "l3", "r1", "r2", "r3"]

MAX_STEP_TICKS = 360_000
"""An hour of simulated time at the default 10 ms tick, in one call."""
MAX_SPEED = 1000.0


RUN_PREFIX = "sim-"
"""A run's id is this and its row's number: ``sim-12``."""


def run_id(n: int) -> str:
    """The id of run number ``n``."""
    return f"{RUN_PREFIX}{n}"


def run_number(run_id: str) -> int | None:
    """The number in a run id (``sim-12``: 12); None for anything else."""
    digits = run_id.removeprefix(RUN_PREFIX)
    if digits == run_id or not (digits.isascii() and digits.isdigit()) or len(digits) >= 10:
        return None
    return int(digits)


class SimCreate(Model):
    robot: Annotated[Slug, Field(description="The robot's site: its nodes are the run's")] = "elma"
    controller: Controller = "afsm"
    gait: GaitName = "tripod"
    profile: Annotated[
        ProfileName, Field(description="elma: the chapter's measured timing; genghis: Brooks'")
    ] = "elma"
    seed: Annotated[int, Field(ge=0, le=2**63 - 1)] = 0
    tick_s: Annotated[float, Field(ge=0.001, le=0.04, allow_inf_nan=False)] = 0.01
    packet_bits: Annotated[
        int,
        Field(
            ge=16,
            le=4096,
            description="On-wire size of every packet, acknowledgements included; 143 fits "
            "both of the chapter's centralised-controller measurements",
        ),
    ] = 143


def _speed(value: object) -> float | str:
    """One field, one error: a union would report each branch under its own name."""
    if value == "max":
        return "max"
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f'a real-time factor (0 to {MAX_SPEED:g}] or "max"')
    if not 0 < value <= MAX_SPEED:
        raise ValueError(f"a real-time factor is above 0 and at most {MAX_SPEED:g}")
    return float(value)


class SimStart(Model):
    speed: Annotated[
        float | Literal["max"],
        BeforeValidator(_speed),
        Field(description="Simulated seconds per wall second, or max: as fast as it goes"),
    ] = 1.0

    def factor(self) -> float | None:
        return None if self.speed == "max" else self.speed


class SimStep(Model):
    ticks: Annotated[int, Field(ge=1, le=MAX_STEP_TICKS)]


class LesionSet(Model):
    contact: Annotated[
        Literal["model", "on", "off"],
        Field(description="model: the ground-contact model decides; on/off: forced"),
    ]


class LegPublic(Model):
    node: NodeId
    leg: LegName
    alpha: float
    beta: float
    contact: bool
    state: int
    foot: Annotated[list[float], Field(description="(3,) metres, body frame")]


class BandwidthPublic(Model):
    window_s: float
    packets_per_s: float
    utilisation_pct: float
    peak_pct: float


class SimPublic(Model):
    id: str
    robot: str
    controller: Controller
    gait: GaitName
    profile: ProfileName
    seed: int
    tick_s: float
    packet_bits: int
    state: RunState
    speed: float | Literal["max"]
    sim_time_s: float
    ticks: int
    log_offset_s: Annotated[
        float, Field(description="Where t = 0 of this run falls in the robot's pose log")
    ]
    nodes: Annotated[
        list[str], Field(description="The run's nodes: its stream carries their values")
    ] = []
    legs: list[LegPublic]
    bandwidth: BandwidthPublic
    created_at: datetime
    error: str | None = None
