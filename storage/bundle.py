"""Import and export of whole sites: ``{"nodes": [...], "device_types": [...]}``.

Import is all or nothing: it runs in the caller's one transaction and any
broken rule raises before anything is committed.  New nodes are written in
bulk (rules checked against the bundle and the store together, rows built by
:mod:`storage.rows` exactly as for a single write); nodes that already exist
are replaced one by one through :func:`storage.nodes.save` when ``upsert``.
"""

from __future__ import annotations

import gc
import json
from collections.abc import Generator, Iterable, Iterator, Sequence, Sized
from contextlib import contextmanager
from typing import Any, Literal, Protocol

import orjson
from sqlalchemy import select
from sqlalchemy.orm import Session

from lom import rules
from lom.access import SYSTEM
from lom.control import NvRef
from lom.device_types import DeviceTypeExport
from lom.errors import Duplicate, Issue, Loc, LomError, UnresolvedReference
from lom.node import SERVER_FIELDS, NodeCreate, NodePublic
from lom.performance import VirtualReference
from lom.transfer import ImportReport
from storage import adjacency, events, nodes, orm, registry, rows
from storage.db import Database
from storage.types import utcnow

Mode = Literal["create", "upsert"]
BATCH = 2000
"""Nodes validated and written per round trip."""


@contextmanager
def collector_paused() -> Iterator[None]:
    """Pause the cyclic garbage collector for a bulk load.

    An import builds millions of small objects that all live until the
    commit; each collection would scan them all again, which doubled the
    import time in bench/import.py.  Nothing here makes reference cycles
    that need collecting before the end.
    """
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


class ImportProgress(Protocol):
    """Told how an import goes: each phase as it begins (with how many items it has, when
    known), then each item done."""

    def phase(self, name: str, total: int | None) -> None: ...

    def advance(self, done: int) -> None: ...


class _Silent:
    def phase(self, name: str, total: int | None) -> None:
        pass

    def advance(self, done: int) -> None:
        pass


def import_bundle(
    session: Session,
    device_types: Sequence[DeviceTypeExport],
    items: Iterable[NodeCreate],
    *,
    mode: Mode = "create",
    progress: ImportProgress | None = None,
) -> ImportReport:
    """Import device types, then nodes as they stream in, all in the caller's transaction."""
    told = progress or _Silent()
    with collector_paused():
        versions, artefacts = registry.import_all(session, device_types, loc=("device_types",))
        told.phase("validating and writing nodes", len(items) if isinstance(items, Sized) else None)
        stream = _Stream(session, mode, told)
        batch: list[tuple[int, NodeCreate]] = []
        for i, node in enumerate(items):
            batch.append((i, node))
            if len(batch) == BATCH:
                stream.add(batch)
                batch = []
        stream.add(batch)
        stream.finish()
    return ImportReport(
        device_types=len(device_types),
        device_type_versions=versions,
        performance_models=artefacts,
        nodes_created=stream.created,
        nodes_replaced=len(stream.replaced),
        edges=stream.edge_count,
    )


