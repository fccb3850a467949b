"""Import and export of whole sites: ``{"nodes": [...], "device_types": [...]}``.

Import is all or nothing: it runs in the caller's one transaction and any
broken rule raises before anything is committed.  New nodes are written in
bulk (rules checked against the bundle and the store together, rows built by
:mod:`storage.rows` exactly as for a single write); nodes that already exist
are replaced one by one through :func:`storage.nodes.save` when ``upsert``.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any, Literal, TypeVar

from sqlalchemy import insert, select
from sqlalchemy.orm import Session

from lom import merge_patch, rules
from lom.control import NEURON_NV_LIMIT
from lom.errors import Duplicate, Issue, LomError, UnresolvedReference
from lom.node import SERVER_FIELDS, NodeCreate, NodePublic
from lom.performance import VirtualReference
from lom.transfer import Bundle, ImportReport
from storage import nodes, orm, registry, rows
from storage.db import Database
from storage.types import utcnow

Mode = Literal["create", "upsert"]
CHUNK = 5000
"""Rows per statement: well under SQLite's 32,766 bound parameters."""

T = TypeVar("T")


def _chunks(items: Sequence[T], size: int = CHUNK) -> Iterator[Sequence[T]]:
    for start in range(0, len(items), size):
        yield items[start : start + size]


def import_bundle(
    session: Session,
    bundle: Bundle,
    *,
    mode: Mode = "create",
    progress: Callable[[int], None] | None = None,
) -> ImportReport:
    versions, artefacts = registry.import_all(session, bundle.device_types, loc=("device_types",))
    ids = _unique_ids(bundle.nodes)
    existing = _existing(session, orm.Node.id, list(ids))
    if mode == "create" and existing:
        first = min(ids[i] for i in existing)
        raise Duplicate(
            f"node {bundle.nodes[first].id!r} already exists",
            issues=[
                Issue(("nodes", ids[i], "id"), f"node {i!r} already exists")
                for i in sorted(existing, key=ids.__getitem__)
            ],
        )
    prepared = [
        _prepare(session, i, node, node.id in existing) for i, node in enumerate(bundle.nodes)
    ]
    fresh = [(i, node) for i, node in enumerate(prepared) if node.id not in existing]
    _check_bundle(session, prepared, ids, existing)
    edges = _insert_new(session, fresh, progress)
    for i, node in enumerate(prepared):
        if node.id in existing:
            try:
                stored = nodes.lock(session, node.id)
                nodes.save(session, stored, node)
            except LomError as exc:
                raise exc.at(("nodes", i)) from exc
            edges += len(node.lom.adjacency.edges)
            if progress:
                progress(1)
    return ImportReport(
        device_types=len(bundle.device_types),
        device_type_versions=versions,
        performance_models=artefacts,
        nodes_created=len(fresh),
        nodes_replaced=len(prepared) - len(fresh),
        edges=edges,
    )


def _unique_ids(items: Sequence[NodeCreate]) -> dict[str, int]:
    ids: dict[str, int] = {}
    issues = []
    for i, node in enumerate(items):
        if node.id in ids:
            issues.append(Issue(("nodes", i, "id"), f"node {node.id!r} appears twice"))
        ids.setdefault(node.id, i)
    if issues:
        raise Duplicate(issues[0].message, issues=issues)
    return ids


def _existing(session: Session, column: Any, values: list[Any]) -> set[Any]:
    found: set[Any] = set()
    for chunk in _chunks(values):
        found.update(session.scalars(select(column).where(column.in_(chunk))))
    return found


def _prepare(session: Session, i: int, node: NodeCreate, replacing: bool) -> NodeCreate:
    try:
        if not replacing:
            node = nodes.instantiate(session, node)
        limit = NEURON_NV_LIMIT
        if node.device_type is not None:
            limit = registry.find_for_node(
                session, node.device_type, node.device_type_version
            ).max_network_variables
        rules.check_node(node, nv_limit=limit)
    except LomError as exc:
        raise exc.at(("nodes", i)) from exc
    return node


