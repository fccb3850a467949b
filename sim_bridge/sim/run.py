"""One simulated run of ELMA: configuration, the nodes built from their models, and the record.

A run is made of its :class:`RunConfig`, the nodes' control object models
(their network variables and connections) and performance-model blocks (what
each node does), and one seeded random generator.  Each tick steps the brain,
then the legs in id order, then delivers the tick's updates.  The record keeps
every change of a leg's angles and ground contact, for the gait measurements
(the server's runs go without: they persist a pose log instead).
"""

from __future__ import annotations

import random
from array import array
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from lom.control import ControlModel
from lom.errors import Invalid
from lom.performance import PerformanceBlock
from sim_bridge.sim import cpg
from sim_bridge.sim.blocks import GroundContact
from sim_bridge.sim.brain import Brain
from sim_bridge.sim.clock import DEFAULT_TICK_S, Clock
from sim_bridge.sim.fieldbus import Bus, Channel
from sim_bridge.sim.gaits import Gait, gait
from sim_bridge.sim.legs import Leg, LegParameters, check_blocks, learning_rates
from sim_bridge.sim.profiles import Profile, profile

CONTROLLERS: Final = ("cpg-positioning", "cpg-sequencing", "cpg-heartbeat", "afsm", "learning")
LEG_CODES: Final = ("l1", "l2", "l3", "r1", "r2", "r3")
MIN_TICK_S, MAX_TICK_S = 0.001, 0.04
"""A tick must resolve the 40 ms balance period; below 1 ms a run only gets slower."""
DEFAULT_INHIBIT_S: Final = 2.0
CPG_ENTRIES_PER_GROUP: Final = 10
"""Evenly spaced table entries a group (plus the set-down): a burst of new positions each."""


@dataclass(frozen=True, slots=True)
class RunConfig:
    controller: str = "afsm"
    gait: str = "tripod"
    profile: str = "elma"
    seed: int = 0
    tick_s: float = DEFAULT_TICK_S
    channel: Channel = field(default_factory=Channel)

    def check(self) -> tuple[Gait, Profile]:
        if self.controller not in CONTROLLERS:
            raise Invalid(
                f"unknown controller {self.controller!r}; one of {', '.join(CONTROLLERS)}",
                loc=("controller",),
            )
        if self.controller == "learning" and self.gait != "tripod":
            raise Invalid(
                "the learning controller walks a tripod: its two workspaces swap each half step",
                loc=("gait",),
            )
        if not MIN_TICK_S <= self.tick_s <= MAX_TICK_S:
            raise Invalid(
                f"a tick is {MIN_TICK_S} to {MAX_TICK_S} s, not {self.tick_s}", loc=("tick_s",)
            )
        return gait(self.gait), profile(self.profile)


@dataclass(frozen=True, slots=True)
class NodeSpec:
    """A node as the simulation needs it: which leg (None for the brain), its models."""

    id: str
    leg: str | None
    control: ControlModel
    blocks: Sequence[PerformanceBlock]


class Record:
    """Each leg's alpha, beta (degrees) and ground contact whenever one of them changes.

    ``data`` holds five numbers a change: tick, leg index, alpha, beta, contact (1 or
    0); tick 0 holds every leg's starting state, and :mod:`sim_bridge.sim.metrics` fills
    the ticks in between.  Only changes are kept: a robot at rest costs nothing, and a
    leg skipped as quiet has nothing to add.
    """

    FIELDS = 5

    def __init__(self, legs: Sequence[Leg]) -> None:
        self.data = array("d")
        self.last = [(leg.alpha.position, leg.beta.position, leg.contact) for leg in legs]
        for k, (alpha, beta, contact) in enumerate(self.last):
            self.data.extend((0, k, alpha, beta, 1.0 if contact else 0.0))

    def columns(self) -> NDArray[np.float64]:
        """``(changes, 5) float``: the record as rows."""
        return np.frombuffer(self.data, dtype=np.float64).reshape(-1, self.FIELDS)

    def to_state(self) -> dict[str, Any]:
        return {"data": self.data.tolist(), "last": [list(entry) for entry in self.last]}

    def from_state(self, state: Mapping[str, Any]) -> None:
        self.data = array("d", state["data"])
        self.last = [(float(a), float(b), bool(c)) for a, b, c in state["last"]]


