"""Turning a node document into rows, and rows back into a document.

Both the one-node write path and the bulk import build rows here, so the two
cannot drift apart; :func:`document_from_rows` is the inverse, used to check
that the cached document says what the rows say.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping, Sequence
from datetime import datetime
from typing import Any, TypeVar, cast

import orjson
from sqlalchemy import Table, bindparam, delete, func, insert, select
from sqlalchemy.orm import Session
from sqlalchemy.sql.compiler import SQLCompiler

from lom.features import Tag
from lom.node import NodeCreate, NodePublic
from storage import orm

CHILD_TABLES: dict[str, tuple[tuple[type[orm.Base], str], ...]] = {
    "control": ((orm.Connection, "node_pk"), (orm.NetworkVariable, "node_pk")),
    "static_features": ((orm.StaticFeature, "node_pk"),),
    "dynamic_features": ((orm.Tag, "node_pk"),),
    "adjacency": ((orm.Edge, "src_pk"),),
}
"""Models whose content lives (partly) in child rows: their tables, keyed by the node's pk.

Connections hang off variables, so they are deleted first and inserted last
(:data:`CHILD_ORDER`)."""

CHILD_MODELS = tuple(CHILD_TABLES)

CHILD_ORDER: tuple[type[orm.Base], ...] = (
    orm.StaticFeature,
    orm.Tag,
    orm.NetworkVariable,
    orm.Connection,
    orm.Edge,
)
"""Child tables in the order their rows may be inserted."""

MODEL_OF: dict[type[orm.Base], str] = {
    table: model for model, tables in CHILD_TABLES.items() for table, _ in tables
}


def name_key(name: str) -> str:
    return name.casefold()


LOM_KEY = b',"lom":'


def render(node: NodePublic) -> tuple[bytes, int]:
    """The node's JSON document as ``GET /nodes/{id}`` returns it, and where its LOM starts.

    ``lom`` is the document's last key, so ``document[offset:-1]`` is exactly
    what ``GET /nodes/{id}/lom`` returns, with no parsing on the read path.
    The first ``,"lom":`` is that key: inside strings every quote is escaped,
    and no key before it is named ``lom``.
    """
    document = node.model_dump_json().encode()
    return document, lom_offset(document)


def render_edited(document: dict[str, Any]) -> tuple[bytes, int]:
    """A stored document edited in place (its values coerced already: storage.nodes.live), written
    as :func:`render` writes a validated node, byte for byte, and where its LOM starts.

    orjson and pydantic's serialiser write JSON alike (compact, keys in their
    order, shortest floats, UTF-8 unescaped): tests/storage/nodes/test_rows.py holds
    them to the same bytes."""
    rendered = orjson.dumps(document)
    return rendered, lom_offset(rendered)


def lom_offset(document: bytes) -> int:
    """Where the LOM starts in a document :func:`render` wrote."""
    return document.index(LOM_KEY) + len(LOM_KEY)


CHUNK = 5000
"""Rows per statement: well under SQLite's 32,766 bound parameters."""

T = TypeVar("T")


def chunks(items: Sequence[T], size: int = CHUNK) -> Iterator[Sequence[T]]:
    for start in range(0, len(items), size):
        yield items[start : start + size]


def table_of(model: type[orm.Base]) -> Table:
    """The Core table behind an ORM class (for bulk statements that skip the ORM)."""
    return cast(Table, model.__table__)


def allocate_pks(session: Session, model: type[orm.Base], count: int) -> list[int]:
    """``count`` fresh primary keys for ``model``, so a bulk insert needs no RETURNING.

    PostgreSQL hands them out from the column's sequence, which concurrent
    writers share; SQLite has one writer at a time (BEGIN IMMEDIATE), so the
    keys after the largest one are free until this transaction ends.
    """
    if count == 0:
        return []
    table = table_of(model)
    if session.get_bind().dialect.name == "postgresql":
        sequence = func.pg_get_serial_sequence(table.name, "pk")
        found = session.execute(
            select(func.nextval(sequence)).select_from(func.generate_series(1, count))
        ).scalars()
        return sorted(int(pk) for pk in found)
    start = int(session.scalar(select(func.coalesce(func.max(table.c.pk), 0))) or 0) + 1
    return list(range(start, start + count))


