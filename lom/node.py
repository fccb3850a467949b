"""Node: identity, device type, location, revision and its whole LOM.

Schema family: ``NodeCreate`` is what ``POST /nodes`` and ``PUT`` take (the
same shape ``GET`` returns, with the server-managed fields optional and
read-only), ``NodeUpdate`` documents a JSON merge patch, ``NodePublic`` is
what the server returns and ``NodeSummary`` is one row of a listing.
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import Field

from lom.lom import LocalObjectModel
from lom.pages import Page
from lom.types import Finite, Label, Model, NeuronId, NodeId, ShortText, Slug, UtcDatetime, Version


class Location(Model):
    site: ShortText | None = None
    building: ShortText | None = None
    floor: ShortText | None = None
    room: ShortText | None = None
    x: Annotated[Finite | None, Field(description="metres")] = None
    y: Annotated[Finite | None, Field(description="metres")] = None
    z: Annotated[Finite | None, Field(description="metres")] = None


class NodeBase(Model):
    id: NodeId
    neuron_id: NeuronId | None = None
    name: Label
    kind: Annotated[Slug | None, Field(examples=["access", "leg", "room-light"])] = None
    device_type: Slug | None = None
    device_type_version: Version | None = None
    location: Location = Field(default_factory=Location)
    in_service: Annotated[
        bool, Field(description="False: out of service; routes and agents go around the node")
    ] = True


_READ_ONLY: dict[str, Any] = {"readOnly": True}
MAX_REVISION = 2**31 - 1
"""Revisions are 32-bit integers in the database."""


class NodeCreate(NodeBase):
    """A node as written; models left out come from the device type's template."""

    lom: LocalObjectModel = Field(default_factory=LocalObjectModel)
    revision: Annotated[
        int | None,
        Field(
            ge=1,
            le=MAX_REVISION,
            json_schema_extra=_READ_ONLY,
            description="On PUT, must match if given",
        ),
    ] = None
    created_at: Annotated[UtcDatetime | None, Field(json_schema_extra=_READ_ONLY)] = None
    updated_at: Annotated[UtcDatetime | None, Field(json_schema_extra=_READ_ONLY)] = None


class NodePublic(NodeBase):
    revision: int
    created_at: UtcDatetime
    updated_at: UtcDatetime
    lom: LocalObjectModel


class NodeSummary(NodeBase):
    revision: int
    updated_at: UtcDatetime


class NodePage(Page):
    items: list[NodeSummary]


class NodeUpdate(Model):
    """JSON merge patch (RFC 7396) of a node: send only what changes; null deletes."""

    neuron_id: NeuronId | None = None
    name: Label | None = None
    kind: Slug | None = None
    device_type: Slug | None = None
    device_type_version: Version | None = None
    location: dict[str, Any] | None = None
    in_service: bool | None = None
    lom: dict[str, Any] | None = None
    revision: int | None = None


SERVER_FIELDS = frozenset({"revision", "created_at", "updated_at"})


class HistoryEntry(Model):
    revision: int
    at: UtcDatetime
    model: Annotated[str, Field(description="The model changed, or 'node' for several")]
    change: Annotated[dict[str, Any], Field(description="Merge patch from the previous revision")]


class HistoryPage(Page):
    items: list[HistoryEntry]