def _check_bundle(
    session: Session, prepared: list[NodeCreate], ids: dict[str, int], existing: set[str]
) -> None:
    """Rules across nodes, for the bundle and the store together."""
    issues: list[Issue] = []
    dup: list[Issue] = []
    # neuron ids and guids: unique within the bundle and against nodes not being replaced
    seen_neuron: dict[str, int] = {}
    seen_guid: dict[str, int] = {}
    seen_tag: dict[str, int] = {}
    for i, node in enumerate(prepared):
        if node.neuron_id is not None:
            if node.neuron_id in seen_neuron:
                dup.append(
                    Issue(("nodes", i, "neuron_id"), f"neuron id {node.neuron_id} appears twice")
                )
            seen_neuron[node.neuron_id] = i
        for j, f in enumerate(node.lom.static_features.features):
            if f.guid in seen_guid:
                dup.append(
                    Issue(
                        ("nodes", i, "lom", "static_features", "features", j, "guid"),
                        f"guid {f.guid!r} appears twice",
                    )
                )
            seen_guid[f.guid] = i
        for j, t in enumerate(node.lom.dynamic_features.tags):
            if t.tag in seen_tag:
                dup.append(
                    Issue(
                        ("nodes", i, "lom", "dynamic_features", "tags", j, "tag"),
                        f"tag {t.tag!r} appears twice",
                    )
                )
            seen_tag[t.tag] = i
    for value, holder in _held_elsewhere(
        session, orm.Node.neuron_id, orm.Node.id, list(seen_neuron), existing
    ):
        dup.append(
            Issue(
                ("nodes", seen_neuron[value], "neuron_id"),
                f"neuron id {value} belongs to {holder!r}",
            )
        )
    for value, holder in _held_elsewhere(
        session,
        orm.StaticFeature.guid,
        orm.Node.id,
        list(seen_guid),
        existing,
        join=orm.StaticFeature.node_pk,
    ):
        i = seen_guid[value]
        j = [f.guid for f in prepared[i].lom.static_features.features].index(value)
        dup.append(
            Issue(
                ("nodes", i, "lom", "static_features", "features", j, "guid"),
                f"guid {value!r} belongs to a feature of {holder!r}",
            )
        )
    if dup:
        raise Duplicate(dup[0].message, issues=dup)

    # edges and connections: to nodes (and input variables) in the bundle or the store
    targets = {e.to for n in prepared for e in n.lom.adjacency.edges}
    targets |= {
        c.node for n in prepared for nv in n.lom.control.variables() for c in nv.connections
    }
    outside = sorted(targets - ids.keys())
    known = _existing(session, orm.Node.id, outside)
    remote = _remote_variables(session, [t for t in outside if t in known])
    local = {
        (n.id, nv.name): (nv.direction, nv.type)
        for n in prepared
        for nv in n.lom.control.variables()
    }
    for i, node in enumerate(prepared):
        for j, edge in enumerate(node.lom.adjacency.edges):
            if edge.to not in ids and edge.to not in known:
                issues.append(
                    Issue(
                        ("nodes", i, "lom", "adjacency", "edges", j, "to"), f"no node {edge.to!r}"
                    )
                )
        for loc, nv_type, c in _links(node):
            here = ("nodes", i, *loc)
            if c.node not in ids and c.node not in known:
                issues.append(Issue((*here, "node"), f"no node {c.node!r}"))
                continue
            found = local.get((c.node, c.nv)) if c.node in ids else remote.get((c.node, c.nv))
            if found is None:
                issues.append(Issue((*here, "nv"), f"{c.node!r} has no network variable {c.nv!r}"))
            elif found[0] != "in":
                issues.append(
                    Issue((*here, "nv"), f"{c.node}/{c.nv} is an output; connect to inputs")
                )
            elif found[1] != nv_type:
                issues.append(Issue((*here, "nv"), f"{c.node}/{c.nv} is {found[1]}, not {nv_type}"))
    if issues:
        raise UnresolvedReference(issues[0].message, issues=issues)

    checked: dict[tuple[str, str], LomError | None] = {}
    for i, node in enumerate(prepared):
        ref = node.lom.performance.reference
        if ref is None:
            continue
        key = (ref.ref, ref.sha256)
        if key not in checked:
            checked[key] = _reference_error(session, ref)
        error = checked[key]
        if error is not None:
            raise error.at(("nodes", i))


def _reference_error(session: Session, ref: VirtualReference) -> LomError | None:
    try:
        registry.check_reference(session, ref, loc=("lom", "performance"))
    except LomError as exc:
        return exc
    return None


def _held_elsewhere(
    session: Session,
    column: Any,
    holder: Any,
    values: list[str],
    replaced: set[str],
    *,
    join: Any = None,
) -> list[tuple[str, str]]:
    out = []
    for chunk in _chunks(values):
        query = select(column, holder).where(column.in_(chunk))
        if join is not None:
            query = query.join(orm.Node, orm.Node.pk == join)
        out += [(v, h) for v, h in session.execute(query) if h not in replaced]
    return out


def _remote_variables(
    session: Session, node_ids: list[str]
) -> dict[tuple[str, str], tuple[str, str]]:
    out: dict[tuple[str, str], tuple[str, str]] = {}
    for chunk in _chunks(node_ids):
        found = session.execute(
            select(
                orm.Node.id,
                orm.NetworkVariable.name,
                orm.NetworkVariable.direction,
                orm.NetworkVariable.type,
            )
            .join(orm.Node, orm.Node.pk == orm.NetworkVariable.node_pk)
            .where(orm.Node.id.in_(chunk))
        )
        out.update({(n, v): (d, t) for n, v, d, t in found})
    return out


def _links(node: NodeCreate) -> Iterator[tuple[tuple[str | int, ...], str, Any]]:
    control = node.lom.control
    located: list[tuple[tuple[str | int, ...], Any]] = [
        (("lom", "control", "blocks", b), block) for b, block in enumerate(control.blocks)
    ]
    if control.node_object is not None:
        located.insert(0, (("lom", "control", "node_object"), control.node_object))
    for loc, block in located:
        for j, nv in enumerate(block.network_variables):
            for k, c in enumerate(nv.connections):
                yield (*loc, "network_variables", j, "connections", k), nv.type, c


