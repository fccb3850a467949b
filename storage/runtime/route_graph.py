"""The site's adjacency held in memory for route searches, kept current by revision.

A search first compares the database's adjacency revision with the one the
graph holds (one indexed read) and patches the nodes changed since, so an
edit made through any process is seen by the next search in every process.
Only an import (or a wiped database) loads the whole graph again.

Landmarks take seconds at a million nodes, so a background thread chooses
them after a load and recomputes those an edit invalidated; until then the
searches run with fewer (or no) landmarks: slower, never wrong.
"""

from __future__ import annotations

import ctypes
import gc
import logging
import threading
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import numpy.typing as npt
from sqlalchemy import select
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session
from sqlalchemy.sql import ClauseElement

from lom.access import Reach
from lom.routing import landmarks as lm
from lom.routing.budget import Budget
from lom.routing.graph import EdgeSpec, EdgeTable, Graph
from lom.routing.search import Constraints, Router
from storage import nodes, orm
from storage.db import Database
from storage.nodes import adjacency

MANY_NODES: Final = 300_000
SiteKey = tuple[tuple[str, ...], int]
"""Sites, and the adjacency revision their node sets were read at."""
SITE_SETS_KEPT: Final = 16
"""Sites' node sets kept for limited callers' searches (each 20-odd bytes a node)."""
"""Above this, 8 landmarks by default rather than 16: 64 bytes a node less, ~1.5x slower."""
LOAD_BATCH: Final = 100_000
"""Edge rows read per batch while loading, to bound the memory a load takes."""
RECOMPUTE_DELAY_S: Final = 0.5
"""Stale landmarks wait this long after an edit, so a burst of edits costs one recomputation."""
LOCK_POLL_S: Final = 0.05
"""How often a search waiting for the graph looks at its budget's flag and deadline."""
log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class GraphStatus:
    """The graph's revision and size; for a limited caller, the size of its reach only.

    What tells the whole graph's size (its landmarks, wanted by size, and
    its memory) is None for a limited caller.
    """

    revision: int
    nodes: int
    arcs: int
    landmarks: int | None
    landmarks_wanted: int | None
    stale_landmarks: int | None
    bytes: int | None
    limited_to_reach: bool = False


@dataclass(frozen=True, slots=True)
class Usable:
    """The nodes a search may pass (``ok``) and those that exist for it (``alive``).

    For an unlimited caller, the graph's own masks; for a limited one, the
    same masks with every node outside its reach cleared, so a search
    neither passes those nodes nor learns they are there.
    """

    ok: npt.NDArray[np.uint8]
    alive: npt.NDArray[np.uint8]
    limited: bool


def usable(graph: Graph, reach: Reach | None, sited: npt.NDArray[np.bytes_] | None) -> Usable:
    """What a caller of ``reach`` may search (``sited``: :meth:`RouteGraph.in_sites` of it)."""
    if reach is None:
        return Usable(graph.node_ok, graph.alive, limited=False)
    prefixes, _ = reach
    ids = sited if sited is not None else _ascii([])
    ok, alive = graph.restricted(graph.among(prefixes, ids))
    return Usable(ok, alive, limited=True)


