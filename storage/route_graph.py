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

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt
from sqlalchemy import select
from sqlalchemy.orm import Session

from lom.routing import landmarks as lm
from lom.routing.graph import EdgeSpec, EdgeTable, Graph
from lom.routing.search import Constraints, Router
from storage import adjacency, orm
from storage.db import Database

MANY_NODES: Final = 300_000
"""Above this, 8 landmarks by default rather than 16: 64 bytes a node less, ~1.5x slower."""
LOAD_BATCH: Final = 100_000
"""Edge rows read per batch while loading, to bound the memory a load takes."""
RECOMPUTE_DELAY_S: Final = 0.5
"""Stale landmarks wait this long after an edit, so a burst of edits costs one recomputation."""


@dataclass(frozen=True, slots=True)
class GraphStatus:
    revision: int
    nodes: int
    arcs: int
    landmarks: int
    landmarks_wanted: int
    stale_landmarks: int
    bytes: int


class RouteGraph:
    """One per process; thread-safe: searches and patches take turns on one lock."""

    def __init__(
        self, database: Database, landmarks: int | None = None, *, background: bool = True
    ) -> None:
        self._database = database
        self._landmark_setting = landmarks
        self._lock = threading.Lock()
        self._router: Router | None = None
        self._revision = -1
        self._wake = threading.Event()
        self._closed = False
        self._worker: threading.Thread | None = None
        if background:  # it compiles the kernels first, so the first search need not
            self._worker = threading.Thread(target=self._work, name="route-graph", daemon=True)
            self._worker.start()

    def close(self) -> None:
        self._closed = True
        self._wake.set()
        if self._worker is not None:
            self._worker.join(timeout=30)

    @contextmanager
    def routing(self, session: Session) -> Iterator[Router]:
        """The router, current with the revision ``session`` sees, held for one search."""
        with self._lock:
            self._refresh(session)
            assert self._router is not None
            yield self._router

    @property
    def revision(self) -> int:
        return self._revision

    def status(self, session: Session) -> GraphStatus:
        with self.routing(session) as router:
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
        graph = _load(session)
        self._router = Router(graph, lm.Landmarks.none(graph.n))
        self._revision = revision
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
        _warm_kernels()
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


def _warm_kernels() -> None:
    """Compile (or load from numba's cache) every kernel before the first search needs it."""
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
    ids: list[str] = []
    in_service: list[bool] = []
    for node_id, serving in session.execute(select(orm.Node.id, orm.Node.in_service)):
        ids.append(node_id)
        in_service.append(bool(serving))
    owners: list[npt.NDArray[np.bytes_]] = []
    heads: list[npt.NDArray[np.bytes_]] = []
    weights: list[npt.NDArray[np.float64]] = []
    kinds: list[str] = []
    step_free: list[npt.NDArray[np.bool_]] = []
    two_way: list[npt.NDArray[np.bool_]] = []
    positions: list[npt.NDArray[np.int16]] = []
    query = _EDGES.execution_options(yield_per=LOAD_BATCH)
    for batch in session.execute(query).partitions():
        owner, to, w, kind, sf, direction, pos = zip(*batch, strict=True)
        owners.append(np.array([o.encode("ascii") for o in owner], dtype=np.bytes_))
        heads.append(np.array([t.encode("ascii") for t in to], dtype=np.bytes_))
        weights.append(np.array(w, np.float64))
        kinds.extend(kind)
        step_free.append(np.array(sf, np.bool_))
        two_way.append(np.array([d == "both" for d in direction], np.bool_))
        positions.append(np.array(pos, np.int16))
    table = EdgeTable(
        owner=np.concatenate(owners) if owners else np.zeros(0, np.bytes_),
        to=np.concatenate(heads) if heads else np.zeros(0, np.bytes_),
        difficulty=np.concatenate(weights) if weights else np.zeros(0),
        kind=kinds,
        step_free=np.concatenate(step_free) if step_free else np.zeros(0, np.bool_),
        two_way=np.concatenate(two_way) if two_way else np.zeros(0, np.bool_),
        position=np.concatenate(positions) if positions else np.zeros(0, np.int16),
    )
    return Graph.build(ids, [not s for s in in_service], table)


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