def _insert_new(
    session: Session, fresh: list[tuple[int, NodeCreate]], progress: Callable[[int], None] | None
) -> int:
    """Write the new nodes in bulk; return how many edges they brought."""
    now = utcnow()
    _release_foreign_tags(session, [n for _, n in fresh])
    edges: list[dict[str, Any]] = []
    for batch in _chunks(fresh, 2000):
        publics = []
        node_rows = []
        for _, node in batch:
            public = NodePublic.model_construct(
                **{k: getattr(node, k) for k in type(node).model_fields if k not in SERVER_FIELDS},
                revision=node.revision or 1,
                created_at=node.created_at or now,
                updated_at=node.updated_at or now,
            )
            document, offset = rows.render(public)
            publics.append(public)
            node_rows.append(
                {
                    **rows.node_columns(node),
                    "revision": public.revision,
                    "created_at": public.created_at,
                    "updated_at": public.updated_at,
                    "document": document,
                    "lom_offset": offset,
                }
            )
        pks = (
            session.execute(
                insert(orm.Node).returning(orm.Node.pk, sort_by_parameter_order=True), node_rows
            )
            .scalars()
            .all()
        )
        children: dict[type[orm.Base], list[dict[str, Any]]] = {orm.StaticFeature: [], orm.Tag: []}
        variables = []
        history = []
        sightings = []
        for pk, (_, node), public in zip(pks, batch, publics, strict=True):
            children[orm.StaticFeature] += rows.feature_rows(node, pk)
            children[orm.Tag] += rows.tag_rows(node, pk)
            variables.append(rows.variable_rows(node, pk))
            content = nodes.editable(public.model_dump(mode="json"))
            history.append(
                {
                    "node_pk": pk,
                    "revision": public.revision,
                    "at": now,
                    "model": "import",
                    "change": merge_patch.diff({}, content),
                }
            )
            sightings += [
                {
                    "tag": t.tag,
                    "node_id": node.id,
                    "reader": t.reader,
                    "seen_at": t.last_seen or now,
                }
                for t in node.lom.dynamic_features.tags
            ]
        for table, new_rows in children.items():
            for chunk in _chunks(new_rows):
                session.execute(insert(table), list(chunk))
        nodes.insert_variables(session, variables)
        session.execute(insert(orm.HistoryEntry), history)
        if sightings:
            session.execute(insert(orm.Sighting), sightings)
        for pk, (_, node) in zip(pks, batch, strict=True):
            edges += rows.edge_rows(node, pk)
        if progress:
            progress(len(batch))
    # edges last: every node they may lead to is in place by now
    for chunk in _chunks(edges):
        session.execute(insert(orm.Edge), list(chunk))
    return len(edges)


def _release_foreign_tags(session: Session, fresh: Iterable[NodeCreate]) -> None:
    """Tags of new nodes that an existing node holds leave that node first."""
    wanted = [t.tag for n in fresh for t in n.lom.dynamic_features.tags]
    if not wanted:
        return
    holders: dict[str, set[str]] = {}
    for chunk in _chunks(wanted):
        for holder, tag in session.execute(
            select(orm.Node.id, orm.Tag.tag)
            .join(orm.Node, orm.Node.pk == orm.Tag.node_pk)
            .where(orm.Tag.tag.in_(chunk))
        ):
            holders.setdefault(holder, set()).add(tag)
    for holder, gone in sorted(holders.items()):
        stored = nodes.lock(session, holder)
        content = nodes.editable(stored.doc())
        dyn = content["lom"]["dynamic_features"]
        dyn["tags"] = [t for t in dyn["tags"] if t["tag"] not in gone]
        nodes.save(session, stored, NodeCreate.model_validate(content), label="dynamic_features")


# -- export -------------------------------------------------------------------------------


def export_head(session: Session) -> bytes:
    """The export document up to the first node."""
    device_types = [d.model_dump(mode="json") for d in registry.export_all(session)]
    return (
        b'{"device_types":'
        + json.dumps(device_types, separators=(",", ":")).encode()
        + b',"nodes":['
    )


def export_batch(session: Session, *, after: str | None, limit: int) -> list[tuple[str, bytes]]:
    """Up to ``limit`` node documents with ids after ``after``, in id order."""
    query = select(orm.Node.id, orm.Node.document).order_by(orm.Node.id).limit(limit)
    if after is not None:
        query = query.where(orm.Node.id > after)
    return [(i, d) for i, d in session.execute(query)]


EXPORT_TAIL = b"]}"
EXPORT_BATCH = 1000


def export_stream(database: Database, *, batch: int = EXPORT_BATCH) -> Iterator[bytes]:
    """The whole export document, piece by piece.

    One short read transaction per batch, so a long export never pins
    SQLite's WAL; nodes written during an export may or may not appear.
    """
    with database.read() as session:
        yield export_head(session)
    after: str | None = None
    first = True
    while True:
        with database.read() as session:
            found = export_batch(session, after=after, limit=batch)
        if not found:
            break
        for _, document in found:
            yield document if first else b"," + document
            first = False
        after = found[-1][0]
    yield EXPORT_TAIL
