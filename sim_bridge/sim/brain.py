"""The brain (head) node: walk machine, alpha balance and the pattern generators' senders.

Which of its blocks run depends on the controller.  Under ``afsm`` the walk
machine lifts and releases groups of legs, and the alpha balance keeps the
legs' swing angles summing to zero.  An obstacle report (``nviObstacle``, the
avoid layer over the walk) inhibits the walk machine's triggers for the
time constant its performance model gives: the machine runs on, its output
is blocked.  The balance runs at its own rate (25 Hz)
on the angles the legs last published.  Under the three ``cpg-*`` controllers
the brain steps a table: it sends every leg's angles (positioning), a count
(sequencing) or a heartbeat (distributed positioning).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from sim_bridge.sim.blocks import Inhibitor
from sim_bridge.sim.clock import Clock
from sim_bridge.sim.cpg import Table
from sim_bridge.sim.fieldbus import Bus
from sim_bridge.sim.gaits import Gait
from sim_bridge.sim.legs import STANCE
from sim_bridge.sim.profiles import Profile


class Every:
    """Fires on the ticks nearest to ``period`` apart, without drifting off the true times."""

    __slots__ = ("_start", "dt", "k", "next_tick", "period")

    def __init__(self, period_s: float, dt: float, start_tick: int = 0) -> None:
        self.period, self.dt, self.k = period_s, dt, 0
        self.next_tick = start_tick
        self._start = start_tick

    def due(self, tick: int) -> bool:
        if tick < self.next_tick:
            return False
        self.k += 1
        self.next_tick = self._start + round(self.k * self.period / self.dt)
        return True

    def to_state(self) -> list[int]:
        return [self._start, self.k, self.next_tick]

    def from_state(self, state: list[int]) -> None:
        self._start, self.k, self.next_tick = (int(v) for v in state)


class Timetable:
    """Fires at the ticks nearest to each of ``times`` (seconds into a cycle), cycle after
    cycle."""

    __slots__ = ("cycle_s", "dt", "k", "next_tick", "start", "times")

    def __init__(self, times: list[float], cycle_s: float, dt: float, start_tick: int) -> None:
        self.times, self.cycle_s, self.dt, self.start = times, cycle_s, dt, start_tick
        self.k = 0
        self.next_tick = start_tick + round(times[0] / dt)

    def due(self, tick: int) -> bool:
        if tick < self.next_tick:
            return False
        self.k += 1
        cycles, i = divmod(self.k, len(self.times))
        self.next_tick = self.start + round((cycles * self.cycle_s + self.times[i]) / self.dt)
        return True

    def to_state(self) -> list[int]:
        return [self.start, self.k, self.next_tick]

    def from_state(self, state: list[int]) -> None:
        self.start, self.k, self.next_tick = (int(v) for v in state)


class Brain:
    def __init__(
        self,
        node: str,
        bus: Bus,
        clock: Clock,
        profile: Profile,
        gait: Gait,
        controller: str,
        leg_nodes: Mapping[str, str],
        lower_s: float,
        entry_times: list[float],
        cycle_s: float,
        table: Mapping[str, Table] | None = None,
        *,
        inhibit_s: float,
    ) -> None:
        self.node, self.bus, self.clock = node, bus, clock
        self.profile, self.gait, self.controller = profile, gait, controller
        self.legs = list(leg_nodes)
        i = bus.index
        self.nv_trigger = {leg: i(node, f"nvoTrigger{leg.upper()}") for leg in self.legs}
        self.nv_balance = {leg: i(node, f"nvoAlphaBal{leg.upper()}") for leg in self.legs}
        self.nv_alpha_in = {leg: i(node, f"nviAlphaPos{leg.upper()}") for leg in self.legs}
        self.nv_alpha_cmd = {leg: i(node, f"nvoAlphaCmd{leg.upper()}") for leg in self.legs}
        self.nv_beta_cmd = {leg: i(node, f"nvoBetaCmd{leg.upper()}") for leg in self.legs}
        self.nv_count, self.nv_beat = i(node, "nvoSeqCount"), i(node, "nvoHeartbeat")
        self.nv_leg_state = {leg: i(leg_nodes[leg], "nvoLegState") for leg in self.legs}
        self.nv_state_in = {leg: i(node, f"nviLegState{leg.upper()}") for leg in self.legs}
        self.nv_obstacle = i(node, "nviObstacle")
        # the avoid layer's hold on the walk machine: each obstacle report blocks its
        # triggers (lift and release alike) for the time constant; the machine runs on
        self.inhibition = Inhibitor(clock.ticks(inhibit_s))
        self._obstacle_seen: float = 0
        dt = clock.dt
        start = clock.tick + 1
        self.balance = Every(1.0 / profile.balance_hz, dt, start)
        self.sequencer = Every(1.0 / profile.sequencer_hz, dt, start)
        self.entries = Timetable(entry_times, cycle_s, dt, start)
        self.table = dict(table or {})
        self.wake = 0
        self.count = 0
        self.half_steps = 0
        self.beats = 0
        self.half_step_ticks: list[int] = []
        self.first_count_tick = 0
        self._sent_balance = dict.fromkeys(self.legs, 0.0)
        # the walk machine
        self.group = -1
        self.phase = "idle"
        self.release_at = 0
        self.polls: list[tuple[int, str]] = []
        self.landing: list[str] = []
        if profile.trigger == "timer":
            period = profile.trigger_period_s[gait.name]
            self.trigger_every = Every(period, dt, start)
            # released in time for the group to be down before the next one lifts
            self.hold_ticks = max(1, clock.ticks(period) - math.ceil(lower_s / dt) - 1)

    def to_state(self) -> dict[str, Any]:
        """The machines' timers, counters and phase; the tables are the run's models'."""
        return {
            "inhibition": self.inhibition.to_state(),
            "obstacle_seen": self._obstacle_seen,
            "balance": self.balance.to_state(),
            "sequencer": self.sequencer.to_state(),
            "entries": self.entries.to_state(),
            "trigger_every": (
                self.trigger_every.to_state() if hasattr(self, "trigger_every") else None
            ),
            "wake": self.wake,
            "count": self.count,
            "half_steps": self.half_steps,
            "beats": self.beats,
            "half_step_ticks": list(self.half_step_ticks),
            "first_count_tick": self.first_count_tick,
            "sent_balance": dict(self._sent_balance),
            "group": self.group,
            "phase": self.phase,
            "release_at": self.release_at,
            "polls": [[at, leg] for at, leg in self.polls],
            "landing": list(self.landing),
        }

    def from_state(self, state: Mapping[str, Any]) -> None:
        self.inhibition.from_state(state["inhibition"])
        self._obstacle_seen = state["obstacle_seen"]
        self.balance.from_state(state["balance"])
        self.sequencer.from_state(state["sequencer"])
        self.entries.from_state(state["entries"])
        if state["trigger_every"] is not None:
            self.trigger_every.from_state(state["trigger_every"])
        self.wake = int(state["wake"])
        self.count = int(state["count"])
        self.half_steps = int(state["half_steps"])
        self.beats = int(state["beats"])
        self.half_step_ticks = [int(t) for t in state["half_step_ticks"]]
        self.first_count_tick = int(state["first_count_tick"])
        self._sent_balance = {leg: float(v) for leg, v in state["sent_balance"].items()}
        self.group = int(state["group"])
        self.phase = str(state["phase"])
        self.release_at = int(state["release_at"])
        self.polls = [(int(at), str(leg)) for at, leg in state["polls"]]
        self.landing = [str(leg) for leg in state["landing"]]

    @property
    def triggers(self) -> int:
        """Groups lifted so far."""
        return self.group + 1

    def step(self) -> None:
        tick = self.clock.tick
        if tick < self.wake:
            return  # no timer of the brain's is due: its machines only act on their ticks
        self._step(tick)
        self.wake = self._next_wake(tick)

    def _next_wake(self, tick: int) -> int:
        controller = self.controller
        if controller in ("cpg-positioning", "cpg-sequencing", "cpg-heartbeat"):
            return self.entries.next_tick
        soonest = min(self.balance.next_tick, self.sequencer.next_tick)
        if controller == "afsm" and self.profile.trigger == "timer":
            soonest = self.trigger_every.next_tick
            if self.release_at > tick:
                soonest = min(soonest, self.release_at)
            soonest = min(soonest, self.balance.next_tick)
        return soonest

    def _step(self, tick: int) -> None:
        controller = self.controller
        obstacle = self.bus.values[self.nv_obstacle]
        if obstacle != self._obstacle_seen:
            self._obstacle_seen = obstacle
            if obstacle == 1:
                self.inhibition.inhibit(tick)
        if controller in ("afsm", "learning"):
            if self.balance.due(tick):
                self._balance()
            if controller == "learning":
                if self.sequencer.due(tick):
                    self._drive_learning()
            elif controller == "afsm":
                if self.profile.trigger == "timer":
                    self._timer_walk(tick)
                elif self.sequencer.due(tick):
                    self._sequencer_walk(tick)
        elif self.entries.due(tick):
            self._table_step()

    def _balance(self) -> None:
        """Summed and normalised alpha: centred legs count nothing, forward ones push the
        others back.  Each leg is sent its angle less the mean, so the sum goes to zero."""
        values, bus = self.bus.values, self.bus
        alphas = [values[self.nv_alpha_in[leg]] for leg in self.legs]
        mean = sum(alphas) / len(alphas)
        band = self.profile.balance_deadband_deg
        for leg, alpha in zip(self.legs, alphas, strict=True):
            target = alpha - mean
            if abs(target - self._sent_balance[leg]) >= band:
                self._sent_balance[leg] = target
                bus.publish(self.nv_balance[leg], target)

    def _lift(self) -> None:
        self.group += 1
        if self.inhibition.passes(self.clock.tick):
            for leg in self.gait.groups[self.group % len(self.gait.groups)]:
                self.bus.publish(self.nv_trigger[leg], 1, always=True)

    def _release(self) -> None:
        if self.inhibition.passes(self.clock.tick):
            for leg in self.gait.groups[self.group % len(self.gait.groups)]:
                self.bus.publish(self.nv_trigger[leg], 0, always=True)

    def _timer_walk(self, tick: int) -> None:
        if self.trigger_every.due(tick):
            self._lift()
            self.release_at = tick + self.hold_ticks
        elif tick == self.release_at:
            self._release()

    def _sequencer_walk(self, tick: int) -> None:
        """Lift; scan the eyes; poll each supporting leg; release; once the released legs
        have all reported they are down, lift the next group in that same pass."""
        dt = self.clock.dt
        if self.phase == "landing":
            values = self.bus.values
            if any(values[self.nv_state_in[leg]] != STANCE for leg in self.landing):
                return
            self.phase = "idle"
        if self.phase == "idle":
            self._lift()
            lifted = set(self.gait.groups[self.group % len(self.gait.groups)])
            at = tick + round(self.profile.scan_s / dt)
            self.polls = []
            for leg in self.legs:
                if leg not in lifted:
                    at += round(self.profile.poll_s / dt)
                    self.polls.append((at, leg))
            self.release_at = at
            self.phase = "holding"
        elif self.phase == "holding":
            while self.polls and self.polls[0][0] <= tick:
                _, leg = self.polls.pop(0)
                self.bus.fetch(self.nv_leg_state[leg])
            if tick >= self.release_at:
                self._release()
                self.landing = list(self.gait.groups[self.group % len(self.gait.groups)])
                self.phase = "landing"

    def _drive_learning(self) -> None:
        """The step-interval pattern generator: a heartbeat on each of its ticks, or a new half
        step (the count) once every leg has reported its foot at the phase's target."""
        values = self.bus.values
        started = self.half_steps > 0
        if not started or all(values[self.nv_state_in[leg]] == STANCE for leg in self.legs):
            if started:
                self.half_step_ticks.append(self.clock.tick)
            else:
                self.first_count_tick = self.clock.tick
            self.bus.publish(self.nv_count, self.half_steps % 65536, always=True)
            self.half_steps += 1
            return
        self.beats += 1
        self.bus.publish(self.nv_beat, self.beats % 65536, always=True)

    def _table_step(self) -> None:
        entry = self.count
        self.count += 1
        if self.controller == "cpg-positioning":
            for leg in self.legs:
                rows = self.table[leg]
                alpha, beta = rows[entry % len(rows)]
                self.bus.publish(self.nv_alpha_cmd[leg], alpha)
                self.bus.publish(self.nv_beta_cmd[leg], beta)
            return
        # a count wraps at SNVT_count's range on a whole number of cycles, keeping its phase
        n = len(self.entries.times)
        wrapped = entry % (n * (65535 // n))
        if self.controller == "cpg-sequencing":
            self.bus.publish(self.nv_count, wrapped)
        else:
            self.bus.publish(self.nv_beat, wrapped, always=True)
