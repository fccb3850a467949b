"""Network variables: reading them, and writing inputs the way the network would.

A write to an input variable is a control action (an ARIADNE user switching
a light).  The value is checked against the variable's standard type, and
then passed along the variable's connections, hop by hop, each target being
updated as if the network had delivered it.
"""

from __future__ import annotations

import json
from collections import deque
from collections.abc import Mapping
from typing import Any

from sqlalchemy.orm import Session

from lom import snvt
from lom.access import SYSTEM, Principal
from lom.errors import Forbidden, Invalid, NotFound, ReadOnly
from lom.node import NodeCreate
from storage import events, nodes
from storage.events import WriteSource
from storage.nodes import rows
from storage.types import utcnow

MAX_HOPS = 64
"""A connection chain longer than this is a wiring mistake, not a design."""


def list_variables(session: Session, node_id: str) -> tuple[list[dict[str, Any]], str]:
    found_document = nodes.document(session, node_id)
    control = json.loads(found_document.body)["lom"]["control"]
    found = [
        {**nv, "block": block["name"]}
        for block in rows.blocks_of(control)
        for nv in block["network_variables"]
    ]
    return found, found_document.etag


def get_variable(session: Session, node_id: str, name: str) -> tuple[dict[str, Any], str]:
    found, tag = list_variables(session, node_id)
    for nv in found:
        if nv["name"] == name:
            return nv, tag
    raise NotFound(f"node {node_id!r} has no network variable {name!r}", loc=("name",))


def write_input(
    session: Session,
    node_id: str,
    name: str,
    value: Any,
    *,
    if_match: frozenset[str] | None,
    actor: Principal,
    source: WriteSource,
) -> tuple[dict[str, Any], str]:
    """Set input ``name`` of ``node_id`` and deliver it along its connections.

    Returns the variable as stored, with the variables the value reached, and
    the node's new ETag.  ``actor`` writes every node the value reaches: a
    limited one whose value would leave its reach is refused, and nothing is
    written.  ``source`` is how the value came, as the ``nv`` events (and the
    MQTT bridge's republished values) say.
    """
    nv, _ = get_variable(session, node_id, name)
    if nv["direction"] != "in":
        raise ReadOnly(
            f"{name} is an output of {node_id!r}; only the node itself updates it", loc=("name",)
        )
    checked = _checked(nv, value, ("value",))
    stored_nv, tag = _set_values(
        session, node_id, {name: checked}, if_match=if_match, actor=actor, source=source
    )[name]
    delivered = _deliver(
        session, node_id, name, stored_nv["connections"], checked, actor, source=source
    )
    return {**stored_nv, "delivered_to": delivered}, tag


def report_outputs(
    session: Session, node_id: str, values: Mapping[str, Any], *, source: WriteSource
) -> str:
    """The node reports new values of its outputs (a servo's position, a sensor's reading).

    Each is checked against its type, the node is saved once, and each value
    is delivered along its output's connections as the network would.
    Returns the node's new ETag.
    """
    found, _ = list_variables(session, node_id)
    by_name = {nv["name"]: nv for nv in found}
    checked = {}
    for name, value in values.items():
        nv = by_name.get(name)
        if nv is None:
            raise NotFound(f"node {node_id!r} has no network variable {name!r}", loc=(name,))
        if nv["direction"] != "out":
            raise ReadOnly(f"{name} is an input; the network writes it", loc=(name,))
        checked[name] = _checked(nv, value, (name,))
    if checked:
        written = _set_values(session, node_id, checked, if_match=None, actor=SYSTEM, source=source)
        for name, (stored_nv, _) in written.items():
            _deliver(
                session,
                node_id,
                name,
                stored_nv["connections"],
                checked[name],
                SYSTEM,
                source=source,
            )
    # read last: a connection may lead back to this node
    return nodes.find(session, node_id).etag


def _checked(nv: Mapping[str, Any], value: Any, loc: tuple[str, ...]) -> Any:
    standard = snvt.lookup(nv["type"])
    return standard.coerce(value, loc=loc) if standard is not None else value


def _deliver(
    session: Session,
    node_id: str,
    name: str,
    links: list[dict[str, str]],
    value: Any,
    actor: Principal,
    *,
    source: WriteSource,
) -> list[dict[str, str]]:
    """Pass ``value`` hop by hop along the connections from ``node_id``/``name``.

    Each hop is a write of its target by ``actor``: one it does not reach
    refuses the whole write (the caller sees its own connections, so naming
    the target tells it nothing new).
    """
    delivered: list[dict[str, str]] = []
    queue = deque((link["node"], link["nv"], 1) for link in links)
    seen: set[tuple[str, str]] = {(node_id, name)}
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
        if actor.limited and not nodes.reachable(session, actor, target_node):
            raise Forbidden(
                f"the value would be delivered along a connection to {target_node}/{target_nv}, "
                "which this token does not reach",
                loc=("value",),
            )
        written, _ = _set_values(
            session, target_node, {target_nv: value}, if_match=None, actor=actor, source=source
        )[target_nv]
        delivered.append({"node": target_node, "nv": target_nv})
        for link in written["connections"]:
            queue.append((link["node"], link["nv"], hops + 1))
    return delivered


def _set_values(
    session: Session,
    node_id: str,
    values: Mapping[str, Any],
    *,
    if_match: frozenset[str] | None,
    actor: Principal,
    source: WriteSource,
) -> dict[str, tuple[dict[str, Any], str]]:
    """Set variables of one node in one save: each as stored, with the node's new ETag."""
    stored = nodes.lock_for_write(session, node_id, if_match)
    nodes.check_precondition(stored, if_match, None)
    content = nodes.editable(stored.doc())
    now = utcnow().isoformat()
    missing = set(values)
    for block in rows.blocks_of(content["lom"]["control"]):
        for nv in block["network_variables"]:
            if nv["name"] in values:
                nv["value"], nv["updated_at"] = values[nv["name"]], now
                missing.discard(nv["name"])
    if missing:
        name = sorted(missing)[0]
        raise NotFound(f"node {node_id!r} has no network variable {name!r}", loc=("name",))
    public = nodes.save(
        session, stored, NodeCreate.model_validate(content), actor=actor, label="control"
    )
    events.emit(
        session,
        events.node_topic(node_id),
        "nv",
        {"node": node_id, "values": {node_id: dict(values)}, "source": source},
    )
    tag = nodes.etag(public.revision, public.created_at)
    out = {}
    for nv in public.lom.control.variables():
        if nv.name in values:
            out[nv.name] = (
                {**nv.model_dump(mode="json"), "block": _block_of(public, nv.name)},
                tag,
            )
    return out


def _block_of(public: Any, name: str) -> str:
    for block in public.lom.control.all_blocks():
        if any(nv.name == name for nv in block.network_variables):
            return str(block.name)
    return ""
