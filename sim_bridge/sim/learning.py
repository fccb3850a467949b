"""Leg paths learnt by reinforcement, as the reference chapter's section 4.4 describes them.

Each foot's workspace is an 8 x 8 tiling: columns run from the rear (0) to
the front (7), rows from the ground (0) up.  A foot protracts (swings) from
the lower-left tile to the lower-right one and retracts (pushes back) the
other way.  Each tile holds a probability for each of its eight directions
(the four through its sides, the four through its corners) that stays in
bounds.  A move is picked by roulette wheel on those probabilities.  The
critic then rewards or penalises the chosen direction of the tile just left
(by a fixed share of the probability range), and the tile's probabilities are
renormalised.  The foot's new tile has its visit count incremented.

The critic's rules:

* retraction: a move rearwards or down, and neither forwards nor up, is
  rewarded; every other move is penalised;
* protraction, rear column: only straight up is rewarded; a move towards the
  front is penalised a little; every other move a lot;
* protraction, front column: only straight down is rewarded; every other move
  is penalised;
* protraction, any other column: a move forwards or up, and neither rearwards
  nor down, is rewarded; every other move is penalised.

Moves that would leave the tiling are not stored, so the tiling's bottom edge
neither rewards nor penalises anything.  "A little" is half the penalty; the
chapter gives no figure.

This is a probability-update scheme, a learning automaton with a fixed
critic, not Watkins' Q-learning: there are no action values, no discount and
no temporal-difference backup, and Q-learning's convergence guarantee does
not carry over to it.
"""

from __future__ import annotations

import random
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Final, Literal

