"""A route as plain sentences, fit to be spoken to someone walking it.

Each leg names how it is walked (through which door, along which corridor,
by which lift or stairs) and where it ends; a change of floor is said with
its direction.  Legs of the same corridor or aisle run together, so a long
corridor of many nodes is one sentence.  An edge's label describes it as
declared by its owner ("the stairs up to the second floor"), so a two-way
edge walked backwards uses the kind's own words unless it is a door, whose
name reads the same from both sides.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

SYMMETRIC_LABELS: Final = frozenset({"door", "opening", "bus"})
"""Kinds whose labels read the same in both directions."""
MERGED: Final = frozenset({"corridor", "opening", "outdoor", "ramp"})
"""Kinds whose consecutive legs (same label, same floor) become one sentence."""
VERTICAL: Final = frozenset({"stairs", "lift", "escalator", "ladder"})


@dataclass(frozen=True, slots=True)
class Place:
    id: str
    name: str
    floor: str | None = None


@dataclass(frozen=True, slots=True)
class Leg:
    start: Place
    end: Place
    kind: str
    label: str | None = None
    reversed: bool = False
    """Walked against the direction it was declared in (a two-way edge's mirror)."""

    def words(self) -> str | None:
        if self.label and (not self.reversed or self.kind in SYMMETRIC_LABELS):
            return self.label
        return None


def spoken(legs: Sequence[Leg]) -> list[str]:
    """The sentences for ``legs`` in order, ending with the arrival."""
    if not legs:
        return []
    groups: list[list[Leg]] = []
    for leg in legs:
        last = groups[-1][-1] if groups else None
        if (
            last is not None
            and leg.kind in MERGED
            and leg.kind == last.kind
            and leg.words() == last.words()
            and leg.start.floor == leg.end.floor
        ):
            groups[-1].append(leg)
        else:
            groups.append([leg])
    sentences = [_sentence(group[0], group[-1].end) for group in groups]
    sentences.append(f"You have arrived at {legs[-1].end.name}.")
    return sentences


def _sentence(leg: Leg, end: Place) -> str:
    words = leg.words()
    where = end.name
    change = _floor_change(leg.start, end)
    if leg.kind in VERTICAL:
        way = {"lift": "the lift", "escalator": "the escalator", "ladder": "the ladder"}.get(
            leg.kind, "the stairs"
        )
        if words is None:
            words = f"{way} {change}" if change else way
        return f"Take {words}, arriving at {where}."
    if change:
        where = f"{end.name}, {change}"
    match leg.kind:
        case "door":
            return f"Go through {words or 'the door'} to {where}."
        case "corridor":
            return f"Follow {words or 'the corridor'} to {where}."
        case "ramp":
            return f"Take {words or 'the ramp'} to {where}."
        case "opening":
            return f"Go along {words} to {where}." if words else f"Go across to {where}."
        case "outdoor":
            return f"Go outside along {words or 'the path'} to {where}."
        case _:
            return f"Go by {words or leg.kind.replace('-', ' ')} to {where}."


def _floor_change(start: Place, end: Place) -> str | None:
    """'up to floor 2', 'down to floor 1', or 'to floor B' when floors do not compare."""
    if end.floor is None or start.floor == end.floor:
        return None
    try:
        up = float(end.floor) > float(start.floor or "nan")
        down = float(end.floor) < float(start.floor or "nan")
    except ValueError:
        return f"to floor {end.floor}"
    if up:
        return f"up to floor {end.floor}"
    if down:
        return f"down to floor {end.floor}"
    return f"to floor {end.floor}"
