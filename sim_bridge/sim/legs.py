"""A leg node: its performance model's blocks, stepped once a tick.

The blocks are the ones the leg's performance model lists, found by kind:
two ``servo-slew`` blocks (alpha and beta), a ``ground-contact`` model, the
``afsm`` machines (leg down, alpha advance, up-leg trigger) and a ``cpg-index``
sequencer.  Which of them drive the servos depends on the run's controller:

* ``cpg-positioning``: the servos follow the brain's commands, nothing else;
* ``cpg-sequencing``: the sequencer indexes the leg's own table with the
  brain's count plus the leg's phase shift;
* ``cpg-heartbeat``: the same table, stepped by the leg's own indexer on each
  heartbeat;
* ``learning``: on each heartbeat the leg's path learner moves the foot one
  tile toward the phase's target, and the servos follow; the brain's count
  says which half step it is, and so which phase (the tripod's groups
  alternate);
* ``afsm``: subsumption.  Leg down lowers a foot that is off the ground.  The
  up-leg trigger suppresses leg down and lifts the leg while the walk
  machine's trigger is on (at most ``up_timeout_s``).  Alpha advance drives a
  lifted leg forward and suppresses the brain's alpha balance, which otherwise
  sets alpha.
"""

from __future__ import annotations

import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from lom.errors import Invalid
from lom.performance import PerformanceBlock
from sim_bridge.sim.blocks import GroundContact, Servo, Suppressor
from sim_bridge.sim.clock import Clock
from sim_bridge.sim.cpg import Table
from sim_bridge.sim.feet import FootKinematics
from sim_bridge.sim.fieldbus import Bus
from sim_bridge.sim.learning import PHASES, TILES, PathLearner, Rates
from sim_bridge.sim.profiles import Profile

STANCE, UP, DOWN = 0, 1, 2
"""nvoLegState: on the ground; lifted by the up-leg trigger; being set down by leg down."""

REQUIRED = {
    "cpg-positioning": {"servo-slew", "ground-contact"},
    "cpg-sequencing": {"servo-slew", "ground-contact", "cpg-index"},
    "cpg-heartbeat": {"servo-slew", "ground-contact", "cpg-index"},
    "afsm": {"servo-slew", "ground-contact", "afsm"},
    "learning": {"servo-slew", "ground-contact", "path-learning"},
}


@dataclass(frozen=True, slots=True)
class LegParameters:
    """What the leg's performance model says of it, with the profile's overrides."""

    slew_alpha: float
    slew_beta: float
    alpha_limit: float
    beta_limit: float

    @classmethod
    def of(cls, node: str, blocks: Sequence[PerformanceBlock], profile: Profile) -> LegParameters:
        servos = {b.name: b.parameters for b in blocks if b.kind == "servo-slew"}
        if set(servos) != {"alphaPos", "betaPos"}:
            raise Invalid(
                f"{node}'s performance model needs servo-slew blocks alphaPos and betaPos, "
                f"not {sorted(servos)}",
                loc=(node, "performance", "blocks"),
            )

        def number(params: dict[str, Any], key: str) -> float:
            value = params.get(key)
            if not isinstance(value, int | float) or isinstance(value, bool) or value <= 0:
                raise Invalid(
                    f"{node}'s servo blocks need a positive {key}", loc=(node, "performance")
                )
            return float(value)

        alpha, beta = servos["alphaPos"], servos["betaPos"]
        override = profile.slew_deg_s
        return cls(
            override or number(alpha, "slew_deg_s"),
            override or number(beta, "slew_deg_s"),
            number(alpha, "limit_deg"),
            number(beta, "limit_deg"),
        )


def check_blocks(node: str, blocks: Sequence[PerformanceBlock], controller: str) -> None:
    kinds = {b.kind for b in blocks}
    missing = REQUIRED[controller] - kinds
    if missing:
        raise Invalid(
            f"{node}'s performance model has no {', '.join(sorted(missing))} block, "
            f"which the {controller} controller needs",
            loc=(node, "performance", "blocks"),
        )


def learning_rates(node: str, blocks: Sequence[PerformanceBlock]) -> Rates:
    found = next((b for b in blocks if b.kind == "path-learning"), None)
    if found is None:
        return Rates()
    values = {}
    for key in ("reward", "penalty", "small_penalty"):
        value = found.parameters.get(key, getattr(Rates(), key))
        if not isinstance(value, int | float) or isinstance(value, bool) or not 0 <= value <= 1:
            raise Invalid(
                f"{node}'s path-learning {key} must be a share of the probability range, 0 to 1",
                loc=(node, "performance", "blocks"),
            )
        values[key] = float(value)
    return Rates(**values)