TILES: Final = 8
DIRECTIONS: Final = ((0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (-1, 1))
"""``(d_column, d_row)``: N, NE, E, SE, S, SW, W, NW (north is up, east is the front)."""
NAMES: Final = ("N", "NE", "E", "SE", "S", "SW", "W", "NW")
REWARD: Final = 0.12
PENALTY: Final = 0.08
SMALL_PENALTY: Final = PENALTY / 2
PROBABILITY_TOLERANCE: Final = 1e-9

Phase = Literal["protract", "retract"]
PHASES: Final[tuple[Phase, Phase]] = ("protract", "retract")
START: Final = {"protract": (0, 0), "retract": (TILES - 1, 0)}
TARGET: Final = {"protract": (TILES - 1, 0), "retract": (0, 0)}


def in_bounds(column: int, row: int, direction: int) -> bool:
    dc, dr = DIRECTIONS[direction]
    return 0 <= column + dc < TILES and 0 <= row + dr < TILES


@dataclass(frozen=True, slots=True)
class Rates:
    """Shares of the probability range the critic adds or takes away."""

    reward: float = REWARD
    penalty: float = PENALTY
    small_penalty: float = SMALL_PENALTY


def critic(phase: Phase, column: int, direction: int, rates: Rates = Rates()) -> float:
    """The reward (> 0) or penalty (< 0) for moving ``direction`` out of a tile of ``column``."""
    dc, dr = DIRECTIONS[direction]
    reward, penalty = rates.reward, -rates.penalty
    if phase == "retract":
        return reward if (dc < 0 or dr < 0) and dc <= 0 and dr <= 0 else penalty
    if column == 0:
        if (dc, dr) == (0, 1):
            return reward
        return -rates.small_penalty if dc > 0 else penalty
    if column == TILES - 1:
        return reward if (dc, dr) == (0, -1) else penalty
    return reward if (dc > 0 or dr > 0) and dc >= 0 and dr >= 0 else penalty


@dataclass(slots=True)
class Workspace:
    """One phase's tiling: probabilities ``[column][row][direction]`` and visit counts."""

    phase: Phase
    probabilities: list[list[list[float]]]
    visits: list[list[int]]
    rates: Rates = Rates()

    @classmethod
    def fresh(cls, phase: Phase, rates: Rates = Rates()) -> Workspace:
        probabilities = []
        for column in range(TILES):
            rows = []
            for row in range(TILES):
                allowed = [in_bounds(column, row, d) for d in range(8)]
                share = 1.0 / sum(allowed)
                rows.append([share if ok else 0.0 for ok in allowed])
            probabilities.append(rows)
        return cls(phase, probabilities, [[0] * TILES for _ in range(TILES)], rates)

    def choose(self, column: int, row: int, rng: random.Random) -> int:
        """A direction by roulette wheel on the tile's probabilities."""
        weights = self.probabilities[column][row]
        spin = rng.random()
        total = 0.0
        last = 0
        for direction, p in enumerate(weights):
            if p > 0.0:
                total += p
                last = direction
                if spin < total:
                    return direction
        return last  # rounding left the wheel a hair short of 1

    def reinforce(self, column: int, row: int, direction: int) -> tuple[float, int]:
        """Apply the critic to the chosen direction and renormalise; the new probability and
        the index of the value that changed."""
        weights = self.probabilities[column][row]
        change = critic(self.phase, column, direction, self.rates)
        weights[direction] = max(0.0, weights[direction] + change)
        total = sum(weights)
        if total <= 0.0:  # every direction penalised to nothing: start the tile afresh
            allowed = [in_bounds(column, row, d) for d in range(8)]
            weights[:] = [1.0 / sum(allowed) if ok else 0.0 for ok in allowed]
        else:
            for d in range(8):
                weights[d] /= total
        return weights[direction], (column * TILES + row) * 8 + direction


class PathLearner:
    """One leg's two workspaces and where its foot is."""

    __slots__ = ("column", "phase", "row", "updates", "workspaces")

    def __init__(self, rates: Rates = Rates()) -> None:
        self.workspaces = {phase: Workspace.fresh(phase, rates) for phase in PHASES}
        self.phase: Phase = "protract"
        self.column, self.row = START["protract"]
        self.updates = 0

    def to_state(self) -> dict[str, Any]:
        """Where the foot is and both workspaces' probabilities and visits, as plain data."""
        return {
            "phase": self.phase,
            "column": self.column,
            "row": self.row,
            "updates": self.updates,
            "workspaces": {
                phase: {"probabilities": space.probabilities, "visits": space.visits}
                for phase, space in self.workspaces.items()
            },
        }

    def from_state(self, state: Mapping[str, Any]) -> None:
        phase = state["phase"]
        if phase not in PHASES:
            raise ValueError(f"no phase {phase!r}")
        self.phase = phase
        self.column, self.row = int(state["column"]), int(state["row"])
        self.updates = int(state["updates"])
        for name, space in self.workspaces.items():
            saved = state["workspaces"][name]
            space.probabilities = [
                [[float(p) for p in tile] for tile in column] for column in saved["probabilities"]
            ]
            space.visits = [[int(v) for v in column] for column in saved["visits"]]

    def begin(self, phase: Phase) -> None:
        self.phase = phase
        self.column, self.row = START[phase]

    @property
    def arrived(self) -> bool:
        return (self.column, self.row) == TARGET[self.phase]

    def move(self, rng: random.Random) -> tuple[float, int]:
        """One move toward the phase's target: choose, go, reinforce; the changed value."""
        space = self.workspaces[self.phase]
        column, row = self.column, self.row
        direction = space.choose(column, row, rng)
        dc, dr = DIRECTIONS[direction]
        self.column, self.row = column + dc, row + dr
        space.visits[self.column][self.row] += 1
        self.updates += 1
        return space.reinforce(column, row, direction)


def learn(rng: random.Random, steps: int, legs: int = 6) -> list[int]:
    """The learning walk alone, without servos or bus: the moves each of ``steps`` steps took.

    Half the legs protract while the others retract; a half step lasts until every leg has
    arrived (one move per leg per pattern-generator tick), then the workspaces swap.
    """
    learners = [PathLearner() for _ in range(legs)]
    ticks_per_step = []
    for _ in range(steps):
        took = 0
        for half in range(2):
            for k, learner in enumerate(learners):
                learner.begin(PHASES[(k + half) % 2])
            ticks = 0
            while not all(learner.arrived for learner in learners):
                ticks += 1
                for learner in learners:
                    if not learner.arrived:
                        learner.move(rng)
            took += ticks
        ticks_per_step.append(took)
    return ticks_per_step


SETTLE_WINDOW: Final = 10
SETTLE_TOLERANCE_S: Final = 0.1


def settle_step(step_s: list[float], window: int = SETTLE_WINDOW) -> int | None:
    """The first step (1-based) from which ``window`` steps vary by less than
    ``SETTLE_TOLERANCE_S`` (their standard deviation), or None if none does."""
    for k in range(len(step_s) - window + 1):
        chunk = step_s[k : k + window]
        mean = sum(chunk) / window
        if (sum((x - mean) ** 2 for x in chunk) / window) ** 0.5 < SETTLE_TOLERANCE_S:
            return k + 1
    return None
