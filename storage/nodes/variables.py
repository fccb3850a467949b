"""Network variables: reading them, and setting an input the way the network would.

A write to an input variable is a control action (an ARIADNE user switching
a light).  It is a value like any other (storage.values): checked against
the variable's standard type, passed along the variable's connections, kept
in its series, and no edit of the node's model.
"""

from __future__ import annotations

import json
from datetime import timedelta
from typing import Any

from sqlalchemy.orm import Session

from lom.access import Principal
from lom.errors import NotFound
from storage import nodes, values
from storage.events import WriteSource
from storage.nodes import rows
from storage.types import utcnow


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
    max_future: timedelta,
) -> tuple[dict[str, Any], str]:
    """Set input ``name`` of ``node_id`` and deliver it along its connections.

    Returns the variable as it now reads, with the variables the value
    reached, and the node's new ETag.  ``actor`` writes every node the value
    reaches: a limited one whose value would leave its reach is refused, and
    nothing is written.  ``source`` is how the value came, as the ``nv``
    events (and the MQTT bridge's republished values) say.
    """
    if if_match is not None:
        nodes.check_precondition(nodes.lock_for_write(session, node_id, if_match), if_match, None)
    applied, tag = values.ingest_one(
        session,
        values.Value(node_id, name, value),
        actor=actor,
        direction="in",
        source=source,
        now=utcnow(),
        max_future=max_future,
    )
    written, _ = get_variable(session, node_id, name)
    delivered = [{"node": node, "nv": nv} for node, nv in applied.delivered_to]
    return {**written, "delivered_to": delivered}, tag