class _Stream:
    """New nodes are written batch by batch; what needs the whole bundle waits for finish().

    Within the bundle, ids, neuron ids, guids and tags are checked against
    what came before; against the store, per batch.  Edges are written
    last, once every node they may lead to exists, and connections are
    checked then too.  Nodes that already exist (``upsert``) are replaced
    one by one through :func:`storage.nodes.save` at the end.
    """

    def __init__(self, session: Session, mode: Mode, progress: ImportProgress):
        self.session = session
        self.mode = mode
        self.progress = progress
        self.now = utcnow()
        self.ids: set[str] = set()
        self.neuron: dict[str, int] = {}
        self.guids: dict[str, int] = {}
        self.tags: dict[str, int] = {}
        self.replaced: list[tuple[int, NodeCreate]] = []
        self.edges: list[tuple[int, int, dict[str, Any]]] = []
        self.links: list[tuple[Loc, NvRef, str]] = []
        self.references: dict[tuple[str, str], LomError | None] = {}
        self.created = 0

    @property
    def edge_count(self) -> int:
        return len(self.edges) + sum(len(n.lom.adjacency.edges) for _, n in self.replaced)

    def add(self, batch: list[tuple[int, NodeCreate]]) -> None:
        if not batch:
            return
        issues: list[Issue] = []
        for i, node in batch:
            if node.id in self.ids:
                issues.append(Issue(("nodes", i, "id"), f"node {node.id!r} appears twice"))
            self.ids.add(node.id)
        _raise(Duplicate, issues)
        existing = nodes.existing_ids(self.session, [n.id for _, n in batch])
        fresh = []
        for i, node in batch:
            if node.id in existing:
                if self.mode == "create":
                    issues.append(Issue(("nodes", i, "id"), f"node {node.id!r} already exists"))
                self.replaced.append((i, node))
            else:
                fresh.append((i, _prepare(self.session, i, node)))
        _raise(Duplicate, issues)
        self._unique(fresh)
        self._references(fresh)
        nodes.release_tags(
            self.session,
            [t.tag for _, n in fresh for t in n.lom.dynamic_features.tags],
            own_pk=None,
            actor=SYSTEM,  # an import is an unlimited caller's (Spanning.bundle)
        )
        self._write(fresh)
        self.progress.advance(len(batch))

    def _unique(self, fresh: list[tuple[int, NodeCreate]]) -> None:
        """Neuron ids, guids and tags: unique in the bundle and against the store."""
        issues: list[Issue] = []
        wanted: dict[str, list[tuple[Loc, str]]] = {"neuron": [], "guid": []}
        for i, node in fresh:
            found: list[tuple[dict[str, int], str, Loc, str]] = []
            if node.neuron_id is not None:
                found.append((self.neuron, node.neuron_id, ("nodes", i, "neuron_id"), "neuron"))
            for j, f in enumerate(node.lom.static_features.features):
                here: Loc = ("nodes", i, "lom", "static_features", "features", j, "guid")
                found.append((self.guids, f.guid, here, "guid"))
            for j, t in enumerate(node.lom.dynamic_features.tags):
                found.append(
                    (
                        self.tags,
                        t.tag,
                        ("nodes", i, "lom", "dynamic_features", "tags", j, "tag"),
                        "tag",
                    )
                )
            for seen, value, loc, kind in found:
                if value in seen:
                    issues.append(Issue(loc, f"{kind} {value!r} appears twice"))
                seen[value] = i
                if kind in wanted:
                    wanted[kind].append((loc, value))
        _raise(Duplicate, issues)
        for kind, column, holder_join in (
            ("neuron", orm.Node.neuron_id, None),
            ("guid", orm.StaticFeature.guid, orm.StaticFeature.node_pk),
        ):
            values = [v for _, v in wanted[kind]]
            held = dict(_held(self.session, column, values, join=holder_join))
            issues += [
                Issue(loc, f"{kind} {v!r} belongs to {held[v]!r}")
                for loc, v in wanted[kind]
                if v in held
            ]
        _raise(Duplicate, issues)

    def _references(self, fresh: list[tuple[int, NodeCreate]]) -> None:
        for i, node in fresh:
            ref = node.lom.performance.reference
            if ref is None:
                continue
            key = (ref.ref, ref.sha256)
            if key not in self.references:
                self.references[key] = _reference_error(self.session, ref)
            error = self.references[key]
            if error is not None:
                raise error.at(("nodes", i))

    def _write(self, fresh: list[tuple[int, NodeCreate]]) -> None:
        node_rows = []
        for _, node in fresh:
            for tag in node.lom.dynamic_features.tags:
                # as for a single write: a tag entering a domain was seen now
                tag.last_seen = tag.last_seen or self.now
            public = NodePublic.model_construct(
                **{k: getattr(node, k) for k in type(node).model_fields if k not in SERVER_FIELDS},
                revision=node.revision or 1,
                created_at=node.created_at or self.now,
                updated_at=node.updated_at or self.now,
            )
            document, offset = rows.render(public)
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
        pks = rows.allocate_pks(self.session, orm.Node, len(node_rows))
        children: dict[type[orm.Base], list[dict[str, Any]]] = {
            orm.Node: node_rows,
            orm.StaticFeature: [],
            orm.Tag: [],
            orm.NetworkVariable: [],
            orm.Connection: [],
            orm.HistoryEntry: [],
            orm.Sighting: [],
        }
        for pk, (i, node), row in zip(pks, fresh, node_rows, strict=True):
            row["pk"] = pk
            children[orm.StaticFeature] += rows.feature_rows(node, pk)
            children[orm.Tag] += rows.tag_rows(node, pk)
            variables, links = rows.variable_rows(node, pk)
            children[orm.NetworkVariable] += variables
            children[orm.Connection] += links
            self.edges += [(i, j, e) for j, e in enumerate(rows.edge_rows(node, pk))]
            self.links += [
                (("nodes", i, *loc), target, nv_type)
                for loc, _, target, nv_type in rules.connections(node)
            ]
            events.emit(
                self.session,
                events.node_topic(node.id),
                "lom",
                {"node": node.id, "revision": row["revision"], "model": "import", "created": True},
            )
            children[orm.HistoryEntry].append(
                {
                    "node_pk": pk,
                    "revision": row["revision"],
                    "at": self.now,
                    "model": "import",
                    "change": nodes.editable(orjson.loads(row["document"])),
                }
            )
            children[orm.Sighting] += [
                {
                    "tag": t.tag,
                    "node_id": node.id,
                    "reader": t.reader,
                    "seen_at": t.last_seen or self.now,
                }
                for t in node.lom.dynamic_features.tags
            ]
        for table, new_rows in children.items():
            rows.insert_rows(self.session, table, new_rows)
        self.created += len(fresh)

    def finish(self) -> None:
        if self.replaced:
            self.progress.phase("replacing nodes that exist", len(self.replaced))
        for i, node in self.replaced:
            try:
                nodes.save(self.session, nodes.lock(self.session, node.id), node, actor=SYSTEM)
            except LomError as exc:
                raise exc.at(("nodes", i)) from exc
            self.progress.advance(1)
        self.progress.phase("checking edges and connections", None)
        self._check_edges()
        self._check_links()
        rows.insert_rows(self.session, orm.Edge, [e for _, _, e in self.edges])
        if self.created:  # new nodes came in a batch at a time: a holder of the graph reloads
            adjacency.bump(self.session, adjacency.WHOLE_GRAPH)

    def _check_edges(self) -> None:
        known = nodes.existing_ids(
            self.session, {e["dst_id"] for _, _, e in self.edges}, share=True
        )
        issues = [
            Issue(("nodes", i, "lom", "adjacency", "edges", j, "to"), f"no node {e['dst_id']!r}")
            for i, j, e in self.edges
            if e["dst_id"] not in known
        ]
        _raise(UnresolvedReference, issues)

    def _check_links(self) -> None:
        """Every node is stored by now, so connections are checked against the store alone."""
        targets = {t.node for _, t, _ in self.links}
        known = nodes.existing_ids(self.session, targets, share=True)
        variables = nodes.variable_kinds(self.session, targets)
        issues = [
            issue
            for loc, target, nv_type in self.links
            if (
                issue := rules.connection_issue(
                    loc,
                    target,
                    nv_type,
                    variables.get((target.node, target.nv)),
                    node_known=target.node in known,
                )
            )
            is not None
        ]
        _raise(UnresolvedReference, issues)


