"""Device-type registry: versioned types with a template LOM and performance artefacts.

A version starts as a draft (editable), is released (immutable from then on)
and may be deprecated (still resolvable, flagged for new designs).
"""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated

from pydantic import Field

from lom.control import NEURON_NV_LIMIT
from lom.lom import LomTemplate
from lom.pages import Page
from lom.performance import Sha256
from lom.types import Label, LongText, Model, Slug, UtcDatetime, Version

MAX_NV_LIMIT = 4096
"""Host-based LonWorks nodes may declare up to this many network variables."""


class State(StrEnum):
    DRAFT = "draft"
    RELEASED = "released"
    DEPRECATED = "deprecated"


class DeviceTypeBase(Model):
    label: Label | None = None
    description: LongText = ""
    node_kind: Annotated[Slug | None, Field(description="Kind given to nodes made from it")] = None
    max_network_variables: Annotated[int, Field(ge=1, le=MAX_NV_LIMIT)] = NEURON_NV_LIMIT
    template: LomTemplate = Field(default_factory=LomTemplate)


class DeviceTypeCreate(DeviceTypeBase):
    name: Slug
    version: Version


class DeviceTypeUpdate(Model):
    """Merge patch of a draft version."""

    label: Label | None = None
    description: LongText | None = None
    node_kind: Slug | None = None
    max_network_variables: Annotated[int | None, Field(ge=1, le=MAX_NV_LIMIT)] = None
    template: LomTemplate | None = None


class DeviceTypePublic(DeviceTypeCreate):
    state: State
    created_at: UtcDatetime
    released_at: UtcDatetime | None = None
    deprecated_at: UtcDatetime | None = None


class DeviceTypeSummary(Model):
    name: str
    versions: list[str]
    latest: str
    states: dict[str, State]


class DeviceTypePage(Page):
    items: list[DeviceTypeSummary]


class ArtefactCreate(Model):
    model: Slug
    version: Version
    media_type: Annotated[str, Field(max_length=100)] = "application/json"
    description: LongText = ""
    content_base64: Annotated[str, Field(description="The artefact's bytes, base64-encoded")]


class ArtefactPublic(Model):
    device_type: str
    model: str
    version: str
    ref: str
    sha256: Sha256
    size: int
    media_type: str
    description: str
    state: State
    created_at: UtcDatetime
    released_at: UtcDatetime | None = None
    deprecated_at: UtcDatetime | None = None
    href: Annotated[
        str,
        Field(
            description="Where its bytes are, relative to the API's root",
            examples=["device-types/servo/performance-models/afsm/versions/1.0.0/content"],
        ),
    ]


class ArtefactExport(ArtefactCreate):
    state: State = State.DRAFT
    sha256: Sha256 | None = None
    created_at: UtcDatetime | None = None
    released_at: UtcDatetime | None = None
    deprecated_at: UtcDatetime | None = None


class DeviceTypeVersionExport(DeviceTypeBase):
    version: Version
    state: State = State.DRAFT
    created_at: UtcDatetime | None = None
    released_at: UtcDatetime | None = None
    deprecated_at: UtcDatetime | None = None


class DeviceTypeExport(Model):
    """One device type as exported: its versions and its artefacts, so an import is whole."""

    name: Slug
    versions: list[DeviceTypeVersionExport] = Field(default_factory=list)
    performance_models: list[ArtefactExport] = Field(default_factory=list)


def artefact_content_uri(device_type: str, model: str, version: str) -> str:
    """Where an artefact's bytes are, relative to the API's root (as lom.files.node_file_uri
    names a node's file)."""
    return f"device-types/{device_type}/performance-models/{model}/versions/{version}/content"
