"""Performance model: the functional blocks that emulate a device.

A node keeps only a small virtual reference, ``perf://<device-type>/<model>@<version>``,
plus the artefact's sha256; the artefact itself lives in the device-type
registry, which resolves the reference.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Annotated

from pydantic import Field, StringConstraints

from lom.types import NAME_PATTERN, VERSION_PATTERN, Identifier, JsonValue, Label, Model, Slug

_NAME = NAME_PATTERN.strip("^$")
_VERSION = VERSION_PATTERN.strip("^$")
REFERENCE_PATTERN = rf"^perf://(?P<device_type>{_NAME})/(?P<model>{_NAME})@(?P<version>{_VERSION})$"
_REFERENCE = re.compile(REFERENCE_PATTERN)
SHA256_PATTERN = r"^[0-9a-f]{64}$"

Sha256 = Annotated[str, StringConstraints(pattern=SHA256_PATTERN, to_lower=True)]


@dataclass(frozen=True, slots=True)
class PerfRef:
    """A parsed ``perf://`` reference."""

    device_type: str
    model: str
    version: str

    @classmethod
    def parse(cls, ref: str) -> PerfRef:
        match = _REFERENCE.match(ref)
        if match is None:
            raise ValueError(f"not a perf://<device-type>/<model>@<version> reference: {ref!r}")
        return cls(**match.groupdict())

    def __str__(self) -> str:
        return f"perf://{self.device_type}/{self.model}@{self.version}"


class VirtualReference(Model):
    ref: Annotated[
        str,
        Field(pattern=REFERENCE_PATTERN, examples=["perf://elma-leg/leg-afsm@1.0.0"]),
    ]
    sha256: Annotated[Sha256, Field(description="sha256 of the artefact, lower-case hex")]

    @property
    def parsed(self) -> PerfRef:
        return PerfRef.parse(self.ref)


class PerformanceBlock(Model):
    name: Identifier
    kind: Annotated[Slug, Field(examples=["servo-slew", "ground-contact"])]
    label: Label | None = None
    inputs: Annotated[
        list[Identifier], Field(max_length=64, description="Network variable names")
    ] = Field(default_factory=list)
    outputs: Annotated[
        list[Identifier], Field(max_length=64, description="Network variable names")
    ] = Field(default_factory=list)
    parameters: Annotated[dict[str, JsonValue], Field(max_length=128)] = Field(default_factory=dict)


class PerformanceModel(Model):
    reference: VirtualReference | None = None
    blocks: Annotated[list[PerformanceBlock], Field(max_length=256)] = Field(default_factory=list)
