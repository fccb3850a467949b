"""The gaits the walk machine can run: which legs it lifts together, in which order.

A gait of ``n`` groups lifts each group for (at most) one ``n``-th of the
cycle, so its duty factor, the share of the cycle a foot is down, is
``1 - 1/n``: 1/2 for the tripod, 2/3 for pairs, 5/6 for single steps.  Groups
follow the metachronal wave, rear to front on each side, and no two
neighbours on one side ever lift together.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

from lom.errors import Invalid


@dataclass(frozen=True, slots=True)
class Gait:
    name: str
    groups: tuple[tuple[str, ...], ...]

    @property
    def duty_factor(self) -> float:
        return 1.0 - 1.0 / len(self.groups)

    @property
    def min_stance(self) -> int:
        """Legs on the ground while a group is up."""
        return 6 - max(len(g) for g in self.groups)

    def phase(self, leg: str) -> int:
        """Which group ``leg`` lifts with (its phase shift in group periods)."""
        return next(k for k, group in enumerate(self.groups) if leg in group)


GAITS: Final = {
    g.name: g
    for g in (
        Gait("tripod", (("l1", "r2", "l3"), ("r1", "l2", "r3"))),
        # diagonal pairs, each side rear to front: L3 R1, then L2 R3, then L1 R2
        Gait("pair", (("l3", "r1"), ("l2", "r3"), ("l1", "r2"))),
        Gait("single", (("r3",), ("r2",), ("r1",), ("l3",), ("l2",), ("l1",))),
    )
}


def gait(name: str) -> Gait:
    found = GAITS.get(name)
    if found is None:
        raise Invalid(f"unknown gait {name!r}; one of {', '.join(GAITS)}", loc=("gait",))
    return found