class RouteGraph:
    """One per process; thread-safe: searches and patches take turns on one lock."""

    def __init__(
        self,
        database: Database,
        landmarks: int | None = None,
        *,
        background: bool = True,
        preload: bool = False,
    ) -> None:
        self._database = database
        self._landmark_setting = landmarks
        self._preload = preload
        self._lock = threading.Lock()
        self._router: Router | None = None
        self._revision = -1
        self._wake = threading.Event()
        self._background = background
        self._closed = False
        self._worker: threading.Thread | None = None
        self._sites: OrderedDict[SiteKey, npt.NDArray[np.bytes_]] = OrderedDict()
        self._sites_lock = threading.Lock()
        if background:
            self._start_worker()
        else:  # what the worker would do first, here
            warm_kernels()

    def _start_worker(self) -> None:
        # at once: it readies the kernels (from numba's cache, which `make` fills: half a
        # second) so that no search's wall-time budget pays their compiling; the graph
        # itself it loads at start only when preloading, as that holds the GIL in parts,
        # which a server that only serves reads should not pay (bench/lom_read.py:
        # 11,000 against 6,600 reads/s)
        if self._worker is None and self._background and not self._closed:
            self._worker = threading.Thread(target=self._work, name="route-graph", daemon=True)
            self._worker.start()

    def close(self) -> None:
        self._closed = True
        self._wake.set()
        if self._worker is not None:
            self._worker.join(timeout=30)

    def in_sites(self, session: Session, reach: Reach | None) -> npt.NDArray[np.bytes_] | None:
        """Ids of the nodes in the sites ``reach`` names (None: no reach), as of ``session``.

        Read in one indexed query and kept per (sites, adjacency revision):
        moving a node to another site moves that revision (storage.nodes),
        so a kept answer is never stale, and a tenant's every search after
        the first costs one revision probe.
        """
        if reach is None:
            return None
        _, sites = reach
        if not sites:
            return _ascii([])
        key = (tuple(sorted(sites)), adjacency.revision(session))
        with self._sites_lock:
            if (kept := self._sites.get(key)) is not None:
                self._sites.move_to_end(key)
                return kept
        found = _ascii(session.scalars(select(orm.Node.id).where(nodes.reaches(((), sites)))).all())
        with self._sites_lock:
            self._sites[key] = found
            while len(self._sites) > SITE_SETS_KEPT:
                self._sites.popitem(last=False)
        return found

    @contextmanager
    def routing(self, session: Session, budget: Budget | None = None) -> Iterator[Router]:
        """The router, current with the revision ``session`` sees, held for one search.

        With a ``budget``, the wait for the lock stops (raising the budget's
        error) once its time is up or its client has gone.
        """
        if budget is None:
            self._lock.acquire()
        else:
            while not self._lock.acquire(timeout=LOCK_POLL_S):
                budget.check()
        try:
            self._refresh(session)
            assert self._router is not None
            yield self._router
        finally:
            self._lock.release()

    @property
    def revision(self) -> int:
        return self._revision

    def status(self, session: Session, reach: Reach | None = None) -> GraphStatus:
        """The graph's size and landmarks; for a limited ``reach``, its nodes and arcs only."""
        sited = self.in_sites(session, reach)
        with self.routing(session) as router:
            if reach is not None:
                within = usable(router.graph, reach, sited)
                return GraphStatus(
                    revision=self._revision,
                    nodes=int(np.count_nonzero(within.alive)),
                    arcs=router.graph.arcs_among(within.alive),
                    landmarks=None,
                    landmarks_wanted=None,
                    stale_landmarks=None,
                    bytes=None,
                    limited_to_reach=True,
                )
            marks = router.landmarks
            return GraphStatus(
                revision=self._revision,
                nodes=int(router.graph.alive.sum()),
                arcs=router.graph.arcs,
                landmarks=marks.lf.shape[1] - len(marks.stale),
                landmarks_wanted=self._wanted(router.graph),
                stale_landmarks=len(marks.stale),
                bytes=router.graph.nbytes() + marks.nbytes() + _scratch_bytes(router),
            )

    # ------------------------------------------------------------------ keeping current

    def _refresh(self, session: Session) -> None:
        if self._router is not None and adjacency.revision(session) == self._revision:
            return
        # the changes and the rows they name are read in one snapshot: under
        # READ COMMITTED each statement could see a different state (an edge
        # to a node created between two reads)
        with self._database.snapshot() as snap:
            self._catch_up(snap)

    def _catch_up(self, session: Session) -> None:
        now, changed = adjacency.changes_since(session, self._revision)
        if self._router is None or changed is adjacency.WHOLE_GRAPH:
            self._load(session, now)
            return
        if not changed:
            return
        router = self._router
        try:
            _patch(router.graph, session, changed)
        except KeyError:  # an edge to a node this graph never saw: start afresh
            self._load(session, now)
            return
        router.fit()
        router.landmarks.check(router.graph.take_inserted())
        router.landmarks.fit(router.graph)
        if router.graph.wasted() > 0.5:
            router.graph.compact()
        self._revision = now
        if router.landmarks.stale:
            self._wake.set()

    def _load(self, session: Session, revision: int) -> None:
        self._router = None  # the old graph's memory goes before the new one comes
        graph = _load(session)
        self._router = Router(graph, lm.Landmarks.none(graph.n))
        gc.collect()
        give_back_memory()
        self._revision = revision
        self._start_worker()
        self._wake.set()

    def _wanted(self, graph: Graph) -> int:
        if self._landmark_setting is not None:
            return self._landmark_setting
        return 16 if int(graph.alive.sum()) <= MANY_NODES else 8

    # ------------------------------------------------------------------ background work

    def settle(self) -> None:
        """Do the landmark work now, in this thread (without ``background``: tests)."""
        with self._lock:
            router = self._router
        if router is None:
            return
        if router.landmarks.lf.shape[1] == 0 and self._wanted(router.graph) > 0:
            self._choose(router)
        if router.landmarks.stale:
            self._recompute(router)

    def _work(self) -> None:
        warm_kernels()
        if self._preload:  # so the first search finds the graph loaded
            try:
                with self._database.read() as session, self.routing(session):
                    pass
            except SQLAlchemyError as exc:  # the first search will load it instead
                log.warning("the route graph was not preloaded: %s", exc)
        while not self._closed:
            self._wake.wait()
            self._wake.clear()
            if self._closed:
                return
            with self._lock:
                router = self._router
            if router is None:
                continue
            if router.landmarks.lf.shape[1] == 0 and self._wanted(router.graph) > 0:
                self._choose(router)
            elif router.landmarks.stale:
                self._wake.wait(RECOMPUTE_DELAY_S)
                self._recompute(router)
            else:
                continue
            del router
            gc.collect()  # the copy and the one-to-all distances were big and short-lived
            give_back_memory()

    def _choose(self, router: Router) -> None:
        # on a copy taken under the lock, so searches and edits go on meanwhile;
        # edits made since are caught by verifying each column on the live arcs
        with self._lock:
            twin = router.graph.copy()
        chosen = lm.choose(twin, self._wanted(twin))
        del twin
        with self._lock:
            if router is not self._router:
                return
            chosen.fit(router.graph)
            for column in range(chosen.lf.shape[1]):
                if not lm.verify(
                    router.graph, chosen.lf[:, column], chosen.lt[:, column], chosen.largest
                ):
                    chosen.lf[:, column] = 0.0
                    chosen.lt[:, column] = 0.0
                    chosen.stale.add(column)
            router.landmarks = chosen
            router.fit()
            if chosen.stale:
                self._wake.set()

    def _recompute(self, router: Router) -> None:
        with self._lock:
            twin = router.graph.copy()
            stale = sorted(router.landmarks.stale)
        for column in stale:
            lf, lt = lm.column(twin, router.landmarks.nodes[column])
            with self._lock:
                if router is not self._router or self._closed:
                    return
                if not router.landmarks.install(router.graph, column, lf, lt):
                    self._wake.set()  # an edit raced it: try again later


