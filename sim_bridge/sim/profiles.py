"""Timing profiles: the physical parameters a run's timing comes from.

Neither profile states a cycle time; cycles come out of the walk machine and
the servos, tick by tick.

``genghis``: Brooks' walk machine is a timer.  It lifts a tripod every 1.2 s
and, in the single-step gait, one leg every 0.4 s; both cycles are 2.4 s.  The
pair gait's 0.8 s is the same 2.4 s over three groups (an assumption; Brooks
gives only the other two).  Its servos are quick: 300 deg/s, about a hobby
servo's unloaded speed, in place of the rate ELMA's performance models give.

``elma``: ELMA's walk machine is a sequencer.  It lifts a group, then reads and
interprets its ultrasonic eyes (``scan_s``).  It polls each leg still
supporting the body for its state, one request and one response per leg
(``poll_s`` each, the leg's processing included).  Only then does it release the
group to the leg-down machines.  It lifts the next group once the released
group is down again.  The servos slew as the legs' performance models say
(60 deg/s for the seeded ELMA).  So the single-step gait, with five legs to poll, is
slower per group than the tripod, with three.  ``scan_s`` and ``poll_s`` are
calibrated so that the chapter's AFSM measurements come out: tripod 2.9 s,
single step 9.8 s.  The deadbands are calibrated likewise to its AFSM
bandwidth, single step (its Figure 4-7): 3.1 % on average, 6.3 % at peaks.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Final, Literal

from lom.errors import Invalid

TriggerMode = Literal["timer", "sequencer"]


@dataclass(frozen=True, slots=True)
class Profile:
    name: str
    trigger: TriggerMode
    slew_deg_s: float | None = None
    """Both hip servos' slew rate; None keeps the one the legs' performance models give."""
    lift_deg: float = 20.0
    """Beta of a lifted leg; the stance beta is 0 (the hip level with the ground's reach)."""
    advance_deg: float = 15.0
    """Alpha the alpha-advance machine drives a lifted leg to; balance retracts it as far back."""
    up_timeout_s: float = 5.0
    """The longest the up-leg trigger holds leg-down off, should the release never come."""
    trigger_period_s: dict[str, float] = field(default_factory=dict)
    """``timer``: from one group's lift to the next's, by gait."""
    scan_s: float = 0.0
    """``sequencer``: reading and interpreting the ultrasonic eyes, once per group."""
    poll_s: float = 0.0
    """``sequencer``: polling one supporting leg's state."""
    sequencer_hz: float = 18.0
    """``sequencer``: the brain's step-interval pattern generator; it acts on its ticks."""
    balance_hz: float = 25.0
    command_resolution_deg: float = 1.0
    """The step of the angles a pattern generator's table holds."""
    position_deadband_deg: float = 2.0
    """A leg republishes its interpolated angles when they move this far (or stop)."""
    balance_deadband_deg: float = 2.0
    """The alpha balance resends a leg's correction when it changes this much."""


PROFILES: Final = {
    p.name: p
    for p in (
        Profile(
            "genghis",
            "timer",
            slew_deg_s=300.0,
            trigger_period_s={"tripod": 1.2, "pair": 0.8, "single": 0.4},
        ),
        Profile(
            "elma",
            "sequencer",
            scan_s=0.86,
            poll_s=0.08,
            position_deadband_deg=3.0,
            balance_deadband_deg=4.0,
            command_resolution_deg=0.9,
        ),
    )
}


def profile(name: str) -> Profile:
    found = PROFILES.get(name)
    if found is None:
        raise Invalid(f"unknown profile {name!r}; one of {', '.join(PROFILES)}", loc=("profile",))
    return found
