"""Gait measurements from a run's record: cycle time, duty factor, phases, stance, stability.

Everything is measured after a warm-up, from the ground-contact record
sampled every tick, as a protocol analyser or a high-speed camera would see
it: a leg's cycle runs from one lift-off to the next.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim_bridge.sim.feet import FootKinematics
from sim_bridge.sim.run import LEG_CODES, Simulation

STABILITY_MARGIN_M = 0.005
"""The centre of mass must stay this far inside the support polygon."""


@dataclass(frozen=True, slots=True)
class GaitMeasure:
    cycle_s: float
    """Mean time between a leg's lift-offs, over all legs."""
    duty_factor: float
    """Share of the measured cycles each foot spends down (mean over legs)."""
    min_stance_legs: int
    lift_offs: dict[str, list[float]]
    """Lift-off times (s) per leg, after the warm-up."""


def _filled(sim: Simulation, field: int) -> NDArray[np.float64]:
    """``(ticks, 6)``: one recorded field at every tick 1..now, each change held till the next."""
    if sim.record is None:
        raise ValueError("the run was made without a record")
    rows = sim.record.columns()
    every = np.arange(1, sim.clock.tick + 1)
    out = np.empty((len(every), 6))
    for k in range(6):
        mine = rows[rows[:, 1] == k]  # in tick order: the record is appended as the run goes
        at = np.searchsorted(mine[:, 0], every, side="right") - 1
        out[:, k] = mine[at, field]
    return out


def contacts(sim: Simulation) -> NDArray[np.bool_]:
    """``(ticks, 6) bool``: foot down, per tick and leg (LEG_CODES order)."""
    down: NDArray[np.bool_] = _filled(sim, 4) == 1.0
    return down


def angles(sim: Simulation) -> NDArray[np.float64]:
    """``(ticks, 6, 2) float``: alpha and beta in degrees, per tick and leg."""
    return np.stack([_filled(sim, 2), _filled(sim, 3)], axis=2)


def measure(sim: Simulation, warmup_s: float) -> GaitMeasure:
    down = contacts(sim)
    dt = sim.clock.dt
    start = round(warmup_s / dt)
    lift_offs: dict[str, list[float]] = {}
    cycles, duties = [], []
    for k, leg in enumerate(LEG_CODES):
        column = down[:, k]
        # lift-off: down at tick i - 1, up at tick i
        ticks = np.flatnonzero(column[:-1] & ~column[1:]) + 1
        ticks = ticks[ticks >= start]
        lift_offs[leg] = [float(t * dt) for t in ticks]
        for a, b in itertools.pairwise(ticks):
            cycles.append((b - a) * dt)
            duties.append(float(column[a:b].mean()))
    if not cycles:
        raise ValueError("no whole cycle after the warm-up: run longer")
    stance = int(down[start:].sum(axis=1).min()) if len(down) > start else 6
    return GaitMeasure(float(np.mean(cycles)), float(np.mean(duties)), stance, lift_offs)


def stability_margins(sim: Simulation, warmup_s: float = 0.0) -> NDArray[np.float64]:
    """``(ticks,) float``: per tick, how far (m) the body's centre lies inside the polygon of
    the feet on the ground; negative outside.  The centre of mass is taken at the body
    frame's origin (the legs are light next to body and batteries)."""
    down = contacts(sim)
    posed = angles(sim)
    feet = [FootKinematics(leg) for leg in LEG_CODES]
    start = round(warmup_s / sim.clock.dt)
    out = np.empty(len(down) - start)
    for row, i in enumerate(range(start, len(down))):
        points = [feet[k](*posed[i, k])[:2] for k in range(6) if down[i, k]]
        out[row] = _inside(points)
    return out


def _inside(points: list[tuple[float, float]]) -> float:
    """Signed distance of the origin from the convex hull's boundary (positive inside)."""
    if len(points) < 3:
        return -np.inf
    hull = _hull(points)
    if len(hull) < 3:
        return -np.inf
    best = np.inf
    for (x1, y1), (x2, y2) in zip(hull, hull[1:] + hull[:1], strict=True):
        ex, ey = x2 - x1, y2 - y1
        length = float(np.hypot(ex, ey))
        # counter-clockwise hull: the origin is inside when left of every edge
        best = min(best, (ex * (0 - y1) - ey * (0 - x1)) / length)
    return float(best)


def _hull(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Andrew's monotone chain, counter-clockwise."""
    pts = sorted(set(points))

    def cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple[float, float]] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list[tuple[float, float]] = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return lower[:-1] + upper[:-1]
