"""Live network-variable values from a simulation: many nodes, a few values each, 25 times a second.

``storage.nodes.variables`` validates and saves a whole node for each write, with
its history: some 8 ms a node, and a robot's seven nodes at 25 Hz would
take more than the machine has.  Here only the values change.  Each is
coerced by its standard type, so the document stays valid without being
validated again.  The stored document is edited in place and the
variables' rows updated.  The node's revision moves (so ETags, scenes and
caches see the change), but live values are not entered in the node's
history: a walking robot would fill it with thousands of entries a minute.
"""

from __future__ import annotations

from collections.abc import Mapping
from datetime import datetime
from typing import Any, cast

import orjson
from sqlalchemy import Table, bindparam, select, update
from sqlalchemy.orm import Session

from lom import snvt
from lom.errors import NotFound, PreconditionFailed
from storage import nodes, orm
from storage.nodes import rows
from storage.types import json_datetime

_NODES = cast(Table, orm.Node.__table__)
_VARIABLES = cast(Table, orm.NetworkVariable.__table__)
# Core statements built once: composing a statement per node cost more than the writes
_LOCK = (
    select(_NODES.c.pk, _NODES.c.id, _NODES.c.revision, _NODES.c.created_at, _NODES.c.document)
    .where(_NODES.c.id.in_(bindparam("ids", expanding=True)))
    .order_by(_NODES.c.id)
    .with_for_update()
)
_NODE_UPDATE = (
    update(_NODES)
    .where(_NODES.c.pk == bindparam("p"), _NODES.c.revision == bindparam("r"))
    .values(
        revision=bindparam("nr"),
        updated_at=bindparam("u"),
        document=bindparam("d"),
        lom_offset=bindparam("o"),
    )
)
_VARIABLE_UPDATE = (
    update(_VARIABLES)
    .where(_VARIABLES.c.node_pk == bindparam("p"), _VARIABLES.c.name == bindparam("n"))
    .values(value=bindparam("v"), updated_at=bindparam("u"))
)


def write_values(
    session: Session, values: Mapping[str, Mapping[str, Any]], at: datetime
) -> dict[str, str]:
    """Set ``values[node][variable]`` (inputs or outputs) as of ``at``; the nodes' new ETags."""
    if not values:
        return {}
    stamp = json_datetime(at)
    # locked in id order, as every writer of several nodes must, so two never deadlock
    found = session.execute(_LOCK, {"ids": list(values)}).all()
    if len(found) != len(values):
        missing = sorted(set(values) - {row.id for row in found})
        raise NotFound(f"no node {missing[0]!r}", loc=("node",))
    tags = {}
    node_rows = []
    variable_rows = []
    for pk, node_id, revision, created_at, document in found:
        wanted = values[node_id]
        doc = orjson.loads(document)
        left = set(wanted)
        for block in rows.blocks_of(doc["lom"]["control"]):
            for nv in block.get("network_variables", ()):
                name = nv["name"]
                if name in wanted:
                    standard = snvt.lookup(nv["type"])
                    value = wanted[name]
                    if standard is not None:
                        value = standard.coerce(value, loc=(node_id, name))
                    nv["value"], nv["updated_at"] = value, stamp
                    variable_rows.append({"p": pk, "n": name, "v": value, "u": at})
                    left.discard(name)
        if left:
            name = sorted(left)[0]
            raise NotFound(f"node {node_id!r} has no network variable {name!r}", loc=(node_id,))
        doc["revision"], doc["updated_at"] = revision + 1, stamp
        rendered, offset = rows.render_edited(doc)
        node_rows.append(
            {"p": pk, "r": revision, "nr": revision + 1, "u": at, "d": rendered, "o": offset}
        )
        tags[node_id] = nodes.etag(revision + 1, created_at)
    done = session.execute(_NODE_UPDATE, node_rows)
    if done.rowcount not in (-1, len(node_rows)):  # type: ignore[attr-defined]
        raise PreconditionFailed("a node changed while its values were written")
    session.execute(_VARIABLE_UPDATE, variable_rows)
    return tags


def stored_values(session: Session, wanted: list[tuple[str, str]]) -> list[tuple[int, Any]]:
    """The stored values of the ``(node, variable)`` pairs ``wanted``: ``(index, value)``
    pairs, ``index`` into ``wanted``, for those that hold one."""
    if not wanted:
        return []
    position = {pair: i for i, pair in enumerate(wanted)}
    found = session.execute(
        select(_NODES.c.id, _VARIABLES.c.name, _VARIABLES.c.value)
        .join(_NODES, _NODES.c.pk == _VARIABLES.c.node_pk)
        .where(_NODES.c.id.in_(sorted({node for node, _ in wanted})))
    )
    return [
        (position[(node, name)], value)
        for node, name, value in found
        if (node, name) in position and value is not None
    ]
