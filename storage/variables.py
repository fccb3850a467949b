"""Network variables: reading them, and writing inputs the way the network would.

A write to an input variable is a control action (an ARIADNE user switching
a light).  The value is checked against the variable's standard type, and
then passed along the variable's connections, hop by hop, each target being
updated as if the network had delivered it.
"""

from __future__ import annotations

import json
from collections import deque
from typing import Any

from sqlalchemy.orm import Session

from lom import snvt
from lom.errors import Invalid, NotFound, ReadOnly
from lom.node import NodeCreate
from storage import nodes, rows
from storage.types import utcnow

MAX_HOPS = 64
"""A connection chain longer than this is a wiring mistake, not a design."""


def list_variables(session: Session, node_id: str) -> tuple[list[dict[str, Any]], str]:
    body, tag = nodes.get_document(session, node_id)
    control = json.loads(body)["lom"]["control"]
    found = [
        {**nv, "block": block["name"]}
        for block in rows.blocks_of(control)
        for nv in block["network_variables"]
    ]
    return found, tag


def get_variable(session: Session, node_id: str, name: str) -> tuple[dict[str, Any], str]:
    found, tag = list_variables(session, node_id)
    for nv in found:
        if nv["name"] == name:
            return nv, tag
    raise NotFound(f"node {node_id!r} has no network variable {name!r}", loc=("name",))


def write_input(
    session: Session, node_id: str, name: str, value: Any, *, if_match: frozenset[str] | None
) -> tuple[dict[str, Any], str]:
    """Set input ``name`` of ``node_id`` and deliver it along its connections.

    Returns the variable as stored, with the variables the value reached, and
    the node's new ETag.
    """
    nv, _ = get_variable(session, node_id, name)
    if nv["direction"] != "in":
        raise ReadOnly(
            f"{name} is an output of {node_id!r}; only the node itself updates it", loc=("name",)
        )
    standard = snvt.lookup(nv["type"])
    checked = standard.coerce(value, loc=("value",)) if standard is not None else value
    delivered: list[dict[str, str]] = []
    queue = deque([(node_id, name, 0)])
    seen: set[tuple[str, str]] = set()
    stored_nv: dict[str, Any] = {}
    tag = ""
    while queue:
        target_node, target_nv, hops = queue.popleft()
        if (target_node, target_nv) in seen:
            continue
        if hops > MAX_HOPS:
            raise Invalid(
                f"connections from {node_id}/{name} go deeper than {MAX_HOPS} hops",
                loc=("name",),
            )
        seen.add((target_node, target_nv))
        written, written_tag = _set_value(
            session, target_node, target_nv, checked, if_match=if_match if hops == 0 else None
        )
        if hops == 0:
            stored_nv, tag = written, written_tag
        else:
            delivered.append({"node": target_node, "nv": target_nv})
        for link in written["connections"]:
            queue.append((link["node"], link["nv"], hops + 1))
    return {**stored_nv, "delivered_to": delivered}, tag


def _set_value(
    session: Session, node_id: str, name: str, value: Any, *, if_match: frozenset[str] | None
) -> tuple[dict[str, Any], str]:
    stored = nodes.lock_for_write(session, node_id, if_match)
    nodes.check_precondition(stored, if_match, None)
    content = nodes.editable(stored.doc())
    now = utcnow()
    target: dict[str, Any] | None = None
    for block in rows.blocks_of(content["lom"]["control"]):
        for nv in block["network_variables"]:
            if nv["name"] == name:
                nv["value"], nv["updated_at"], target = value, now.isoformat(), nv
    if target is None:
        raise NotFound(f"node {node_id!r} has no network variable {name!r}", loc=("name",))
    public = nodes.save(session, stored, NodeCreate.model_validate(content), label="control")
    for nv in public.lom.control.variables():
        if nv.name == name:
            written = {**nv.model_dump(mode="json"), "block": _block_of(public, name)}
            return written, nodes.etag(public.revision, public.created_at)
    raise AssertionError("the variable just written is gone")


def _block_of(public: Any, name: str) -> str:
    for block in public.lom.control.all_blocks():
        if any(nv.name == name for nv in block.network_variables):
            return str(block.name)
    return ""