class Simulation:
    def __init__(
        self,
        config: RunConfig,
        nodes: Sequence[NodeSpec],
        rng: random.Random | None = None,
        *,
        skip_quiet: bool = True,
        record: bool = True,
    ) -> None:
        self.config = config
        self.nodes = tuple(nodes)  # what a saved state rebuilds the run from
        # a leg at rest whose inputs did not change is not stepped: its step would change
        # nothing (tested: the record and the packet log come out the same either way)
        self.skip_quiet = skip_quiet
        self.gait, self.profile = config.check()
        self.rng = rng or random.Random(config.seed)
        self.clock = Clock(config.tick_s)
        legs = {n.leg: n for n in nodes if n.leg is not None}
        brains = [n for n in nodes if n.leg is None]
        if set(legs) != set(LEG_CODES) or len(brains) != 1:
            raise Invalid("a run needs one brain and the six legs L1 to R3", loc=("robot",))
        self.bus = Bus({n.id: n.control for n in nodes}, self.clock, config.channel)
        self.legs: list[Leg] = []
        parameters = {}
        for code in LEG_CODES:
            spec = legs[code]
            check_blocks(spec.id, spec.blocks, config.controller)
            parameters[code] = LegParameters.of(spec.id, spec.blocks, self.profile)
        # from lifted to touching down: what the walk machine and the tables allow a set-down
        slowest = min(p.slew_beta for p in parameters.values())
        touch = min(GroundContact(code, 0.0).threshold_deg for code in LEG_CODES)
        lower_s = (self.profile.lift_deg - touch) / slowest
        # the set-down goes out in time for the foot to be down (a tick to deliver it)
        schedule = cpg.Schedule.of(
            self._group_s(lower_s), CPG_ENTRIES_PER_GROUP, lower_s + 2 * config.tick_s
        )
        p = self.profile
        tables = {
            code: cpg.leg_table(
                self.gait, code, schedule, p.advance_deg, p.lift_deg, p.command_resolution_deg
            )
            for code in LEG_CODES
        }
        shared = cpg.shared_table(
            self.gait, schedule, p.advance_deg, p.lift_deg, p.command_resolution_deg
        )
        per_group = len(schedule.offsets)
        for code in LEG_CODES:
            spec = legs[code]
            own = config.controller in ("cpg-sequencing", "cpg-heartbeat")
            shift = (-self.gait.phase(code) * per_group) % len(shared)
            self.legs.append(
                Leg(
                    spec.id,
                    code,
                    self.bus,
                    self.clock,
                    self.profile,
                    parameters[code],
                    config.controller,
                    shared if own else None,
                    shift,
                    self.gait.phase(code),
                    learning_rates(spec.id, spec.blocks),
                    self.rng,
                )
            )
        self.brain = Brain(
            brains[0].id,
            self.bus,
            self.clock,
            self.profile,
            self.gait,
            config.controller,
            {code: legs[code].id for code in LEG_CODES},
            lower_s,
            schedule.times(len(self.gait.groups)),
            len(self.gait.groups) * schedule.group_s,
            tables,
            inhibit_s=_inhibit_s(brains[0]),
        )
        self.record = Record(self.legs) if record else None

    def to_state(self) -> dict[str, Any]:
        """Everything a run changes as it steps, as plain data: the clock, the generator, the
        bus, the brain, the legs and the record.  What the constructor derives from the
        config and the nodes is not in it: :meth:`from_state` goes on a run built from them."""
        version, internal, gauss = self.rng.getstate()
        return {
            "tick": self.clock.tick,
            "rng": [version, list(internal), gauss],
            "bus": self.bus.to_state(),
            "brain": self.brain.to_state(),
            "legs": [leg.to_state() for leg in self.legs],
            "record": self.record.to_state() if self.record is not None else None,
        }

    def from_state(self, state: Mapping[str, Any]) -> None:
        """Take back what :meth:`to_state` gave, on a run built from the same config and nodes."""
        if len(state["legs"]) != len(self.legs):
            raise ValueError("the saved run has not six legs")
        self.clock.tick = int(state["tick"])
        version, internal, gauss = state["rng"]
        self.rng.setstate((int(version), tuple(int(v) for v in internal), gauss))
        self.bus.from_state(state["bus"])
        self.brain.from_state(state["brain"])
        for leg, saved in zip(self.legs, state["legs"], strict=True):
            leg.from_state(saved)
        if (self.record is None) != (state["record"] is None):
            raise ValueError("the saved run's record does not fit this run")
        if self.record is not None:
            self.record.from_state(state["record"])

    def _group_s(self, lower_s: float) -> float:
        """A group's slot in the pattern generators' tables.

        Under a timer profile it is the trigger period.  Under a sequencer it is what the
        sequencer spends on a group whatever the controller: the scan, one poll per
        supporting leg and setting the group down.
        """
        p = self.profile
        if p.trigger == "timer":
            return p.trigger_period_s[self.gait.name]
        return p.scan_s + self.gait.min_stance * p.poll_s + lower_s

    @property
    def now(self) -> float:
        return self.clock.now

    def step(self, ticks: int = 1) -> None:
        record = self.record
        keep = record is not None
        last = record.last if record is not None else []
        extend = record.data.extend if record is not None else _discard
        bus, clock = self.bus, self.clock
        skip = self.skip_quiet
        legs = list(enumerate(self.legs))
        brain = self.brain
        deliver, brain_step = bus.deliver, brain.step
        for _ in range(ticks):
            clock.tick += 1
            tick = clock.tick
            woken = bus.woken
            if woken:
                bus.woken = set()
                if brain.node in woken:
                    brain.wake = 0  # an input reached it: its machines look at once
            brain_step()
            for k, leg in legs:
                if skip and tick < leg.quiet_until and leg.node not in woken:
                    continue  # at rest, inputs unchanged: the step would change nothing
                leg.step()
                if keep:
                    now = (leg.alpha.position, leg.beta.position, leg.contact)
                    if now != last[k]:
                        last[k] = now
                        extend((tick, k, now[0], now[1], 1.0 if now[2] else 0.0))
            deliver()

    def run_for(self, seconds: float) -> None:
        self.step(round(seconds / self.clock.dt))

    def step_times(self) -> list[float]:
        """Under the learning controller: the seconds each whole step (two half steps) took."""
        ends = self.brain.half_step_ticks
        dt = self.clock.dt
        starts = [self.brain.first_count_tick, *ends]
        halves = [(b - a) * dt for a, b in zip(starts, ends, strict=False)]
        return [halves[k] + halves[k + 1] for k in range(0, len(halves) - 1, 2)]


def _discard(_: Iterable[float]) -> None:
    """A run without a record."""


def _inhibit_s(brain: NodeSpec) -> float:
    """The walk machine's inhibition time constant, as the brain's performance model gives it."""
    walk = next((b for b in brain.blocks if b.kind == "walk-machine"), None)
    value = walk.parameters.get("inhibit_s", DEFAULT_INHIBIT_S) if walk is not None else None
    if value is None:
        return DEFAULT_INHIBIT_S
    if not isinstance(value, int | float) or isinstance(value, bool) or not 0 < value <= 600:
        raise Invalid(
            f"{brain.id}'s walk-machine inhibit_s must be 0 to 600 s", loc=(brain.id, "performance")
        )
    return float(value)