def insert_rows(session: Session, model: type[orm.Base], values: Sequence[dict[str, Any]]) -> None:
    """Insert many rows with the driver's executemany.

    The statement is a Core insert on the ORM's table, compiled once for the
    session's dialect; the values go through the columns' own bind processors
    (the JSON serialiser, the UTC datetime type), exactly as a Core insert
    would prepare them, but without compiling parameters row by row: for the
    900,000 rows of bench/import.py that saved about 10 s.  Every row must
    have the keys of the first.
    """
    if not values:
        return
    table = table_of(model)
    connection = session.connection()
    dialect = connection.dialect
    names = list(values[0])
    # inline: no RETURNING of the keys, which the caller gave or does not need
    statement = insert(table).inline().values({name: bindparam(name) for name in names})
    compiled = statement.compile(dialect=dialect)
    assert isinstance(compiled, SQLCompiler)
    sql = str(compiled)
    order = compiled.positiontup  # SQLite's ? marks in order; None for psycopg's named ones
    pairs = [
        (name, table.c[name].type.dialect_impl(dialect).bind_processor(dialect))
        for name in (order or names)
    ]
    for chunk in chunks(values):
        prepared = [
            {name: row[name] if process is None else process(row[name]) for name, process in pairs}
            for row in chunk
        ]
        connection.exec_driver_sql(
            sql, prepared if order is None else [tuple(row.values()) for row in prepared]
        )


VERSION_COLUMNS = ("revision", "rendered_revision", "updated_at")
"""A node's columns kept in ``node_versions``, apart from its wide row."""


