"""Catalogue of the LonMark standard network variable types the server knows.

A network variable's value travels as JSON: a number for a one-field type,
an object keyed by field name for a structure (``SNVT_switch`` is
``{"value": 50.0, "state": 1}``), a string for an enumeration and for text.
:func:`coerce` checks a value against its type and quantises numbers to the
type's resolution, as a node would on the wire.

Types named ``UNVT_*`` are user-defined: the server stores their values as
given, because it has no format to check them against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from decimal import Decimal
from typing import Any

from lom.errors import Invalid, Loc
from lom.pages import Page, decode_int_cursor, encode_cursor

USER_TYPE_PREFIX = "UNVT_"


@dataclass(frozen=True, slots=True)
class Number:
    """A numeric field: raw integer on the wire, scaled by ``resolution``."""

    name: str
    unit: str
    minimum: float
    maximum: float
    resolution: float
    default: float = 0.0

    def coerce(self, value: Any, loc: Loc) -> float | int:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise Invalid(f"{self.name} must be a number", loc=loc)
        if isinstance(value, float) and not math.isfinite(value):
            raise Invalid(f"{self.name} must be finite", loc=loc)
        # compared as given: a 400-digit integer is simply out of range, never an overflow
        if not self.minimum <= value <= self.maximum:
            raise Invalid(
                f"{self.name} must lie in [{self.minimum}, {self.maximum}] {self.unit}".rstrip(),
                loc=loc,
            )
        if self.resolution >= 1 and float(self.resolution).is_integer():
            return int(round(value / self.resolution) * self.resolution)
        places = -Decimal(str(self.resolution)).as_tuple().exponent  # type: ignore[operator]
        return round(round(value / self.resolution) * self.resolution, int(places))

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "kind": "number",
            "unit": self.unit,
            "minimum": self.minimum,
            "maximum": self.maximum,
            "resolution": self.resolution,
        }


@dataclass(frozen=True, slots=True)
class Enumeration:
    """An enumerated field; values travel by name."""

    name: str
    values: tuple[str, ...]

    @property
    def default(self) -> str:
        return self.values[0]

    def coerce(self, value: Any, loc: Loc) -> str:
        if value not in self.values:
            raise Invalid(f"{self.name} must be one of {', '.join(self.values)}", loc=loc)
        return str(value)

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "kind": "enum", "values": list(self.values)}


@dataclass(frozen=True, slots=True)
class Text:
    """A fixed-size character field."""

    name: str
    max_length: int
    default: str = ""

    def coerce(self, value: Any, loc: Loc) -> str:
        if not isinstance(value, str):
            raise Invalid(f"{self.name} must be a string", loc=loc)
        if len(value.encode("latin-1", "replace")) > self.max_length:
            raise Invalid(f"{self.name} holds at most {self.max_length} characters", loc=loc)
        return value

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "kind": "text", "max_length": self.max_length}


FieldSpec = Number | Enumeration | Text


@dataclass(frozen=True, slots=True)
class StandardType:
    """One SNVT: its catalogue number, size on the wire and fields."""

    name: str
    number: int
    size: int
    description: str
    fields: tuple[FieldSpec, ...] = field(default_factory=tuple)

    @property
    def structured(self) -> bool:
        return len(self.fields) > 1

    def default(self) -> Any:
        """The value a variable of this type starts with, quantised as any value written is
        (``SNVT_switch``'s state is ``0``, not ``0.0``)."""
        if self.structured:
            return self.coerce({f.name: f.default for f in self.fields})
        return self.coerce(self.fields[0].default)

    def coerce(self, value: Any, loc: Loc = ("value",)) -> Any:
        """Return ``value`` checked and quantised, or raise :class:`Invalid` at ``loc``."""
        if not self.structured:
            return self.fields[0].coerce(value, loc)
        if not isinstance(value, dict):
            names = ", ".join(f.name for f in self.fields)
            raise Invalid(f"{self.name} takes an object with {names}", loc=loc)
        known = {f.name for f in self.fields}
        for key in value:
            if key not in known:
                raise Invalid(f"{self.name} has no field {key!r}", loc=(*loc, key))
        out: dict[str, Any] = {}
        for spec in self.fields:
            if spec.name not in value:
                raise Invalid(f"{self.name} needs {spec.name!r}", loc=(*loc, spec.name))
            out[spec.name] = spec.coerce(value[spec.name], (*loc, spec.name))
        return out

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "number": self.number,
            "size": self.size,
            "description": self.description,
            "structured": self.structured,
            "fields": [f.describe() for f in self.fields],
        }


def _scalar(name: str, number: int, size: int, description: str, spec: FieldSpec) -> StandardType:
    return StandardType(name, number, size, description, (spec,))


