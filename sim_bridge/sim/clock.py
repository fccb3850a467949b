"""The simulation's fixed-step clock: time is a tick count, never the wall's."""

from __future__ import annotations

from dataclasses import dataclass

DEFAULT_TICK_S = 0.01
"""10 ms: a quarter of the alpha balance's 40 ms period, fine enough for servo slews."""


@dataclass(slots=True)
class Clock:
    """Ticks of ``dt`` seconds; ``now`` is ``tick * dt``, so no error accumulates."""

    dt: float = DEFAULT_TICK_S
    tick: int = 0

    def __post_init__(self) -> None:
        if not self.dt > 0:
            raise ValueError(f"a tick must be longer than 0 s, not {self.dt}")

    @property
    def now(self) -> float:
        return self.tick * self.dt

    def ticks(self, seconds: float) -> int:
        """Whole ticks in ``seconds`` (at least one): periods and timers are kept in ticks."""
        return max(1, round(seconds / self.dt))

    def advance(self) -> None:
        self.tick += 1
