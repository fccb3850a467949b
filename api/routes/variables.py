"""Network variables of a node: read any, write inputs."""

from __future__ import annotations

from datetime import timedelta
from typing import Any

from fastapi import Response

from api.auth import READ, WRITE, CallerDep
from api.deps import IfMatchDep, IfNoneMatchDep, SessionDep, SettingsDep
from api.media import JSON_ONLY
from api.responses import json_body, matches, not_modified
from api.routes import resource_router
from lom.types import Identifier, Model, NodeId
from storage.nodes import variables

router = resource_router(prefix="/nodes/{node_id}/nv", tags=["network variables"])


class ValueWrite(Model):
    value: Any


@router.get("", dependencies=[READ, *JSON_ONLY])
def list_variables(session: SessionDep, node_id: NodeId, if_none_match: IfNoneMatchDep) -> Response:
    """Every network variable of the node, with the block that owns it."""
    found, tag = variables.list_variables(session, node_id)
    if matches(tag, if_none_match):
        return not_modified(tag)
    return json_body({"items": found}, tag)


@router.get("/{name}", dependencies=[READ, *JSON_ONLY])
def get_variable(
    session: SessionDep, node_id: NodeId, name: Identifier, if_none_match: IfNoneMatchDep
) -> Response:
    """One network variable: type, value and time of its last update."""
    found, tag = variables.get_variable(session, node_id, name)
    if matches(tag, if_none_match):
        return not_modified(tag)
    return json_body(found, tag)


@router.put("/{name}", dependencies=[WRITE, *JSON_ONLY])
def write_variable(
    session: SessionDep,
    node_id: NodeId,
    name: Identifier,
    body: ValueWrite,
    if_match: IfMatchDep,
    caller: CallerDep,
    settings: SettingsDep,
) -> Response:
    """Set an input variable; the value is checked against its type, passed along its
    connections and kept in its series (a value, not a model edit: no history entry).

    A simulation running the node gets it too (as an event, whichever process leads it), as
    a tool on its network would send it: writing a leg's ``nviGroundOvr`` induces a lesion."""
    written, tag = variables.write_input(
        session,
        node_id,
        name,
        body.value,
        if_match=if_match,
        actor=caller,
        source="rest",
        max_future=timedelta(seconds=settings.values_max_future_s),
    )
    return json_body(written, tag)