MAX_ISSUES = 100
"""A broken bundle reports at most this many problems."""


def _raise(kind: type[LomError], issues: list[Issue]) -> None:
    if issues:
        raise kind(issues[0].message, issues=issues[:MAX_ISSUES])


def _held(session: Session, column: Any, values: list[str], *, join: Any) -> list[tuple[str, str]]:
    """(value, holder node id) for each value some stored node already has."""
    out: list[tuple[str, str]] = []
    for chunk in rows.chunks(values):
        query = select(column, orm.Node.id).where(column.in_(chunk))
        if join is not None:
            query = query.join(orm.Node, orm.Node.pk == join)
        out += [(v, h) for v, h in session.execute(query)]
    return out


def _prepare(session: Session, i: int, node: NodeCreate) -> NodeCreate:
    try:
        node, limit = nodes.pin_device_type(session, nodes.instantiate(session, node))
        rules.check_node(node, nv_limit=limit)
    except LomError as exc:
        raise exc.at(("nodes", i)) from exc
    return node


def _reference_error(session: Session, ref: VirtualReference) -> LomError | None:
    try:
        registry.check_reference(session, ref, loc=("lom", "performance"))
    except LomError as exc:
        return exc
    return None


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


def export_stream(database: Database, *, batch: int = EXPORT_BATCH) -> Generator[bytes, None, None]:
    """The whole export document, piece by piece, from one consistent snapshot."""
    with database.snapshot() as session:
        yield export_head(session)
        after: str | None = None
        first = True
        while found := export_batch(session, after=after, limit=batch):
            for _, document in found:
                yield document if first else b"," + document
                first = False
            after = found[-1][0]
    yield EXPORT_TAIL