class Leg:
    """One leg node; ``step`` runs its blocks for the current tick."""

    def __init__(
        self,
        node: str,
        leg: str,
        bus: Bus,
        clock: Clock,
        profile: Profile,
        parameters: LegParameters,
        controller: str,
        table: Table | None = None,
        phase_shift: int = 0,
        group: int = 0,
        rates: Rates | None = None,
        rng: random.Random | None = None,
    ) -> None:
        self.node, self.leg, self.bus, self.clock = node, leg, bus, clock
        self.controller = controller
        self.profile = profile
        dt = clock.dt
        self.alpha = Servo(parameters.slew_alpha, dt, parameters.alpha_limit)
        self.beta = Servo(parameters.slew_beta, dt, parameters.beta_limit)
        self.ground = GroundContact(leg, 0.0)
        self.touch_deg = self.ground.threshold_deg  # GroundContact.contact, inlined: hot
        self.foot = FootKinematics(leg)
        self.up = Suppressor(clock.ticks(profile.up_timeout_s))
        self.table = table or []
        self.phase_shift = phase_shift
        self.group = group
        self.learner = PathLearner(rates or Rates()) if controller == "learning" else None
        self.rng = rng
        self.learnt: tuple[int, float] | None = None  # (index, value) of the last update
        self.index = -1  # the first heartbeat steps to entry 0
        self.contact = True
        self.state = STANCE
        self._trigger_seen = 0.0
        self._count_seen: float = -1
        self._beat_seen: float = -1
        i = bus.index
        self.nv_alpha_cmd, self.nv_beta_cmd = i(node, "nviAlphaCmd"), i(node, "nviBetaCmd")
        self.nv_balance, self.nv_trigger = i(node, "nviAlphaBal"), i(node, "nviLegTrigger")
        self.nv_count, self.nv_beat = i(node, "nviSeqCount"), i(node, "nviHeartbeat")
        self.nv_override = i(node, "nviGroundOvr")
        self.nv_alpha, self.nv_beta = i(node, "nvoAlphaPos"), i(node, "nvoBetaPos")
        self.nv_contact, self.nv_state = i(node, "nvoGroundContact"), i(node, "nvoLegState")
        bus.values[self.nv_override] = -1  # the contact model is not overridden
        bus.values[self.nv_contact] = 1
        self._published = [0.0, 0.0]
        self.quiet_until = 0
        """Until this tick, stepping changes nothing unless an update reaches the node."""

    def to_state(self) -> dict[str, Any]:
        """The servos, machines, learner and what was last seen and published; the rest is
        the run's models'."""
        return {
            "alpha": self.alpha.to_state(),
            "beta": self.beta.to_state(),
            "up": self.up.to_state(),
            "learner": self.learner.to_state() if self.learner is not None else None,
            "learnt": list(self.learnt) if self.learnt is not None else None,
            "index": self.index,
            "contact": self.contact,
            "state": self.state,
            "trigger_seen": self._trigger_seen,
            "count_seen": self._count_seen,
            "beat_seen": self._beat_seen,
            "published": list(self._published),
            "quiet_until": self.quiet_until,
        }

    def from_state(self, state: Mapping[str, Any]) -> None:
        self.alpha.from_state(state["alpha"])
        self.beta.from_state(state["beta"])
        self.up.from_state(state["up"])
        if (self.learner is None) != (state["learner"] is None):
            raise ValueError(f"{self.node}'s saved learner does not fit its controller")
        if self.learner is not None:
            self.learner.from_state(state["learner"])
        learnt = state["learnt"]
        self.learnt = (int(learnt[0]), float(learnt[1])) if learnt is not None else None
        self.index = int(state["index"])
        self.contact = bool(state["contact"])
        self.state = int(state["state"])
        self._trigger_seen = state["trigger_seen"]
        self._count_seen = state["count_seen"]
        self._beat_seen = state["beat_seen"]
        self._published = [float(v) for v in state["published"]]
        self.quiet_until = int(state["quiet_until"])

    def step(self) -> None:
        tick = self.clock.tick
        values = self.bus.values
        controller = self.controller
        if controller == "afsm":
            self._afsm(tick, values)
        elif controller == "cpg-positioning":
            self.alpha.command(values[self.nv_alpha_cmd])
            self.beta.command(values[self.nv_beta_cmd])
        elif controller == "cpg-sequencing":
            count = values[self.nv_count]
            if count != self._count_seen:
                self._count_seen = count
                self._follow(int(count) + self.phase_shift)
        elif controller == "cpg-heartbeat":
            beat = values[self.nv_beat]
            if beat != self._beat_seen:
                self._beat_seen = beat
                self.index += 1
                self._follow(self.index + self.phase_shift)
        elif controller == "learning":
            self._learn(values)
        alpha_servo, beta_servo = self.alpha, self.beta
        alpha, beta = alpha_servo.step(), beta_servo.step()
        override = values[self.nv_override]  # the lesion input: -1 leaves the model be
        contact = override == 1 if override >= 0 else beta <= self.touch_deg
        touched = contact != self.contact  # the next step's machines see the new contact
        self.contact = contact
        up = self.up
        lifted = tick < up.until
        if controller == "afsm":
            state = UP if lifted else STANCE if contact else DOWN
        elif self.learner is not None:
            learner = self.learner
            state = STANCE if learner.arrived else UP if learner.phase == "protract" else DOWN
        else:
            state = STANCE if contact else UP
        # the node's variables hold the interpolated angles; they go on the wire each time
        # they have moved a deadband
        values[self.nv_alpha], values[self.nv_beta] = alpha, beta
        published, band = self._published, self.profile.position_deadband_deg
        if abs(alpha - published[0]) >= band:
            published[0] = alpha
            self.bus.publish(self.nv_alpha, alpha)
        if abs(beta - published[1]) >= band:
            published[1] = beta
            self.bus.publish(self.nv_beta, beta)
        if touched:
            self.bus.publish(self.nv_contact, 1 if contact else 0)
        if state != self.state:
            self.state = state
            self.bus.publish(self.nv_state, state)
        # at rest, with its inputs and its contact unchanged, the next steps would repeat this
        # one, until the up-leg trigger's timer runs out
        if touched or alpha != alpha_servo.target or beta != beta_servo.target:
            self.quiet_until = 0
        elif lifted:
            self.quiet_until = up.until
        else:
            self.quiet_until = 1 << 62

    def _afsm(self, tick: int, values: list[float]) -> None:
        trigger = values[self.nv_trigger]
        if trigger != self._trigger_seen:
            self._trigger_seen = trigger
            if trigger == 1 and self.contact:
                self.up.side(self.profile.lift_deg, tick)  # up-leg trigger: lift
            elif trigger != 1:
                self.up.until = tick  # the walk machine released the leg
        # leg down sets a foot off the ground down, unless the up-leg trigger suppresses it
        up = self.up
        self.beta.command(up.value if tick < up.until else 0.0)
        if not self.contact:
            self.alpha.command(self.profile.advance_deg)  # alpha advance, balance suppressed
        else:
            self.alpha.command(values[self.nv_balance])

    def _learn(self, values: list[float]) -> None:
        """A new half step (the brain's count) starts a phase; each heartbeat is one move."""
        learner = self.learner
        assert learner is not None
        assert self.rng is not None
        count = values[self.nv_count]
        if count != self._count_seen:
            self._count_seen = count
            learner.begin(PHASES[(int(count) + self.group) % 2])
            self._place()
        beat = values[self.nv_beat]
        if beat != self._beat_seen:
            self._beat_seen = beat
            if not learner.arrived:
                value, index = learner.move(self.rng)
                phase = PHASES.index(learner.phase)
                self.learnt = (phase * 576 + (index // 8) * 9 + index % 8, value)
                self._place()

    def _place(self) -> None:
        """The foot's tile as servo targets: columns rear to front, rows ground to lifted."""
        learner = self.learner
        assert learner is not None
        advance, lift = self.profile.advance_deg, self.profile.lift_deg
        self.alpha.command(-advance + 2 * advance * learner.column / (TILES - 1))
        self.beta.command(lift * learner.row / (TILES - 1))

    def _follow(self, index: int) -> None:
        alpha, beta = self.table[index % len(self.table)]
        self.alpha.command(alpha)
        self.beta.command(beta)
