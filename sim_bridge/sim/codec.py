"""Network-variable values between the simulation's scalars and their SNVT JSON.

Inside the simulation an angle is degrees, a count an integer and a switch
its state (-1 undefined, 0 off, 1 on); the LOM stores the standard types'
JSON.  A switch that is on is at 100 %.
"""

from __future__ import annotations

from typing import Any

from lom.errors import Invalid

Scalar = float | int
SIMULATED_TYPES = frozenset({"SNVT_angle_deg", "SNVT_count", "SNVT_switch"})
"""The types the simulation carries; a node's other variables keep their stored values."""


def to_json(type_: str, value: Scalar) -> Any:
    if type_ == "SNVT_switch":
        state = int(value)
        return {"value": 100.0 if state == 1 else 0.0, "state": state}
    if type_ == "SNVT_count":
        return int(value)
    return float(value)


def to_scalar(type_: str, value: Any, loc: tuple[str | int, ...] = ("value",)) -> Scalar:
    """The scalar the simulation carries for an (already type-checked) SNVT value; a value
    never set (None) is 0."""
    if value is None:
        return 0
    if type_ == "SNVT_switch":
        state = value.get("state") if isinstance(value, dict) else None
        if isinstance(state, int | float) and not isinstance(state, bool) and state in (-1, 0, 1):
            return int(state)
        raise Invalid("a switch is {value, state} with state -1, 0 or 1", loc=loc)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise Invalid(f"{type_} takes a number here", loc=loc)
    return int(value) if type_ == "SNVT_count" else float(value)
