"""Static features by guid or kind; tagged people and things, and where they are."""

from __future__ import annotations

from typing import Annotated

from fastapi import Query, Request, Response

from api.auth import READ, CallerDep
from api.deps import Cursor, PageSize, SessionDep
from api.responses import next_link, page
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
from storage.nodes import features

router = resource_router(prefix="/features", tags=["features"])


@router.get("/static", response_model=FeaturePage, dependencies=[READ])
def list_static_features(
    request: Request,
    session: SessionDep,
    caller: CallerDep,
    limit: PageSize,
    kind: Annotated[Slug | None, Query()] = None,
    cursor: Cursor = None,
) -> Response:
    """Static features in guid order, optionally of one kind (telephone, door, lift ...)."""
    found = features.static_features(
        session, kind=kind, cursor=cursor, limit=limit, reach=caller.reach
    )
    return page(request, found)


@router.get("/static/{guid}", dependencies=[READ])
def get_static_feature(session: SessionDep, caller: CallerDep, guid: Guid) -> LocatedFeature:
    """A static feature by its globally unique id, with the node that holds it."""
    return features.static_feature(session, guid, reach=caller.reach)


@router.get("/dynamic", dependencies=[READ])
def find_dynamic_features(
    request: Request,
    response: Response,
    session: SessionDep,
    caller: CallerDep,
    limit: PageSize,
    tag: Annotated[TagId | None, Query(description="Which node's domain holds this tag")] = None,
    kind: Annotated[TagKind | None, Query()] = None,
    cursor: Cursor = None,
) -> LocatedTag | TagPage:
    """With ``tag``: the node that holds it now and its latest sightings; else all tags, in
    tag order, a page at a time."""
    if tag is not None:
        return features.tag_location(session, tag, sightings=10, reach=caller.reach)
    found = features.tags(session, kind=kind, cursor=cursor, limit=limit, reach=caller.reach)
    response.headers.update(next_link(request, found))
    return found


@router.get("/dynamic/{tag}/sightings", response_model=SightingPage, dependencies=[READ])
def list_sightings(
    request: Request,
    session: SessionDep,
    caller: CallerDep,
    tag: TagId,
    limit: PageSize,
    cursor: Cursor = None,
) -> Response:
    """Where the tag has been seen, newest first (a limited caller: in its nodes only)."""
    found = features.tag_sightings(session, tag, limit=limit, cursor=cursor, reach=caller.reach)
    return page(request, found)
