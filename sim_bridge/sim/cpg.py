"""The central pattern generators' tables: one cycle of a leg's commanded angles, entry by entry.

A cycle is one slot per group.  A leg swings during its own group's slot and
pushes back for the rest.  Swinging is a lift with the foot carried forward,
then a set-down.  Pushing back sweeps alpha evenly from the front to the back.
A slot has ``entries`` evenly spaced entries plus one, the set-down, placed
``lower_s`` before the slot ends, so the foot lands just as the next group
lifts.  On an even grid alone the foot would land up to a whole entry early,
and the duty factor would drift from the gait's.  Between entries the servos
slew, so a few entries a slot still move the legs smoothly.  Angles are held
to the servo drive's command resolution.
"""

from __future__ import annotations

from dataclasses import dataclass

from sim_bridge.sim.gaits import Gait

Table = list[tuple[float, float]]
"""``(alpha, beta)`` in degrees, one entry per step."""


@dataclass(frozen=True, slots=True)
class Schedule:
    """When, within a slot of ``group_s`` seconds, the table's entries fall."""

    group_s: float
    offsets: tuple[float, ...]
    set_down: float

    @classmethod
    def of(cls, group_s: float, entries: int, lower_s: float) -> Schedule:
        if lower_s >= group_s:
            raise ValueError("the set-down takes longer than a slot")
        set_down = group_s - lower_s
        even = {j * group_s / entries for j in range(entries)}
        return cls(group_s, tuple(sorted(even | {set_down})), set_down)

    def times(self, groups: int) -> list[float]:
        """``(groups * len(offsets),)``: entry times within a cycle, in seconds."""
        return [k * self.group_s + t for k in range(groups) for t in self.offsets]


def leg_table(
    gait: Gait, leg: str, schedule: Schedule, advance: float, lift: float, resolution: float
) -> Table:
    """The leg's own table, already shifted by its phase (entry 0 is at the cycle's start)."""
    groups = len(gait.groups)
    phase = gait.phase(leg)
    cycle = groups * schedule.group_s
    stance = cycle - schedule.group_s
    table: Table = []
    for k in range(groups):
        for offset in schedule.offsets:
            into = ((k - phase) % groups) * schedule.group_s + offset
            if into < schedule.set_down:  # lifted and carried forward
                alpha = -advance + 2 * advance * into / schedule.set_down
                beta = lift
            elif into < schedule.group_s:  # set down at the front
                alpha, beta = advance, 0.0
            else:
                alpha = advance - 2 * advance * (into - schedule.group_s) / stance
                beta = 0.0
            table.append((_step(alpha, resolution), _step(beta, resolution)))
    return table


def shared_table(
    gait: Gait, schedule: Schedule, advance: float, lift: float, resolution: float
) -> Table:
    """The phase-free table every leg holds under centralised sequencing (phase 0's)."""
    return leg_table(gait, gait.groups[0][0], schedule, advance, lift, resolution)


def _step(angle: float, resolution: float) -> float:
    return round(round(angle / resolution) * resolution, 6)
