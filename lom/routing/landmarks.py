"""Landmark tables for the ALT potentials, and keeping them valid under edits.

``lf[v, i]`` is the distance from landmark ``i`` to ``v`` and ``lt[v, i]``
the distance from ``v`` to it, (n, L) float32; unreachable is ``BIG``.
By the triangle inequality they bound every distance from below, which is
what lets A* skip most of the graph and still be exact.

Exactness under rounding: float32 entries are off by at most ``delta``, so
potentials are scaled by ``1 - 8 * delta / w_min`` (``w_min`` the smallest
arc), which keeps them consistent on every arc.

Edits: a rising weight, a removed arc or node keeps every bound valid.  A
new arc (or a falling weight) can break a landmark; such a column is set to
zero (a bound of 0 is always valid) at once, so the next search is exact,
and recomputed later without holding up searches: :func:`column` may read
the graph while edits land, so :func:`verify` checks the new column against
every live arc before it is installed.  Consistency on every arc is all
exactness needs, however the column was computed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Final

import numpy as np
import numpy.typing as npt

from lom.routing import kernels
from lom.routing.graph import Graph

BIG: Final = float(2.0**30)
"""Stands for "unreachable" in a table: exact in float32 and far above any real route."""
SCALE_MARGIN: Final = 8.0
"""Rounding errors of a potential difference are under ``4 * delta``; twice that for safety."""

Table = npt.NDArray[np.float32]


@dataclass
class Landmarks:
    nodes: list[int] = field(default_factory=list)
    lf: Table = field(default_factory=lambda: np.zeros((0, 0), np.float32))
    lt: Table = field(default_factory=lambda: np.zeros((0, 0), np.float32))
    scale: float = 1.0
    largest: float = 0.0
    """Largest finite entry: sets the rounding bound ``delta``."""
    stale: set[int] = field(default_factory=set)
    """Columns zeroed by an edit and waiting to be recomputed."""

    @classmethod
    def none(cls, n: int) -> Landmarks:
        """No landmarks yet: potentials are 0 and the search is plain bidirectional Dijkstra."""
        return cls(lf=np.zeros((n, 0), np.float32), lt=np.zeros((n, 0), np.float32))

    def nbytes(self) -> int:
        return int(self.lf.nbytes + self.lt.nbytes)

    # ------------------------------------------------------------------ edits

    def fit(self, graph: Graph) -> None:
        """Grow the tables to the graph's node count (new nodes bound nothing: zeros)."""
        n = graph.n
        if self.lf.shape[0] < n:
            pad = np.zeros((n - self.lf.shape[0], self.lf.shape[1]), np.float32)
            self.lf = np.concatenate([self.lf, pad])
            self.lt = np.concatenate([self.lt, pad.copy()])
            # a zero row may break the triangle inequality of any column once arcs
            # reach the node; the arcs' own check (check) catches exactly that
        self.scale = self._scale(graph.min_difficulty)

    def check(self, arcs: list[tuple[int, int, float]]) -> None:
        """Zero every column that one of the new arcs ``(u, v, w)`` makes inconsistent."""
        if not arcs or not self.lf.shape[1]:
            return
        u = np.array([a[0] for a in arcs])
        v = np.array([a[1] for a in arcs])
        w = np.array([a[2] for a in arcs])
        broken = ~_consistent(self.lf, self.lt, u, v, w, self.largest)
        for column in np.flatnonzero(broken.any(axis=0)).tolist():
            self.lf[:, column] = 0.0
            self.lt[:, column] = 0.0
            self.stale.add(column)

    def install(self, graph: Graph, index: int, lf: Table, lt: Table) -> bool:
        """Put recomputed columns in place of stale column ``index`` if they verify."""
        largest = max(self.largest, _largest(lf[:, None], lt[:, None]))
        if not verify(graph, lf, lt, largest):
            return False
        self.lf[:, index] = lf[: self.lf.shape[0]]
        self.lt[:, index] = lt[: self.lt.shape[0]]
        self.largest = largest
        self.scale = self._scale(graph.min_difficulty)
        self.stale.discard(index)
        return True

    def _scale(self, min_difficulty: float) -> float:
        if not np.isfinite(min_difficulty) or self.largest == 0.0:
            return 1.0
        delta = self.largest * float(np.finfo(np.float32).eps)
        return max(0.0, 1.0 - SCALE_MARGIN * delta / min_difficulty)


