"""Import and export of whole sites: ``{"nodes": [...], "device_types": [...]}``.

Import is all or nothing: it runs in the caller's one transaction and any
broken rule raises before anything is committed.  Nodes are written in bulk,
a batch at a time: the rules of :func:`storage.nodes.save` are checked
against the bundle and the store together, and rows are built by
:mod:`storage.nodes.rows` exactly as for a single write.  With ``upsert``, nodes
that exist are replaced as a save would replace each (tests/storage/
test_bundle.py holds the two to the same rows, history and events).
"""

from __future__ import annotations

import gc
import json
from collections.abc import Generator, Iterable, Iterator, Sequence, Sized
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Literal, Protocol

import orjson
from sqlalchemy import bindparam, select, update
from sqlalchemy.orm import Session

from lom import rules
from lom.access import SYSTEM
from lom.bundle import ImportReport
from lom.control import NvRef
from lom.device_types import DeviceTypeExport
from lom.errors import Duplicate, Issue, Loc, LomError, UnresolvedReference
from lom.features import Tag
from lom.node import SERVER_FIELDS, NodeCreate, NodePublic
from lom.performance import VirtualReference
from storage import nodes, orm, registry
from storage.db import Database
from storage.nodes import adjacency, rows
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
    batch: int = BATCH,
) -> ImportReport:
    """Import device types, then nodes as they stream in, all in the caller's transaction.

    ``batch`` nodes are checked and written at a time."""
    told = progress or _Silent()
    with collector_paused():
        versions, artefacts = registry.import_all(session, device_types, loc=("device_types",))
        told.phase("validating and writing nodes", len(items) if isinstance(items, Sized) else None)
        stream = _Stream(session, mode, told)
        taken: list[tuple[int, NodeCreate]] = []
        for i, node in enumerate(items):
            taken.append((i, node))
            if len(taken) == batch:
                stream.add(taken)
                taken = []
        stream.add(taken)
        stream.finish()
    return ImportReport(
        device_types=len(device_types),
        device_type_versions=versions,
        performance_models=artefacts,
        nodes_created=stream.created,
        nodes_replaced=stream.replaced,
        edges=stream.edge_count,
    )


@dataclass(slots=True)
class _Replacement:
    """A bundle's node that replaces a stored one: checked, pinned and stamped."""

    i: int
    node: NodeCreate
    stored: nodes.Stored
    old: dict[str, Any]
    sighted: list[Tag]


