"""Control object model: LonMark-style functional blocks and their variables.

A node presents a node object and functional blocks; each block owns network
variables (typed by a standard type) and configuration properties.  Output
variables may be connected to input variables of the same type on any node;
an update of the source reaches every target.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field, ValidationInfo, field_validator

from lom import snvt
from lom.errors import Invalid
from lom.types import Identifier, JsonValue, Label, Model, NodeId, ShortText, UtcDatetime

NEURON_NV_LIMIT = 63
"""Network variables a Neuron-hosted node can declare (the usual device-type limit)."""

Direction = Literal["in", "out"]
Service = Literal["acknowledged", "unacknowledged", "repeated"]


class NvRef(Model):
    """A network variable on some node."""

    node: NodeId
    nv: Identifier


class NetworkVariable(Model):
    name: Annotated[Identifier, Field(examples=["nvoAlphaPos"])]
    direction: Direction
    type: Annotated[
        str,
        Field(
            pattern=r"^(SNVT|UNVT)_[A-Za-z0-9_]{1,40}$",
            description="Standard type by name (SNVT_*), or a user-defined UNVT_*",
            examples=["SNVT_angle_deg"],
        ),
    ]
    type_number: Annotated[
        int | None,
        Field(ge=0, le=65535, description="Catalogue number; filled in if left out"),
    ] = Field(default=None, validate_default=True)
    value: JsonValue = Field(default=None, validate_default=True)
    updated_at: UtcDatetime | None = None
    service: Service = "unacknowledged"
    connections: Annotated[list[NvRef], Field(max_length=256)] = Field(default_factory=list)
    description: ShortText = ""

    @field_validator("type")
    @classmethod
    def _known_type(cls, name: str) -> str:
        if snvt.lookup(name) is None and not snvt.is_user_defined(name):
            raise ValueError(f"unknown standard type {name!r} (the API lists them at snvt)")
        return name

    @field_validator("type_number")
    @classmethod
    def _matching_number(cls, number: int | None, info: ValidationInfo) -> int | None:
        standard = snvt.lookup(info.data.get("type", ""))
        if standard is None:
            return number
        if number is not None and number != standard.number:
            raise ValueError(f"{standard.name} is number {standard.number}, not {number}")
        return standard.number

    @field_validator("value")
    @classmethod
    def _typed_value(cls, value: Any, info: ValidationInfo) -> Any:
        standard = snvt.lookup(info.data.get("type", ""))
        if standard is None:
            return value
        if value is None:
            return standard.default()
        try:
            return standard.coerce(value, loc=())
        except Invalid as exc:
            raise ValueError(exc.message) from exc


class ConfigurationProperty(Model):
    name: Identifier
    type: Annotated[str, Field(pattern=r"^(SCPT|UCPT|SNVT|UNVT)_[A-Za-z0-9_]{1,40}$")]
    value: JsonValue = None
    description: ShortText = ""


class FunctionalBlock(Model):
    name: Identifier
    profile: Annotated[
        str, Field(max_length=64, examples=["SFPTopenLoopActuator"], description="LonMark profile")
    ] = ""
    profile_number: Annotated[int | None, Field(ge=0, le=65535)] = None
    label: Label | None = None
    network_variables: Annotated[list[NetworkVariable], Field(max_length=4096)] = Field(
        default_factory=list
    )
    configuration_properties: Annotated[list[ConfigurationProperty], Field(max_length=1024)] = (
        Field(default_factory=list)
    )


class ControlModel(Model):
    node_object: FunctionalBlock | None = None
    blocks: Annotated[list[FunctionalBlock], Field(max_length=1024)] = Field(default_factory=list)

    def all_blocks(self) -> list[FunctionalBlock]:
        return ([self.node_object] if self.node_object else []) + self.blocks

    def variables(self) -> list[NetworkVariable]:
        return [nv for block in self.all_blocks() for nv in block.network_variables]