def choose(graph: Graph, count: int, seed: int = 1) -> Landmarks:
    """Farthest-point landmarks: each new one as far as possible from those chosen.

    Spread landmarks give the tightest bounds for the fewest tables; the
    first starts from the farthest node of a seeded random one.
    """
    alive = np.flatnonzero(graph.alive)
    found = Landmarks.none(graph.n)
    if not alive.size or count <= 0:
        return found
    rng = np.random.default_rng(seed)
    start = int(alive[rng.integers(alive.size)])
    reach = _from(graph, start)
    current = int(np.argmax(np.where(np.isfinite(reach), reach, -1.0)))
    nearest = np.full(graph.n, np.inf)
    lf = np.empty((graph.n, count), np.float32)
    lt = np.empty((graph.n, count), np.float32)
    for i in range(count):
        found.nodes.append(current)
        out = _from(graph, current)
        lf[:, i] = np.where(np.isfinite(out), out, BIG)
        lt[:, i] = _to_table(graph, current)
        np.minimum(nearest, out, out=nearest)
        candidates = np.where(np.isfinite(nearest) & (graph.alive == 1), nearest, -1.0)
        current = int(np.argmax(candidates))
    found.lf, found.lt = lf, lt
    found.largest = _largest(lf, lt)
    found.scale = found._scale(graph.min_difficulty)
    return found


def column(graph: Graph, landmark: int) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """One landmark's two columns, for a recomputation."""
    out = _from(graph, landmark)
    return np.where(np.isfinite(out), out, BIG).astype(np.float32), _to_table(graph, landmark)


VERIFY_CHUNK: Final = 1 << 18
"""Arcs checked at a time, to bound the temporaries on a big graph."""


def verify(graph: Graph, lf: Table, lt: Table, largest: float) -> bool:
    """Whether columns ``lf, lt`` (n,) are consistent on every live arc, up to rounding.

    ``largest`` is the largest finite entry they hold (it bounds the rounding).
    """
    if lf.shape[0] < graph.n:
        return False
    slots = graph.live_slots()
    for start in range(0, slots.size, VERIFY_CHUNK):
        chunk = slots[start : start + VERIFY_CHUNK]
        ok = _consistent(
            lf[:, None],
            lt[:, None],
            graph.f_src[chunk],
            graph.f_dst[chunk],
            graph.f_w[chunk],
            largest,
        )
        if not ok.all():
            return False
    return True


def _consistent(
    lf: Table,
    lt: Table,
    u: npt.NDArray[np.integer],
    v: npt.NDArray[np.integer],
    w: npt.NDArray[np.float64],
    largest: float,
) -> npt.NDArray[np.bool_]:
    """(arcs, L) bool: the triangle inequality of each arc ``u -> v`` in each column.

    Rounding to float32 may break it by up to ``2 * delta`` on any arc, the
    original ones included; the potentials' scale absorbs that much.
    """
    rounding = 2.0 * largest * float(np.finfo(np.float32).eps)
    weight = w[:, None] + rounding
    lf_u, lf_v = lf[u].astype(np.float64), lf[v].astype(np.float64)
    lt_u, lt_v = lt[u].astype(np.float64), lt[v].astype(np.float64)
    ok: npt.NDArray[np.bool_] = (lf_v <= lf_u + weight) & (lt_u <= lt_v + weight)
    return ok


def _from(graph: Graph, s: int) -> npt.NDArray[np.float64]:
    result: npt.NDArray[np.float64] = kernels.one_to_all(
        s, graph.f_start, graph.f_len, graph.f_dst, graph.f_dst, graph.f_w, True
    )
    return result


def _to_table(graph: Graph, s: int) -> npt.NDArray[np.float32]:
    back = kernels.one_to_all(
        s, graph.r_start, graph.r_len, graph.r_arc, graph.f_src, graph.f_w, False
    )
    return np.where(np.isfinite(back), back, BIG).astype(np.float32)


def _largest(lf: Table, lt: Table) -> float:
    finite = [float(t[t < BIG].max()) for t in (lf, lt) if (t < BIG).any()]
    return max(finite, default=0.0)