# Numbers, sizes, scales and ranges follow Echelon's generated pylon resources
# (cross-checked with Beckhoff Tc2_LON and Niagara's type table).  Where the
# top raw value is the type's "invalid" marker, the range stops one step short.
_OBJECT_REQUESTS = (
    "RQ_NORMAL",
    "RQ_DISABLED",
    "RQ_UPDATE_STATUS",
    "RQ_SELF_TEST",
    "RQ_UPDATE_ALARM",
    "RQ_REPORT_MASK",
    "RQ_OVERRIDE",
    "RQ_ENABLE",
    "RQ_RMV_OVERRIDE",
    "RQ_CLEAR_STATUS",
    "RQ_CLEAR_ALARM",
    "RQ_ALARM_NOTIFY_ENABLED",
    "RQ_ALARM_NOTIFY_DISABLED",
    "RQ_MANUAL_CTRL",
    "RQ_REMOTE_CTRL",
    "RQ_PROGRAM",
    "RQ_CLEAR_RESET",
    "RQ_RESET",
    "RQ_NUL",
)

CATALOGUE: dict[str, StandardType] = {
    t.name: t
    for t in (
        _scalar(
            "SNVT_angle_vel",
            4,
            2,
            "Angular velocity",
            Number("angle_vel", "rad/s", -3276.8, 3276.7, 0.1),
        ),
        _scalar("SNVT_count", 8, 2, "Event count", Number("count", "", 0, 65535, 1)),
        _scalar(
            "SNVT_count_inc",
            9,
            2,
            "Incremental count",
            Number("count_inc", "", -32768, 32767, 1),
        ),
        _scalar(
            "SNVT_lev_disc",
            22,
            1,
            "Discrete level",
            Enumeration("level", ("ST_OFF", "ST_LOW", "ST_MED", "ST_HIGH", "ST_ON", "ST_NUL")),
        ),
        _scalar("SNVT_str_asc", 36, 31, "ASCII string", Text("text", 30)),
        _scalar("SNVT_length", 17, 2, "Length", Number("length", "m", 0.0, 6553.4, 0.1)),
        _scalar("SNVT_speed", 34, 2, "Speed", Number("speed", "m/s", 0.0, 6553.4, 0.1)),
        _scalar("SNVT_lux", 79, 2, "Illuminance", Number("lux", "lux", 0, 65535, 1)),
        _scalar(
            "SNVT_lev_percent",
            81,
            2,
            "Level as a percentage",
            Number("level", "%", -163.84, 163.83, 0.005),
        ),
        StandardType(
            "SNVT_obj_request",
            92,
            3,
            "Request to a functional block",
            (Number("object_id", "", 0, 65535, 1), Enumeration("object_request", _OBJECT_REQUESTS)),
        ),
        StandardType(
            "SNVT_switch",
            95,
            2,
            "Switch level and state",
            (
                Number("value", "%", 0.0, 100.0, 0.5),
                # -1 is "undefined", 0 off, 1 on; off whatever the level when 0
                Number("state", "", -1, 1, 1),
            ),
        ),
        _scalar(
            "SNVT_angle_deg",
            104,
            2,
            "Angle in degrees",
            Number("angle", "deg", -359.98, 360.0, 0.02),
        ),
        _scalar(
            "SNVT_temp_p",
            105,
            2,
            "Temperature",
            Number("temp", "degC", -273.17, 327.66, 0.01),
        ),
        _scalar("SNVT_time_sec", 107, 2, "Elapsed time", Number("time", "s", 0.0, 6553.4, 0.1)),
        _scalar(
            "SNVT_occupancy",
            109,
            1,
            "Occupancy",
            Enumeration(
                "occupancy", ("OC_OCCUPIED", "OC_UNOCCUPIED", "OC_BYPASS", "OC_STANDBY", "OC_NUL")
            ),
        ),
    )
}
BY_NUMBER: dict[int, StandardType] = {t.number: t for t in CATALOGUE.values()}


def lookup(name: str) -> StandardType | None:
    """The catalogue entry for ``name``; None for user-defined and unknown types."""
    return CATALOGUE.get(name)


def as_stored(name: str, value: Any) -> Any:
    """A value read back from storage in its type's form: a database that keeps JSON
    numbers by their worth (SQLite) gives 11 for the 11.0 it was given.  A value its type
    no longer takes is given as it is."""
    standard = CATALOGUE.get(name)
    if standard is None or value is None or isinstance(value, float | str):
        return value
    try:
        return standard.coerce(value)
    except Invalid:
        return value


def is_user_defined(name: str) -> bool:
    return name.startswith(USER_TYPE_PREFIX)


class StandardTypePage(Page):
    items: list[dict[str, Any]]


def page(*, limit: int, cursor: str | None) -> StandardTypePage:
    """The catalogue in type-number order, a page at a time, each as it describes itself."""
    after = -1 if cursor is None else decode_int_cursor(cursor)
    numbers = sorted(n for n in BY_NUMBER if n > after)
    shown = numbers[:limit]
    items = [BY_NUMBER[n].describe() for n in shown]
    more = len(numbers) > limit
    return StandardTypePage(
        items=items, next_cursor=encode_cursor(str(shown[-1])) if more else None
    )
