"""The reference chapter's experiments, rerun: gaits, bandwidth and learning, with its figures.

Each experiment returns one JSON-ready shape, every measured value next to
the chapter's (``None`` where the chapter gives none), and the series its
report plots.  Runs start from the seeded ELMA nodes and their registry
artefacts, so an experiment measures the same robot the server runs.

Each takes an optional :class:`~lom.routing.budget.Budget` and spends
from it as it goes (simulated ticks, or a learning walk's ticks), so a run
stops when its time is up or its client has gone.
"""

from __future__ import annotations

import random
import statistics
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Final

from lom.routing.budget import Budget
from sim_bridge.sim import bandwidth, metrics
from sim_bridge.sim.gaits import GAITS
from sim_bridge.sim.learning import PHASES, PathLearner, settle_step
from sim_bridge.sim.profiles import PROFILES
from sim_bridge.sim.run import CONTROLLERS, LEG_CODES, NodeSpec, RunConfig, Simulation

WARMUP_S: Final = 20.0
GAIT_CHAPTER: Final = {
    ("genghis", "tripod"): 2.4,
    ("genghis", "single"): 2.4,
    ("elma", "tripod"): 2.9,
    ("elma", "single"): 9.8,
}
"""Cycle times (s): Brooks for Genghis; the chapter's section 4.5.1 for ELMA under the AFSM."""
BANDWIDTH_CHAPTER: Final = {
    ("cpg-positioning", "single"): (42.0, 7.4, None),
    ("cpg-positioning", "tripod"): (80.0, 15.1, None),
    ("afsm", "single"): (None, 3.1, 6.3),
}
"""(packets/s, utilisation %, peak %): Figures 3-15 and 3-16 (centralised), 4-7 (AFSM)."""
LEARNING_CHAPTER: Final = {"cycle_std_by_step": {"4": 0.96, "50": 0.097}, "median_settle_step": 50}
STD_STEPS: Final = (1, 4, 10, 50)
SURFACE_STEPS: Final = (1, 5, 10, 50, 1000)
STEP_HZ: Final = 18.0
"""The brain's step-interval pattern generator, one move per leg per tick."""

CHUNK_TICKS: Final = 500
"""Ticks simulated between two looks at the budget."""

Specs = Callable[[], list[NodeSpec]]


def _run(specs: Specs, seconds: float, budget: Budget | None, **config: Any) -> Simulation:
    sim = Simulation(RunConfig(**config), specs())
    ticks = round(seconds / sim.clock.dt)  # as run_for counts them
    while ticks > 0:
        chunk = min(CHUNK_TICKS, ticks)
        sim.step(chunk)
        ticks -= chunk
        if budget is not None:
            budget.spend(chunk)
    return sim


FOOTFALL_CYCLES: Final = 3
"""Cycles a footfall diagram shows, from the warm-up's end."""


@dataclass(frozen=True, slots=True)
class GaitSeries:
    """What a footfall diagram draws: when each foot was down, for one profile and gait."""

    profile: str
    gait: str
    cycle_s: float
    chapter_cycle_s: float | None
    shown_s: float
    """How long after the warm-up the diagram runs."""
    stances: dict[str, list[tuple[float, float]]]
    """Per leg (L1 ... R3), each time on the ground as (start, length) in seconds after the
    warm-up, cut to the span shown."""


def gait(specs: Specs, seconds: float = 60.0, budget: Budget | None = None) -> dict[str, Any]:
    """Cycle, duty factor and least support of every gait under each profile (AFSM)."""
    return gait_runs(specs, seconds, budget)[0]


def gait_runs(
    specs: Specs, seconds: float = 60.0, budget: Budget | None = None
) -> tuple[dict[str, Any], list[GaitSeries]]:
    """:func:`gait`, with each run's footfalls for its diagram."""
    runs, series = [], []
    for profile in PROFILES:
        for name, g in GAITS.items():
            length = seconds * (3 if name == "single" else 1)
            sim = _run(
                specs, WARMUP_S + length, budget, controller="afsm", gait=name, profile=profile
            )
            found = metrics.measure(sim, WARMUP_S)
            chapter = GAIT_CHAPTER.get((profile, name))
            runs.append(
                {
                    "profile": profile,
                    "controller": "afsm",
                    "gait": name,
                    "cycle_s": round(found.cycle_s, 4),
                    "chapter_cycle_s": chapter,
                    "duty_factor": round(found.duty_factor, 4),
                    "chapter_duty_factor": round(g.duty_factor, 4),
                    "min_stance_legs": found.min_stance_legs,
                    "chapter_min_stance_legs": g.min_stance,
                }
            )
            shown = min(length, FOOTFALL_CYCLES * found.cycle_s)
            series.append(
                GaitSeries(
                    profile,
                    name,
                    found.cycle_s,
                    chapter,
                    shown,
                    _stances(metrics.contacts(sim), sim.clock.dt, WARMUP_S, shown),
                )
            )
    return {"runs": runs}, series


