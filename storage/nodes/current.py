"""Current values: a node's document as of its latest values, when the cached one is behind.

An ingest of values (storage.values) updates the variables' rows and moves
the node's revision, and leaves the cached document alone: rendering a node
for every value is what made values slow.  The document read
(:data:`storage.nodes.DOCUMENTS`) carries :data:`CURRENT_VALUES`, which is
NULL for a document that is up to date and, for one behind, the node's
variables as ``[name, value, updated_at]`` triples.  :func:`overlay` lays
them over the cached document, byte for byte what a refresh would store
(storage.values.refresh), so an ETag names one body whichever path made it.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any, cast

import orjson
from sqlalchemy import JSON, ColumnElement, FunctionElement, case, null, select
from sqlalchemy.ext.compiler import compiles
from sqlalchemy.sql.compiler import SQLCompiler

from lom import snvt
from storage import orm
from storage.nodes import rows
from storage.types import json_datetime

Current = list[tuple[str, Any, Any]]
"""A node's variables as ``(name, value, updated_at)``; the time as the database wrote it."""


class _ValueTriples(FunctionElement[Any]):
    """An aggregate of ``(name, value, updated_at)`` rows as one JSON array of triples."""

    type = JSON()
    name = "value_triples"
    inherit_cache = True


@compiles(_ValueTriples, "postgresql")
def _postgresql(element: _ValueTriples, compiler: SQLCompiler, **kw: Any) -> str:
    return f"json_agg(json_build_array({compiler.process(element.clauses, **kw)}))"


@compiles(_ValueTriples, "sqlite")
def _sqlite(element: _ValueTriples, compiler: SQLCompiler, **kw: Any) -> str:
    name, value, at = (compiler.process(c, **kw) for c in element.clauses)
    return f"json_group_array(json_array({name}, json({value}), {at}))"


_NV = orm.NetworkVariable
CURRENT_VALUES: ColumnElement[Any] = case(
    (
        orm.NodeVersion.rendered_revision != orm.NodeVersion.revision,
        select(_ValueTriples(_NV.name, _NV.value, _NV.updated_at))
        .where(_NV.node_pk == orm.Node.pk)
        .scalar_subquery(),
    ),
    else_=null(),
)
"""NULL when the node's cached document is up to date; else its variables' current values.
(Selected from :data:`storage.orm.VERSIONED`.)"""


def overlay(
    body: bytes, revision: int, updated_at: datetime, current: Current | str | bytes
) -> tuple[bytes, int]:
    """The document ``body`` at ``revision``, its variables set to ``current`` (as
    :data:`CURRENT_VALUES` read them: JSON text from a raw SQLite connection); and where
    its LOM starts."""
    triples = cast(Current, orjson.loads(current) if isinstance(current, str | bytes) else current)
    doc = orjson.loads(body)
    by_name = {name: (value, at) for name, value, at in triples}
    for block in rows.blocks_of(doc["lom"]["control"]):
        for nv in block.get("network_variables", ()):
            if (found := by_name.get(nv["name"])) is not None:
                value, at = found
                nv["value"] = snvt.as_stored(nv["type"], value)
                nv["updated_at"] = None if at is None else _stamp(at)
    doc["revision"], doc["updated_at"] = revision, json_datetime(updated_at)
    return rows.render_edited(doc)


def _stamp(at: Any) -> str:
    """A time as the database's JSON wrote it (PostgreSQL's ISO with an offset, SQLite's
    naive UTC text), as a stored document writes it."""
    moment = at if isinstance(at, datetime) else datetime.fromisoformat(str(at))
    moment = moment.replace(tzinfo=UTC) if moment.tzinfo is None else moment.astimezone(UTC)
    return json_datetime(moment)
