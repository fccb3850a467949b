"""Static features by guid or kind; tagged people and things, and where they are."""

from __future__ import annotations

from typing import Annotated

from fastapi import Query

from api.auth import READ, CallerDep
from api.deps import PageSize, SessionDep
from api.routes import resource_router
from lom.features import (
    FeaturePage,
    LocatedFeature,
    LocatedTag,
    SightingPage,
    TagId,
    TagKind,
    TagPage,
)
from lom.types import Guid, Slug
from storage import features

router = resource_router(prefix="/features", tags=["features"])


@router.get("/static", dependencies=[READ])
def list_static_features(
    session: SessionDep,
    caller: CallerDep,
    limit: PageSize,
    kind: Annotated[Slug | None, Query()] = None,
    after: Annotated[Guid | None, Query(description="Continue after this guid")] = None,
) -> FeaturePage:
    """Static features, optionally of one kind (telephone, door, lift ...)."""
    return features.static_features(
        session, kind=kind, after=after, limit=limit, reach=caller.reach
    )


@router.get("/static/{guid}", dependencies=[READ])
def get_static_feature(session: SessionDep, caller: CallerDep, guid: Guid) -> LocatedFeature:
    """A static feature by its globally unique id, with the node that holds it."""
    return features.static_feature(session, guid, reach=caller.reach)


@router.get("/dynamic", dependencies=[READ])
def find_dynamic_features(
    session: SessionDep,
    caller: CallerDep,
    limit: PageSize,
    tag: Annotated[TagId | None, Query(description="Which node's domain holds this tag")] = None,
    kind: Annotated[TagKind | None, Query()] = None,
    after: Annotated[TagId | None, Query(description="Continue after this tag")] = None,
) -> LocatedTag | TagPage:
    """With ``tag``: the node that holds it now and its latest sightings; else all tags."""
    if tag is not None:
        return features.tag_location(session, tag, sightings=10, reach=caller.reach)
    return features.tags(session, kind=kind, after=after, limit=limit, reach=caller.reach)


@router.get("/dynamic/{tag}/sightings", dependencies=[READ])
def list_sightings(
    session: SessionDep, caller: CallerDep, tag: TagId, limit: PageSize
) -> SightingPage:
    """Where the tag has been seen, newest first (a limited caller: in its nodes only)."""
    return SightingPage(items=features.tag_sightings(session, tag, limit=limit, reach=caller.reach))