def _stances(
    down: Any, dt: float, start_s: float, shown_s: float
) -> dict[str, list[tuple[float, float]]]:
    """``down`` (ticks, 6) as each leg's (start, length) spans on the ground, in seconds from
    ``start_s``, over ``shown_s``."""
    first, last = round(start_s / dt), round((start_s + shown_s) / dt)
    out: dict[str, list[tuple[float, float]]] = {}
    for k, leg in enumerate(LEG_CODES):
        column = [bool(v) for v in down[first:last, k]]
        spans, began = [], None
        for i, on in enumerate([*column, False]):
            if on and began is None:
                began = i
            elif not on and began is not None:
                spans.append((began * dt, (i - began) * dt))
                began = None
        out[leg] = spans
    return out


@dataclass(frozen=True, slots=True)
class BandwidthSeries:
    controller: str
    gait: str
    window_start_s: list[float]
    utilisation_pct: list[float]


def bandwidth_runs(
    specs: Specs, seconds: float = 60.0, budget: Budget | None = None
) -> tuple[dict[str, Any], list[BandwidthSeries]]:
    """Packets, utilisation and 1-s peaks of every controller and gait (ELMA profile)."""
    runs, series = [], []
    for controller in CONTROLLERS:
        for name in GAITS:
            if controller == "learning" and name != "tripod":
                continue  # its two workspaces swap each half step: a tripod
            length = seconds * (3 if name == "single" else 1)
            sim = _run(specs, WARMUP_S + length, budget, controller=controller, gait=name)
            report = bandwidth.report(sim.bus, 1.0, since_s=WARMUP_S)
            packets, utilisation, peak = BANDWIDTH_CHAPTER.get((controller, name), (None,) * 3)
            runs.append(
                {
                    "controller": controller,
                    "gait": name,
                    "packets_per_s": round(report.total.packets_per_s, 2),
                    "chapter_packets_per_s": packets,
                    "utilisation_pct": round(report.total.utilisation_pct, 3),
                    "chapter_utilisation_pct": utilisation,
                    "peak_pct": round(report.peak_pct, 3),
                    "chapter_peak_pct": peak,
                }
            )
            series.append(
                BandwidthSeries(
                    controller,
                    name,
                    [w.start_s for w in report.windows],
                    [w.utilisation_pct for w in report.windows],
                )
            )
    return {"runs": runs}, series


@dataclass(frozen=True, slots=True)
class LearningSeries:
    step_s: list[list[float]]
    """Per seed, the seconds each step took."""
    surfaces: dict[int, dict[str, list[list[int]]]]
    """Visit counts of the first leg of seed 0 after each of SURFACE_STEPS, by phase."""


def learning(
    seeds: int = 20, steps: int = 1000, legs: int = 6, budget: Budget | None = None
) -> tuple[dict[str, Any], LearningSeries]:
    """The learning walk over ``seeds`` seeds: step-time spread by step, and settling."""
    all_steps: list[list[float]] = []
    surfaces: dict[int, dict[str, list[list[int]]]] = {}
    for seed in range(seeds):
        rng = random.Random(seed)
        learners = [PathLearner() for _ in range(legs)]
        took: list[float] = []
        for step in range(1, steps + 1):
            ticks = 0
            for half in range(2):
                for k, learner in enumerate(learners):
                    learner.begin(PHASES[(k + half) % 2])
                while not all(learner.arrived for learner in learners):
                    ticks += 1
                    for learner in learners:
                        if not learner.arrived:
                            learner.move(rng)
            took.append(ticks / STEP_HZ)
            if budget is not None:
                budget.spend(ticks)
            if seed == 0 and step in SURFACE_STEPS:
                surfaces[step] = {
                    phase: [list(col) for col in learners[0].workspaces[phase].visits]
                    for phase in PHASES
                }
        all_steps.append(took)
    spread = {
        str(k): round(statistics.pstdev(run[k - 1] for run in all_steps), 4)
        for k in STD_STEPS
        if k <= steps
    }
    settled = [settle_step(run) for run in all_steps]
    median = statistics.median(s if s is not None else steps + 1 for s in settled)
    result = {
        "seeds": seeds,
        "steps": steps,
        "cycle_std_by_step": spread,
        "chapter_cycle_std_by_step": LEARNING_CHAPTER["cycle_std_by_step"],
        "median_settle_step": median,
        "chapter_median_settle_step": LEARNING_CHAPTER["median_settle_step"],
        "unsettled_seeds": sum(s is None for s in settled),
    }
    return result, LearningSeries(all_steps, surfaces)


def mean_by_step(runs: Sequence[Sequence[float]]) -> list[float]:
    return [statistics.fmean(column) for column in zip(*runs, strict=True)]