class _Stream:
    """Nodes are written batch by batch; what needs the whole bundle waits for finish().

    Within the bundle, ids, neuron ids, guids and tags are checked against
    what came before; against the store, per batch, where a value held by a
    node the same batch replaces counts as the bundle's.  Every batch runs
    the rules of :func:`storage.nodes.save` for all its nodes at once: the
    nodes it replaces (``upsert``) are locked, checked and rewritten
    together, then the new ones are inserted.  Edges and connections are
    written last, once every node they may lead to exists, and checked then.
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
        self.edges: list[tuple[int, int, str]] = []
        self.late: dict[type[orm.Base], list[dict[str, Any]]] = {orm.Edge: [], orm.Connection: []}
        self.links: list[tuple[Loc, NvRef, str]] = []
        self.rewired: dict[str, int] = {}
        self.moved: list[str] = []
        self.references: dict[tuple[str, str], LomError | None] = {}
        self.device_types: dict[tuple[str, str | None], orm.DeviceType] = {}
        self.created = 0
        self.replaced = 0

    @property
    def edge_count(self) -> int:
        return len(self.edges)

    def add(self, batch: list[tuple[int, NodeCreate]]) -> None:
        if not batch:
            return
        issues: list[Issue] = []
        for i, node in batch:
            if node.id in self.ids:
                issues.append(Issue(("nodes", i, "id"), f"node {node.id!r} appears twice"))
            self.ids.add(node.id)
        _raise(Duplicate, issues)
        ids = [n.id for _, n in batch]
        if self.mode == "upsert":
            stored = nodes.lock_many(self.session, ids)
        else:
            stored = {}
            existing = nodes.existing_ids(self.session, ids)
            issues = [
                Issue(("nodes", i, "id"), f"node {node.id!r} already exists")
                for i, node in batch
                if node.id in existing
            ]
            _raise(Duplicate, issues)
        fresh: list[tuple[int, NodeCreate]] = []
        replacing: list[_Replacement] = []
        for i, node in batch:
            if node.id in stored:
                replacing.append(self._replacement(i, node, stored[node.id]))
            else:
                fresh.append((i, self._prepared(i, node)))
        every = fresh + [(r.i, r.node) for r in replacing]
        self._unique(every, replacing=set(stored))
        self._references(every)
        nodes.release_tags(
            self.session,
            [t.tag for _, n in every for t in n.lom.dynamic_features.tags],
            own_pks=[s.pk for s in stored.values()],
            actor=SYSTEM,  # an import is an unlimited caller's (Spanning.bundle)
        )
        self._rewrite(replacing)
        self._write(fresh)
        self.progress.advance(len(batch))

    def _find_type(self, session: Session, name: str, version: str | None) -> orm.DeviceType:
        """:func:`storage.registry.find_for_node`, asked once per type and version."""
        key = (name, version)
        if key not in self.device_types:
            self.device_types[key] = registry.find_for_node(session, name, version)
        return self.device_types[key]

    def _prepared(self, i: int, node: NodeCreate) -> NodeCreate:
        """A new node filled from its device type, pinned and checked."""
        try:
            node = nodes.instantiate(self.session, node, find=self._find_type)
            node, limit = nodes.pin_device_type(self.session, node, find=self._find_type)
            rules.check_node(node, nv_limit=limit)
        except LomError as exc:
            raise exc.at(("nodes", i)) from exc
        for tag in node.lom.dynamic_features.tags:
            # as for a single write: a tag entering a domain was seen now
            tag.last_seen = tag.last_seen or self.now
        return node

    def _replacement(self, i: int, node: NodeCreate, stored: nodes.Stored) -> _Replacement:
        """A node that replaces a stored one, as :func:`storage.nodes.save` prepares it."""
        old = orjson.loads(stored.document)
        try:
            node, limit = nodes.pin_device_type(
                self.session, nodes.kept_version(old, node), find=self._find_type
            )
            rules.check_node(node, nv_limit=limit)
        except LomError as exc:
            raise exc.at(("nodes", i)) from exc
        node, sighted = nodes.stamp(old, node, self.now)
        return _Replacement(i, node, stored, old, sighted)

    def _unique(self, batch: list[tuple[int, NodeCreate]], *, replacing: set[str]) -> None:
        """Neuron ids, guids and tags: unique in the bundle and against the store.

        A value that a node in ``replacing`` holds is that node's to give up:
        its new state is in the bundle, and checked there.
        """
        issues: list[Issue] = []
        wanted: dict[str, list[tuple[Loc, str]]] = {"neuron": [], "guid": []}
        for i, node in batch:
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
            held = {
                v: holder
                for v, holder in _held(self.session, column, values, join=holder_join)
                if holder not in replacing
            }
            issues += [
                Issue(loc, f"{kind} {v!r} belongs to {held[v]!r}")
                for loc, v in wanted[kind]
                if v in held
            ]
        _raise(Duplicate, issues)

    def _references(self, batch: list[tuple[int, NodeCreate]]) -> None:
        for i, node in batch:
            ref = node.lom.performance.reference
            if ref is None:
                continue
            key = (ref.ref, ref.sha256)
            if key not in self.references:
                self.references[key] = _reference_error(self.session, ref)
            error = self.references[key]
            if error is not None:
                raise error.at(("nodes", i))

    def _children(
        self, i: int, node: NodeCreate, pk: int, models: Iterable[str]
    ) -> dict[type[orm.Base], list[dict[str, Any]]]:
        """The node's child rows of ``models``; its edges and connections wait for finish().

        Every edge and connection is checked there, written or kept."""
        self.edges += [(i, j, e.to) for j, e in enumerate(node.lom.adjacency.edges)]
        self.links += [
            (("nodes", i, *loc), target, nv_type)
            for loc, _, target, nv_type in rules.connections(node)
        ]
        models = set(models)
        out: dict[type[orm.Base], list[dict[str, Any]]] = {}
        for table, new in rows.child_rows(node, pk).items():
            if rows.MODEL_OF[table] not in models:
                continue
            if table in self.late:
                self.late[table] += new
            else:
                out[table] = new
        return out

    def _rewrite(self, replacing: list[_Replacement]) -> None:
        """Replace stored nodes in bulk, with what :func:`storage.nodes.save` writes for each."""
        if not replacing:
            return
        updates: list[dict[str, Any]] = []
        changed: dict[str, list[int]] = {m: [] for m in rows.CHILD_MODELS}
        written: dict[type[orm.Base], list[dict[str, Any]]] = {t: [] for t in rows.CHILD_ORDER}
        history: list[dict[str, Any]] = []
        sightings: list[dict[str, Any]] = []
        new_neuron_ids: list[int] = []
        for r in replacing:
            node, pk, revision = r.node, r.stored.pk, r.stored.revision + 1
            public = NodePublic.model_construct(
                **{k: getattr(node, k) for k in type(node).model_fields if k not in SERVER_FIELDS},
                revision=revision,
                created_at=r.stored.created_at,
                updated_at=self.now,
            )
            document, offset = rows.render(public)
            updates.append(
                {
                    **rows.node_columns(node),
                    "b_pk": pk,
                    "revision": revision,
                    "rendered_revision": revision,
                    "updated_at": self.now,
                    "document": document,
                    "lom_offset": offset,
                }
            )
            if r.old.get("neuron_id") != node.neuron_id:
                new_neuron_ids.append(pk)
            models, change = nodes.changes(r.stored, document, r.old)
            for model in models:
                changed[model].append(pk)
            for table, new_rows in self._children(r.i, node, pk, models).items():
                written[table] += new_rows
            if "control" in models:
                self.rewired[node.id] = r.i
            if nodes.moves_graph(r.old, node, models):
                self.moved.append(node.id)
            label = nodes.label_of(change)
            history.append(
                {
                    "node_pk": pk,
                    "revision": revision,
                    "at": self.now,
                    "model": label,
                    "change": change,
                }
            )
            sightings += rows.sighting_rows(node.id, r.sighted, self.now)
            nodes.announce(
                self.session,
                node.id,
                revision=revision,
                created_at=r.stored.created_at,
                model=label,
                created=False,
            )
        _update_nodes(self.session, updates, new_neuron_ids=new_neuron_ids)
        rows.delete_children(self.session, changed)
        for table in rows.CHILD_ORDER:
            rows.insert_rows(self.session, table, written[table])
        rows.insert_rows(self.session, orm.HistoryEntry, history)
        rows.insert_rows(self.session, orm.Sighting, sightings)
        self.replaced += len(replacing)

    def _write(self, fresh: list[tuple[int, NodeCreate]]) -> None:
        """Insert new nodes in bulk."""
        pks = rows.allocate_pks(self.session, orm.Node, len(fresh))
        node_rows: list[dict[str, Any]] = []
        written: dict[type[orm.Base], list[dict[str, Any]]] = {t: [] for t in rows.CHILD_ORDER}
        history: list[dict[str, Any]] = []
        sightings: list[dict[str, Any]] = []
        for pk, (i, node) in zip(pks, fresh, strict=True):
            row, entry = created_rows(node, pk, self.now)
            node_rows.append(row)
            history.append(entry)
            for table, new_rows in self._children(i, node, pk, rows.CHILD_MODELS).items():
                written[table] += new_rows
            nodes.announce(
                self.session,
                node.id,
                revision=row["revision"],
                created_at=row["created_at"],
                model="import",
                created=True,
            )
            sightings += rows.sighting_rows(node.id, node.lom.dynamic_features.tags, self.now)
        rows.insert_nodes(self.session, node_rows)
        for table in rows.CHILD_ORDER:
            rows.insert_rows(self.session, table, written[table])
        rows.insert_rows(self.session, orm.HistoryEntry, history)
        rows.insert_rows(self.session, orm.Sighting, sightings)
        self.created += len(fresh)

    def finish(self) -> None:
        self.progress.phase("checking edges and connections", None)
        self._check_edges()
        self._check_links()
        self._check_incoming()
        for table in rows.CHILD_ORDER:
            if table in self.late:
                rows.insert_rows(self.session, table, self.late[table])
        if self.created:  # new nodes came in a batch at a time: a holder of the graph reloads
            adjacency.bump(self.session, adjacency.WHOLE_GRAPH)
        elif self.moved:
            adjacency.bump(self.session, self.moved)

    def _check_edges(self) -> None:
        known = nodes.existing_ids(self.session, {to for _, _, to in self.edges}, share=True)
        issues = [
            Issue(("nodes", i, "lom", "adjacency", "edges", j, "to"), f"no node {to!r}")
            for i, j, to in self.edges
            if to not in known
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

    def _check_incoming(self) -> None:
        """Variables that nodes outside the bundle feed keep their name, direction and type.

        (Connections from the bundle's own nodes are its links, checked above.)"""
        incoming = [
            found
            for found in nodes.incoming_connections(self.session, self.rewired)
            if found[0] not in self.ids
        ]
        variables = nodes.variable_kinds(self.session, {target for _, target, _, _ in incoming})
        for source, target, name, source_type in incoming:
            if nodes.misfits(variables.get((target, name)), source_type):
                raise nodes.in_use(repr(source), target, name, source_type).at(
                    ("nodes", self.rewired[target])
                )


def created_rows(node: NodeCreate, pk: int, now: datetime) -> tuple[dict[str, Any], dict[str, Any]]:
    """The node's columns (:func:`storage.nodes.rows.insert_nodes` writes them) and the first
    history row an import writes for a new ``node`` under ``pk``: its revision and times as
    the bundle gives them, else 1 and ``now``.  (Its child rows are
    :data:`storage.nodes.rows.CHILD_MODELS`'.)"""
    public = NodePublic.model_construct(
        **{k: getattr(node, k) for k in type(node).model_fields if k not in SERVER_FIELDS},
        revision=node.revision or 1,
        created_at=node.created_at or now,
        updated_at=node.updated_at or now,
    )
    document, offset = rows.render(public)
    row = {
        **rows.node_columns(node),
        "pk": pk,
        "revision": public.revision,
        "rendered_revision": public.revision,
        "created_at": public.created_at,
        "updated_at": public.updated_at,
        "document": document,
        "lom_offset": offset,
    }
    entry = {
        "node_pk": pk,
        "revision": public.revision,
        "at": now,
        "model": "import",
        "change": nodes.editable(orjson.loads(document)),
    }
    return row, entry


def _update_nodes(
    session: Session, updates: list[dict[str, Any]], *, new_neuron_ids: list[int]
) -> None:
    """Rewrite the rows of nodes this transaction has locked, by primary key (``b_pk``).

    Neuron ids are unique, and one may move between two nodes of the batch:
    it is first taken from every node in ``new_neuron_ids`` (those whose
    neuron id changes), so the order of the updates cannot make a clash that
    the end state does not have.
    """
    table, versions = rows.table_of(orm.Node), rows.table_of(orm.NodeVersion)
    for chunk in rows.chunks(new_neuron_ids):
        session.execute(update(table).where(table.c.pk.in_(chunk)).values(neuron_id=None))
    columns = [name for name in updates[0] if name != "b_pk" and name not in rows.VERSION_COLUMNS]
    statement = (
        update(table)
        .where(table.c.pk == bindparam("b_pk"))
        .values({name: bindparam(name) for name in columns})
    )
    session.execute(statement, updates)
    moved = (
        update(versions)
        .where(versions.c.node_pk == bindparam("b_pk"))
        .values({name: bindparam(name) for name in rows.VERSION_COLUMNS})
    )
    session.execute(moved, updates)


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
