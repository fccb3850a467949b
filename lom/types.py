"""Constrained scalar types shared by the six models.

Identifiers are checked here once, so every model that names a node, a
feature or a version agrees on what a valid one looks like.
"""

from __future__ import annotations

import math
from datetime import UTC, datetime
from typing import Annotated, Any

from pydantic import AfterValidator, AwareDatetime, BaseModel, ConfigDict, Field, StringConstraints

NODE_ID_PATTERN = r"^[a-z0-9](?:[a-z0-9._-]{0,126}[a-z0-9])?$"
NEURON_ID_PATTERN = r"^[0-9A-Fa-f]{12}$"
NAME_PATTERN = r"^[a-z0-9](?:[a-z0-9_-]{0,62}[a-z0-9])?$"
GUID_PATTERN = r"^[A-Za-z0-9](?:[A-Za-z0-9._:-]{0,126}[A-Za-z0-9])?$"
VERSION_PATTERN = r"^\d+\.\d+\.\d+(?:-[0-9A-Za-z.-]+)?$"
IDENTIFIER_PATTERN = r"^[A-Za-z_][A-Za-z0-9_]{0,63}$"
NO_NUL = r"^[^\x00]*$"

NodeId = Annotated[
    str,
    StringConstraints(pattern=NODE_ID_PATTERN),
    Field(description="URL-safe slug: lower-case letters, digits, '.', '_' and '-'"),
]
NeuronId = Annotated[
    str,
    StringConstraints(pattern=NEURON_ID_PATTERN, to_upper=True),
    Field(description="48-bit Neuron ID as 12 hexadecimal digits", examples=["04A1B2C3D4E5"]),
]
Slug = Annotated[str, StringConstraints(pattern=NAME_PATTERN)]
Guid = Annotated[
    str,
    StringConstraints(pattern=GUID_PATTERN),
    Field(description="Identifier unique across the whole server (a UUID or URN suits)"),
]
Version = Annotated[
    str,
    StringConstraints(pattern=VERSION_PATTERN),
    Field(description="Semantic version MAJOR.MINOR.PATCH[-pre]", examples=["1.0.0"]),
]
Identifier = Annotated[str, StringConstraints(pattern=IDENTIFIER_PATTERN)]


def _no_nul(value: str) -> str:
    # PostgreSQL text cannot hold NUL, and no name or label needs one
    if "\x00" in value:
        raise ValueError("must not contain NUL characters")
    return value


def _no_nul_anywhere(value: Any) -> Any:
    if isinstance(value, str):
        _no_nul(value)
    elif isinstance(value, dict):
        for key, item in value.items():
            _no_nul(str(key))
            _no_nul_anywhere(item)
    elif isinstance(value, list):
        for item in value:
            _no_nul_anywhere(item)
    return value


def _utc(value: datetime) -> datetime:
    try:
        return value.astimezone(UTC)
    except OverflowError as exc:
        raise ValueError("is outside the range of representable times") from exc


Label = Annotated[str, StringConstraints(min_length=1, max_length=200), AfterValidator(_no_nul)]
ShortText = Annotated[str, StringConstraints(max_length=200), AfterValidator(_no_nul)]
LongText = Annotated[str, StringConstraints(max_length=10_000), AfterValidator(_no_nul)]

UtcDatetime = Annotated[
    AwareDatetime,
    AfterValidator(_utc),
    Field(description="ISO 8601 with a time zone; stored and returned in UTC"),
]
JsonValue = Annotated[Any, AfterValidator(_no_nul_anywhere)]
"""Any JSON value, as long as no string in it holds NUL."""


def _finite(value: float) -> float:
    if not math.isfinite(value):
        raise ValueError("must be a finite number")
    return value


Finite = Annotated[float, AfterValidator(_finite)]
Vec3 = Annotated[
    tuple[Finite, Finite, Finite],
    Field(description="x, y, z in metres"),
]
JsonObject = dict[str, Any]


class Model(BaseModel):
    """Base of every domain model: unknown fields are an error, never dropped."""

    model_config = ConfigDict(extra="forbid", str_strip_whitespace=True, frozen=False)
