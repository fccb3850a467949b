"""The functional blocks that stand in for ELMA's missing sensors, and the AFSM's wires.

ELMA's hobby servos run open loop and report nothing, and its feet have no
contact switches.  These blocks are what the reference chapter puts in each
leg's performance model instead: a servo driven slowly to its command so
that its interpolated position can be published, and a ground-contact
sensor computed from the two hip angles, with an override input for lesions.
The suppressor and inhibitor are the side taps of Brooks' subsumption
architecture, each with its own time constant.  Times are in ticks.
"""

from __future__ import annotations

from models3d import elma_body

CONTACT_TOLERANCE_M = 0.002
"""A foot within 2 mm of the ground counts as on it."""


class Servo:
    """An open-loop hip servo: moves at most ``slew * dt`` a tick toward its target, never past.

    It reaches a target ``|delta|`` degrees away after ``ceil(|delta| / (slew * dt))`` ticks,
    which is ``|delta| / slew`` seconds to within one tick.
    """

    __slots__ = ("dt", "limit_deg", "most", "position", "slew_deg_s", "target")

    def __init__(
        self, slew_deg_s: float, dt: float, limit_deg: float, position: float = 0.0
    ) -> None:
        self.slew_deg_s, self.dt, self.limit_deg = slew_deg_s, dt, limit_deg
        self.most = slew_deg_s * dt  # the most it moves in a tick
        self.position = self.target = position

    def command(self, target: float) -> None:
        limit = self.limit_deg
        self.target = -limit if target < -limit else limit if target > limit else target

    def step(self) -> float:
        position, target = self.position, self.target
        if position == target:
            return position
        most = self.most
        delta = target - position
        if delta > most:
            position += most
        elif delta < -most:
            position -= most
        else:
            position = target
        self.position = position
        return position

    @property
    def moving(self) -> bool:
        return self.position != self.target

    def to_state(self) -> list[float]:
        """Where it is and where it goes; its slew and limit come from the run's models."""
        return [self.position, self.target]

    def from_state(self, state: list[float]) -> None:
        self.position, self.target = float(state[0]), float(state[1])


class GroundContact:
    """Whether the foot would touch flat ground, from the leg's angles.

    The ground lies where the foot is when the leg stands at ``stand_beta_deg``.
    With the hip's swing axis vertical the foot's height depends on beta alone,
    so the forward kinematics is solved once for the beta at which the foot
    rises ``CONTACT_TOLERANCE_M`` off the ground; alpha is taken for the
    interface, which a model of uneven ground would need.
    """

    __slots__ = ("threshold_deg",)

    def __init__(self, leg: str, stand_beta_deg: float) -> None:
        ground = float(elma_body.foot_position(leg, 0.0, stand_beta_deg)[2])
        low, high = stand_beta_deg, stand_beta_deg + 90.0
        for _ in range(60):  # bisection: the foot's height rises with beta
            mid = (low + high) / 2
            if float(elma_body.foot_position(leg, 0.0, mid)[2]) - ground > CONTACT_TOLERANCE_M:
                high = mid
            else:
                low = mid
        self.threshold_deg = low

    def contact(self, alpha_deg: float, beta_deg: float, override: int = -1) -> bool:
        """``override`` is the SNVT_switch state of the lesion input: -1 leaves the model be."""
        if override >= 0:
            return override == 1
        return beta_deg <= self.threshold_deg


class Suppressor:
    """A side tap replaces the main input for exactly ``period`` ticks after each side signal."""

    __slots__ = ("period", "until", "value")

    def __init__(self, period: int) -> None:
        self.period = period
        self.until = 0
        self.value = 0.0

    def side(self, value: float, tick: int) -> None:
        self.value = value
        self.until = tick + self.period

    def active(self, tick: int) -> bool:
        return tick < self.until

    def __call__(self, main: float, tick: int) -> float:
        return self.value if tick < self.until else main

    def to_state(self) -> list[float]:
        return [self.until, self.value]

    def from_state(self, state: list[float]) -> None:
        self.until, self.value = int(state[0]), float(state[1])


class Inhibitor:
    """Blocks a machine's output for exactly ``period`` ticks after each inhibiting signal."""

    __slots__ = ("period", "until")

    def __init__(self, period: int) -> None:
        self.period = period
        self.until = 0

    def inhibit(self, tick: int) -> None:
        self.until = tick + self.period

    def passes(self, tick: int) -> bool:
        return tick >= self.until

    def to_state(self) -> int:
        return self.until

    def from_state(self, state: int) -> None:
        self.until = int(state)
