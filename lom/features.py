"""Static and dynamic feature models.

Static features are unconnected things near a node (a door, a telephone),
each with a guid unique across the server.  Dynamic features are tagged
people, equipment and robots currently in the node's domain; a tag is in
exactly one domain at a time.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, StringConstraints

from lom.pages import Page
from lom.types import Guid, Label, Model, ShortText, Slug, UtcDatetime, Vec3

TagId = Annotated[
    str, StringConstraints(pattern=r"^[A-Za-z0-9](?:[A-Za-z0-9._:-]{0,62}[A-Za-z0-9])?$")
]
TagKind = Literal["person", "equipment", "robot"]


class StaticFeature(Model):
    guid: Guid
    kind: Annotated[Slug, Field(examples=["telephone", "door", "lift", "exit"])]
    label: Label
    position: Vec3 | None = None


class StaticFeatureModel(Model):
    features: Annotated[list[StaticFeature], Field(max_length=1024)] = Field(default_factory=list)


class Tag(Model):
    tag: TagId
    kind: TagKind
    label: Label | None = None
    reader: Annotated[ShortText | None, Field(description="Reader that saw the tag")] = None
    last_seen: UtcDatetime | None = None


class DynamicFeatureModel(Model):
    tags: Annotated[list[Tag], Field(max_length=4096)] = Field(default_factory=list)


class LocatedFeature(StaticFeature):
    node: Annotated[str, Field(description="Node whose LOM holds the feature")]


class Sighting(Model):
    node: str
    reader: str | None = None
    seen_at: UtcDatetime


class LocatedTag(Tag):
    node: Annotated[str, Field(description="Node whose domain holds the tag now")]
    sightings: list[Sighting] = Field(default_factory=list)


class FeaturePage(Page):
    items: list[LocatedFeature]


class TagPage(Page):
    items: list[LocatedTag]


class SightingPage(Page):
    items: list[Sighting]