def split_version(row: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """A node's columns as one dict (``pk`` among them) as its ``nodes`` row and its
    ``node_versions`` row."""
    node = {k: v for k, v in row.items() if k not in VERSION_COLUMNS}
    return node, {"node_pk": row["pk"], **{k: row[k] for k in VERSION_COLUMNS}}


def insert_nodes(session: Session, values: Sequence[Mapping[str, Any]]) -> None:
    """Insert nodes given as dicts of all their columns, pks given (:func:`allocate_pks`),
    into both of their tables."""
    split = [split_version(row) for row in values]
    insert_rows(session, orm.Node, [node for node, _ in split])
    insert_rows(session, orm.NodeVersion, [version for _, version in split])


def lom_slice(document: bytes, offset: int) -> bytes:
    return document[offset:-1]


def node_columns(node: NodeCreate) -> dict[str, Any]:
    """Columns of the ``nodes`` row, except pk, revision, timestamps and document."""
    loc = node.location
    control = node.lom.control.model_dump(mode="json")
    for block in blocks_of(control):
        block.pop("network_variables", None)
    return {
        "id": node.id,
        "neuron_id": node.neuron_id,
        "name": node.name,
        "name_key": name_key(node.name),
        "kind": node.kind,
        "device_type": node.device_type,
        "device_type_version": node.device_type_version,
        "site": loc.site,
        "building": loc.building,
        "floor": loc.floor,
        "room": loc.room,
        "x": loc.x,
        "y": loc.y,
        "z": loc.z,
        "performance": node.lom.performance.model_dump(mode="json"),
        "perf_ref": reference.ref if (reference := node.lom.performance.reference) else None,
        "control": control,
        "localisation": node.lom.localisation.model_dump(mode="json"),
        "in_service": node.in_service,
    }


def blocks_of(control: dict[str, Any]) -> list[dict[str, Any]]:
    """The node object (if any) and the blocks of a dumped control model."""
    blocks: list[dict[str, Any]] = list(control["blocks"])
    return [control["node_object"], *blocks] if control.get("node_object") else blocks


def edge_rows(node: NodeCreate, node_pk: int) -> list[dict[str, Any]]:
    return [
        {
            "src_pk": node_pk,
            "position": i,
            "dst_id": e.to,
            "difficulty": e.difficulty,
            "kind": e.kind,
            "step_free": bool(e.step_free),
            "direction": e.direction,
            "label": e.label,
        }
        for i, e in enumerate(node.lom.adjacency.edges)
    ]


def feature_rows(node: NodeCreate, node_pk: int) -> list[dict[str, Any]]:
    rows = []
    for i, f in enumerate(node.lom.static_features.features):
        x, y, z = f.position if f.position is not None else (None, None, None)
        rows.append(
            {
                "guid": f.guid,
                "node_pk": node_pk,
                "position": i,
                "kind": f.kind,
                "label": f.label,
                "x": x,
                "y": y,
                "z": z,
            }
        )
    return rows


def tag_rows(node: NodeCreate, node_pk: int) -> list[dict[str, Any]]:
    return [
        {
            "tag": t.tag,
            "node_pk": node_pk,
            "position": i,
            "kind": t.kind,
            "label": t.label,
            "reader": t.reader,
            "last_seen": t.last_seen,
        }
        for i, t in enumerate(node.lom.dynamic_features.tags)
    ]


def child_rows(node: NodeCreate, node_pk: int) -> dict[type[orm.Base], list[dict[str, Any]]]:
    """Every child row of the node, by table."""
    variables, links = variable_rows(node, node_pk)
    return {
        orm.StaticFeature: feature_rows(node, node_pk),
        orm.Tag: tag_rows(node, node_pk),
        orm.NetworkVariable: variables,
        orm.Connection: links,
        orm.Edge: edge_rows(node, node_pk),
    }


def delete_children(session: Session, changed: Mapping[str, Sequence[int]]) -> None:
    """Delete the child rows of each model in ``changed`` for the nodes with those pks."""
    for model, pks in changed.items():
        for table, key in CHILD_TABLES[model]:
            core = table_of(table)
            for chunk in chunks(pks):
                session.execute(delete(core).where(core.c[key].in_(chunk)))


def sighting_rows(node_id: str, tags: Iterable[Tag], now: datetime) -> list[dict[str, Any]]:
    """Sightings of ``tags`` in node ``node_id``'s domain (seen ``now`` if not said when)."""
    return [
        {"tag": t.tag, "node_id": node_id, "reader": t.reader, "seen_at": t.last_seen or now}
        for t in tags
    ]


def variable_rows(
    node: NodeCreate, node_pk: int
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Rows of the node's network variables and of their connections."""
    variables = []
    links = []
    position = 0
    for block in node.lom.control.all_blocks():
        for nv in block.network_variables:
            variables.append(
                {
                    "node_pk": node_pk,
                    "position": position,
                    "block": block.name,
                    "name": nv.name,
                    "direction": nv.direction,
                    "type": nv.type,
                    "type_number": nv.type_number,
                    "value": nv.value,
                    "updated_at": nv.updated_at,
                    "service": nv.service,
                    "description": nv.description,
                }
            )
            links += [
                {
                    "node_pk": node_pk,
                    "source_nv": nv.name,
                    "position": k,
                    "target_node": c.node,
                    "target_nv": c.nv,
                }
                for k, c in enumerate(nv.connections)
            ]
            position += 1
    return variables, links


def document_from_rows(session: Session, node: orm.Node) -> dict[str, Any]:
    """Rebuild the node's document from its rows alone (the cache is not read)."""
    variables = session.scalars(
        select(orm.NetworkVariable)
        .where(orm.NetworkVariable.node_pk == node.pk)
        .order_by(orm.NetworkVariable.position)
    ).all()
    links: dict[str, list[dict[str, str]]] = {}
    for link in session.scalars(
        select(orm.Connection)
        .where(orm.Connection.node_pk == node.pk)
        .order_by(orm.Connection.source_nv, orm.Connection.position)
    ):
        links.setdefault(link.source_nv, []).append(
            {"node": link.target_node, "nv": link.target_nv}
        )
    by_block: dict[str, list[dict[str, Any]]] = {}
    for nv in variables:
        by_block.setdefault(nv.block, []).append(
            {
                "name": nv.name,
                "direction": nv.direction,
                "type": nv.type,
                "type_number": nv.type_number,
                "value": nv.value,
                "updated_at": _iso(nv.updated_at),
                "service": nv.service,
                "connections": links.get(nv.name, []),
                "description": nv.description,
            }
        )
    control = dict(node.control)
    for block in blocks_of(control):
        block["network_variables"] = by_block.get(block["name"], [])
    edges = [
        {
            "to": e.dst_id,
            "difficulty": e.difficulty,
            "kind": e.kind,
            "step_free": e.step_free,
            "direction": e.direction,
            "label": e.label,
        }
        for e in node.edges
    ]
    features = [
        {
            "guid": f.guid,
            "kind": f.kind,
            "label": f.label,
            "position": None if f.x is None else [f.x, f.y, f.z],
        }
        for f in node.features
    ]
    tags = [
        {
            "tag": t.tag,
            "kind": t.kind,
            "label": t.label,
            "reader": t.reader,
            "last_seen": _iso(t.last_seen),
        }
        for t in node.tags
    ]
    doc = {
        "id": node.id,
        "neuron_id": node.neuron_id,
        "name": node.name,
        "kind": node.kind,
        "device_type": node.device_type,
        "device_type_version": node.device_type_version,
        "location": {
            "site": node.site,
            "building": node.building,
            "floor": node.floor,
            "room": node.room,
            "x": node.x,
            "y": node.y,
            "z": node.z,
        },
        "in_service": node.in_service,
        "revision": node.version.revision,
        "created_at": node.created_at,
        "updated_at": node.version.updated_at,
        "lom": {
            "performance": node.performance,
            "control": control,
            "localisation": node.localisation,
            "static_features": {"features": features},
            "dynamic_features": {"tags": tags},
            "adjacency": {"edges": edges},
        },
    }
    return NodePublic.model_validate(doc).model_dump(mode="json")


def _iso(value: datetime | None) -> str | None:
    return None if value is None else value.isoformat()