def _scratch_bytes(router: Router) -> int:
    return (
        sum(
            a.nbytes
            for a in (router.df, router.dr, router.pf, router.pr, router.pot, router.sf, router.sr)
        )
        + router.ps.nbytes
        + router.ban_node.nbytes
    )


_warmed = threading.Lock()
_warm = False


def warm_kernels() -> None:
    """Compile (or load from numba's cache) every kernel before the first search needs it.

    Compiling takes 10-15 s of a core; loading them from the cache (under
    ``lom/routing/__pycache__``, filled by ``make``), half a second.
    """
    global _warm
    with _warmed:
        if _warm:
            return
        _warm = True
        names = np.array([b"a", b"b"], dtype=np.bytes_)
        graph = Graph.build(
            ["a", "b"],
            [False, False],
            EdgeTable(
                owner=names[:1],
                to=names[1:],
                difficulty=np.ones(1),
                kind=["corridor"],
                step_free=np.ones(1, np.bool_),
                two_way=np.ones(1, np.bool_),
                position=np.zeros(1, np.int16),
            ),
        )
        router = Router(graph, lm.choose(graph, 1))
        router.shortest(0, 1)
        router.k_shortest(0, 1, 2)
        router.shortest(0, 1, Constraints(max_hops=1))
        router.shortest(1, 0, Constraints(max_hops=0))


_EDGES = select(
    orm.Node.id,
    orm.Edge.dst_id,
    orm.Edge.difficulty,
    orm.Edge.kind,
    orm.Edge.step_free,
    orm.Edge.direction,
    orm.Edge.position,
).join(orm.Node, orm.Node.pk == orm.Edge.src_pk)
"""Every edge with its owner's id, in the columns the graph takes."""


