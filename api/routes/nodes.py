"""Nodes: list, create, read, replace, merge-patch, delete, history."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Body, Query, Request, Response
from pydantic import AwareDatetime

from api import document_responses
from api.auth import ADMIN, READ, WRITE, CallerDep
from api.deps import (
    Cursor,
    DocumentsDep,
    IfMatchDep,
    IfNoneMatchDep,
    NodePageSize,
    PageSize,
    SessionDep,
)
from api.media import JSON_ONLY, MERGE_PATCH, MERGE_PATCH_ONLY
from api.openapi import component
from api.responses import document, page
from api.routes import links, location, resource_router
from lom.errors import Invalid
from lom.node import HistoryPage, NodeCreate, NodePage, NodePublic, NodeUpdate
from lom.types import NO_NUL, NodeId
from storage import nodes
from storage.nodes import rows

router = resource_router(prefix="/nodes", tags=["nodes"])

NodeIdPath = Annotated[NodeId, "node id"]
DOCUMENT: dict[int | str, dict[str, Any]] = {
    200: {"model": NodePublic, "description": "The node with its whole LOM"}
}


@router.get("", response_model=NodePage, dependencies=[READ, *JSON_ONLY])
def list_nodes(
    request: Request,
    session: SessionDep,
    caller: CallerDep,
    limit: NodePageSize,
    cursor: Cursor = None,
    device_type: Annotated[str | None, Query(max_length=64, pattern=NO_NUL)] = None,
    device_type_version: Annotated[str | None, Query(max_length=64, pattern=NO_NUL)] = None,
    kind: Annotated[str | None, Query(max_length=64, pattern=NO_NUL)] = None,
    site: Annotated[str | None, Query(max_length=200, pattern=NO_NUL)] = None,
    building: Annotated[str | None, Query(max_length=200, pattern=NO_NUL)] = None,
    floor: Annotated[str | None, Query(max_length=200, pattern=NO_NUL)] = None,
    room: Annotated[str | None, Query(max_length=200, pattern=NO_NUL)] = None,
    name_prefix: Annotated[str | None, Query(max_length=200, pattern=NO_NUL)] = None,
) -> Response:
    """Nodes ordered by id, a page at a time."""
    filters = nodes.NodeFilters(
        device_type=device_type,
        device_type_version=device_type_version,
        kind=kind,
        site=site,
        building=building,
        floor=floor,
        room=room,
        name_prefix=name_prefix,
        reach=caller.reach,
    )
    return page(request, nodes.list_nodes(session, filters, limit=limit, cursor=cursor))


CREATED: dict[int | str, dict[str, Any]] = {
    201: {
        **DOCUMENT[200],
        "links": links(
            "node_id",
            "getNode",
            "patchNode",
            "replaceNode",
            "getNodeHistory",
            "getLom",
            "listVariables",
            "listFiles",
            "deleteNode",
        ),
    }
}


@router.post("", status_code=201, responses=CREATED, dependencies=[WRITE, *JSON_ONLY])
def create_node(
    request: Request, session: SessionDep, node: NodeCreate, caller: CallerDep
) -> Response:
    """Create a node; LOM models left out come from its device type's template."""
    public = nodes.create_node(session, node, actor=caller)
    body, _ = rows.render(public)
    tag = nodes.etag(public.revision, public.created_at)
    where = location(request, "get_node", node_id=public.id)
    return document(body, tag, status=201, headers={"Location": where})


@router.get("/{node_id}", responses=DOCUMENT, dependencies=[READ, *JSON_ONLY])
async def get_node(
    documents: DocumentsDep, node_id: NodeIdPath, if_none_match: IfNoneMatchDep
) -> Response:
    """The node and its whole LOM."""
    return await document_responses.respond(documents, node_id, if_none_match, "node")


@router.put("/{node_id}", responses=DOCUMENT, dependencies=[WRITE, *JSON_ONLY])
def replace_node(
    session: SessionDep,
    node_id: NodeIdPath,
    node: NodeCreate,
    if_match: IfMatchDep,
    caller: CallerDep,
) -> Response:
    """Replace the node with the document given (the shape GET returns)."""
    return _written(nodes.replace_node(session, node_id, node, if_match=if_match, actor=caller))


@router.patch(
    "/{node_id}",
    responses=DOCUMENT,
    dependencies=[WRITE, *JSON_ONLY, *MERGE_PATCH_ONLY],
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {MERGE_PATCH: {"schema": component(NodeUpdate)}},
        }
    },
)
def patch_node(
    session: SessionDep,
    node_id: NodeIdPath,
    if_match: IfMatchDep,
    patch: Annotated[dict[str, Any], Body(media_type=MERGE_PATCH)],
    caller: CallerDep,
) -> Response:
    """Change part of the node with a JSON merge patch (RFC 7396)."""
    return _written(nodes.patch_node(session, node_id, patch, if_match=if_match, actor=caller))


@router.delete("/{node_id}", status_code=204, dependencies=[ADMIN, *JSON_ONLY])
def delete_node(
    session: SessionDep,
    node_id: NodeIdPath,
    if_match: IfMatchDep,
    caller: CallerDep,
    detach: Annotated[bool, Query(description="Also remove edges and connections to it")] = False,
) -> Response:
    """Delete the node; refused while other nodes point to it, unless ``detach``."""
    nodes.delete_node(session, node_id, if_match=if_match, detach=detach, actor=caller)
    return Response(status_code=204)


@router.get("/{node_id}/history", response_model=HistoryPage, dependencies=[READ, *JSON_ONLY])
def get_node_history(
    request: Request,
    session: SessionDep,
    limit: PageSize,
    node_id: NodeIdPath,
    cursor: Cursor = None,
    since: Annotated[
        AwareDatetime | None, Query(alias="from", description="Entries made at or after this")
    ] = None,
    until: Annotated[
        AwareDatetime | None, Query(alias="to", description="Entries made before this")
    ] = None,
) -> Response:
    """Every revision of the node made by a model edit, oldest first, with the merge patch
    that made it; ``from`` and ``to`` keep those made in ``[from, to)``.  (Values move the
    revision without an entry: they are in each variable's series.)"""
    if since is not None and until is not None and since > until:
        raise Invalid("from is after to", loc=("from",), part="query")
    found = nodes.history(session, node_id, cursor=cursor, limit=limit, since=since, until=until)
    return page(request, found)


def _written(public: NodePublic) -> Response:
    body, _ = rows.render(public)
    return document(body, nodes.etag(public.revision, public.created_at))