def _load(session: Session) -> Graph:
    """The whole graph, streamed from the database into arrays a batch at a time.

    Rows come from a raw DB-API cursor (a server-side one on PostgreSQL):
    SQLAlchemy's per-row result processing was more than half of a
    million-edge load, and rows that never become Python objects per column
    leave less freed heap behind.
    """
    ids: list[npt.NDArray[np.bytes_]] = []
    serving: list[npt.NDArray[np.bool_]] = []
    for batch in _raw_rows(session, select(orm.Node.id, orm.Node.in_service), "lom_nodes"):
        ids.append(_ascii([r[0] for r in batch]))
        serving.append(np.array([bool(r[1]) for r in batch], np.bool_))
    columns: dict[str, list[npt.NDArray[Any]]] = {
        k: [] for k in ("owner", "to", "w", "kind", "sf", "two", "pos")
    }
    for batch in _raw_rows(session, _EDGES, "lom_edges"):
        owner, to, w, kind, sf, direction, pos = zip(*batch, strict=True)
        columns["owner"].append(_ascii(owner))
        columns["to"].append(_ascii(to))
        columns["w"].append(np.array(w, np.float64))
        columns["kind"].append(np.array(kind, dtype=np.str_))
        columns["sf"].append(np.array(sf, np.bool_))
        columns["two"].append(np.array(direction, dtype=np.str_) == "both")
        columns["pos"].append(np.array(pos, np.int16))

    table = EdgeTable(
        owner=_joined(columns["owner"], "S1"),
        to=_joined(columns["to"], "S1"),
        difficulty=_joined(columns["w"], np.float64),
        kind=_joined(columns["kind"], np.str_),
        step_free=_joined(columns["sf"], np.bool_),
        two_way=_joined(columns["two"], np.bool_),
        position=_joined(columns["pos"], np.int16),
    )
    columns.clear()  # each column lives once, in the table, from here
    return Graph.build(_joined(ids, "S1"), ~_joined(serving, np.bool_), table)


def _joined(chunks: list[npt.NDArray[Any]], dtype: Any) -> npt.NDArray[Any]:
    return np.concatenate(chunks) if chunks else np.zeros(0, dtype)


def _raw_rows(session: Session, statement: ClauseElement, name: str) -> Iterator[Sequence[Any]]:
    """Batches of plain rows of ``statement`` (no parameters), in the session's transaction."""
    dialect = session.get_bind().dialect
    sql = str(statement.compile(dialect=dialect))
    raw = session.connection().connection
    # a named cursor is server-side on psycopg: the rows come a batch at a time
    cursor = raw.cursor(name=name) if dialect.name == "postgresql" else raw.cursor()
    try:
        cursor.execute(sql)
        while batch := cursor.fetchmany(LOAD_BATCH):
            yield batch
    finally:
        cursor.close()


def _ascii(values: Sequence[str]) -> npt.NDArray[np.bytes_]:
    return np.array(values, dtype=np.str_).astype(np.bytes_)


def give_back_memory() -> None:
    """Hand the heap freed by a load's temporaries back to the system.

    glibc keeps freed small blocks for reuse, so after a million-row load
    the process would stay some 200 MiB larger than the graph it holds.
    """
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:  # not glibc: nothing to trim
        return
    libc.malloc_trim(0)


def _patch(graph: Graph, session: Session, changed: set[str]) -> None:
    ordered = sorted(changed)
    found = {
        node_id: bool(serving)
        for node_id, serving in session.execute(
            select(orm.Node.id, orm.Node.in_service).where(orm.Node.id.in_(ordered))
        )
    }
    edges: dict[str, list[EdgeSpec]] = {node_id: [] for node_id in found}
    for owner, to, w, kind, sf, direction, pos in session.execute(
        _EDGES.where(orm.Node.id.in_(ordered)).order_by(orm.Node.id, orm.Edge.position)
    ):
        edges[owner].append(EdgeSpec(to, float(w), kind, bool(sf), direction == "both", pos))
    for node_id in found:  # every end must have an index before the edges go in
        graph.ensure_node(node_id)
    for node_id in ordered:
        if node_id in found:
            graph.set_node(node_id, out_of_service=not found[node_id], edges=edges[node_id])
        else:
            graph.remove_node(node_id)
