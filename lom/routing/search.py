"""Exact least-difficulty routes under constraints, and the k best loopless ones.

:class:`Router` owns the per-search scratch arrays, so one router serves
one search at a time; the graph's holder serialises searches and edits.
Every search spends from a :class:`~lom.routing.budget.Budget` (unlimited
when none is given): over it, or stopped by its flag, the search raises.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from lom.routing import kernels
from lom.routing.budget import SEARCH_UNITS, Budget
from lom.routing.graph import Graph
from lom.routing.landmarks import Landmarks

NO_BANS: Final = np.zeros(0, np.int64)


@dataclass(frozen=True, slots=True)
class Constraints:
    step_free: bool = False
    """Only step-free arcs: no stairs, escalators, ladders or steps."""
    avoid: frozenset[str] = frozenset()
    """Edge kinds not to use."""
    max_hops: int | None = None

    def relaxed(self, *names: str) -> Constraints:
        """The same constraints without the named ones ("step_free", "avoid", "max_hops")."""
        return Constraints(
            step_free=self.step_free and "step_free" not in names,
            avoid=frozenset() if "avoid" in names else self.avoid,
            max_hops=None if "max_hops" in names else self.max_hops,
        )

    def active(self) -> list[str]:
        on = []
        if self.step_free:
            on.append("step_free")
        if self.avoid:
            on.append("avoid")
        if self.max_hops is not None:
            on.append("max_hops")
        return on


@dataclass(frozen=True, slots=True)
class Path:
    """A route as arc slots (in order) and the nodes it passes, ends included."""

    arcs: tuple[int, ...]
    nodes: tuple[int, ...]
    cost: float

    @property
    def hops(self) -> int:
        return len(self.arcs)


class Router:
    def __init__(self, graph: Graph, landmarks: Landmarks) -> None:
        self.graph = graph
        self.landmarks = landmarks
        self._gen = 0
        self._size = -1  # so that an empty graph gets its (empty) scratch arrays too
        self.fit()

    def fit(self) -> None:
        """Grow the scratch arrays to the graph (after nodes were added)."""
        n = self.graph.n
        if n <= self._size:
            return
        self._size = n
        self.df = np.empty(n, np.float64)
        self.dr = np.empty(n, np.float64)
        self.pf = np.empty(n, np.int32)
        self.pr = np.empty(n, np.int32)
        self.pot = np.empty(n, np.float64)
        self.sf = np.zeros(n, np.int32)
        self.sr = np.zeros(n, np.int32)
        self.ps = np.zeros(n, np.int32)
        self.ban_node = np.zeros(n, np.int32)
        self._hop_arrays: tuple[npt.NDArray[np.int32], ...] | None = None
        self._gen = 0
        self.landmarks.fit(self.graph)

    def _next_gen(self) -> int:
        self._gen += 1
        if self._gen >= 2**31 - 1:  # stamps would wrap: start them afresh
            for a in (self.sf, self.sr, self.ps, self.ban_node, *(self._hop_arrays or ())):
                a.fill(0)
            self._gen = 1
        return self._gen

    def banned_classes(self, constraints: Constraints) -> npt.NDArray[np.uint8]:
        """(2 * kinds,) uint8: 1 for each arc class the constraints rule out."""
        banned = np.zeros(max(2, 2 * len(self.graph.kinds)), np.uint8)
        if constraints.step_free:
            banned[0::2] = 1
        for kind in constraints.avoid:
            if self.graph.known_kind(kind):
                code = self.graph.kind_code(kind)
                banned[2 * code : 2 * code + 2] = 1
        return banned

    # ------------------------------------------------------------------ one route

    def shortest(
        self,
        s: int,
        t: int,
        constraints: Constraints = Constraints(),
        *,
        ban_nodes: Iterable[int] = (),
        ban_arcs: npt.NDArray[np.int64] = NO_BANS,
        banned: npt.NDArray[np.uint8] | None = None,
        node_ok: npt.NDArray[np.uint8] | None = None,
        budget: Budget | None = None,
    ) -> Path | None:
        """The least-cost route from ``s`` to ``t``, or None; exact.

        ``node_ok`` replaces the graph's mask of usable nodes (to ask what a
        closed node cuts off, or to search only the nodes a caller reaches).
        The search's expansions are spent from ``budget``.
        """
        g, lm = self.graph, self.landmarks
        if budget is None:
            budget = Budget.unlimited()
        ok = g.node_ok if node_ok is None else node_ok
        if banned is None:
            banned = self.banned_classes(constraints)
        ban_list = list(ban_nodes)
        gen = self._next_gen()
        self.ban_node[ban_list] = gen
        _, meet, expanded, status = kernels.bidirectional(
            s, t, g.f_start, g.f_len, g.f_src, g.f_dst, g.f_w, g.f_cls,
            g.r_start, g.r_len, g.r_arc, ok, banned, ban_arcs,
            lm.lf, lm.lt, lm.scale,
            self.df, self.dr, self.pf, self.pr, self.sf, self.sr, self.pot, self.ps,
            self.ban_node, gen, budget.left, budget.stop,
        )  # fmt: skip
        _account(budget, expanded + SEARCH_UNITS, status)
        if meet < 0:
            return None
        arcs = kernels.join_path(s, t, meet, g.f_src, g.f_dst, self.pf, self.pr)
        limit = constraints.max_hops
        if limit is None or arcs.size <= limit:
            return self._path(s, arcs)
        return self._hop_limited(s, t, limit, banned, ban_list, ban_arcs, ok, budget)

    def _hop_limited(
        self,
        s: int,
        t: int,
        limit: int,
        banned: npt.NDArray[np.uint8],
        ban_list: list[int],
        ban_arcs: npt.NDArray[np.int64],
        ok: npt.NDArray[np.uint8],
        budget: Budget,
    ) -> Path | None:
        g, lm = self.graph, self.landmarks
        if self._hop_arrays is None:
            n = self._size
            self._hop_arrays = tuple(np.zeros(n, np.int32) for _ in range(4))
        hops, hs, best, bs = self._hop_arrays
        gen = self._next_gen()
        self.ban_node[ban_list] = gen
        reached = kernels.hops_to(
            t, limit, g.r_start, g.r_len, g.r_arc, g.f_src, g.f_cls, ok, banned,
            self.ban_node, gen, hops, hs,
        )  # fmt: skip
        _account(budget, reached, kernels.DONE)
        cost, arcs, popped, status = kernels.hop_limited(
            s, t, limit, g.f_start, g.f_len, g.f_src, g.f_dst, g.f_w, g.f_cls, ok,
            banned, ban_arcs, lm.lf, lm.lt, lm.scale, self.ban_node, gen, hops, hs, best, bs,
            budget.left, budget.stop,
        )  # fmt: skip
        _account(budget, popped, status)
        if not np.isfinite(cost):
            return None
        return self._path(s, arcs)

    def _path(self, s: int, arcs: npt.NDArray[np.int64]) -> Path:
        g = self.graph
        slots = tuple(int(a) for a in arcs)
        cost = 0.0
        for a in slots:  # in route order, as a walker adds it up
            cost += float(g.f_w[a])
        nodes = (s, *(int(g.f_dst[a]) for a in slots))
        return Path(arcs=slots, nodes=nodes, cost=cost)

    # ------------------------------------------------------------------ k best

    def k_shortest(
        self,
        s: int,
        t: int,
        k: int,
        constraints: Constraints = Constraints(),
        *,
        node_ok: npt.NDArray[np.uint8] | None = None,
        budget: Budget | None = None,
    ) -> list[Path]:
        """The ``k`` least-cost loopless routes, cheapest first (Yen, 1971).

        Each new route leaves an accepted one at some node (the spur) and
        goes on by the best way that avoids the accepted routes' next arcs
        there and the nodes before the spur, so every route found is
        loopless and none is missed.  Routes differing only in a parallel
        arc of the same kind and step-free flag count as one.  ``node_ok``
        replaces the graph's mask of usable nodes, as in :meth:`shortest`;
        every spur search spends from the one ``budget``.
        """
        if budget is None:
            budget = Budget.unlimited()
        banned = self.banned_classes(constraints)
        first = self.shortest(s, t, constraints, banned=banned, node_ok=node_ok, budget=budget)
        if first is None:
            return []
        accepted = [first]
        keys = [self._key(first)]
        seen = set(keys)
        candidates: list[tuple[float, int, Path]] = []
        order = 0
        while len(accepted) < k:
            last, last_key = accepted[-1], keys[-1]
            for i in range(last.hops):
                spur = last.nodes[i]
                root = last.nodes[: i + 1]
                # routes that came the same way (same arcs' heads and classes, not
                # merely the same nodes: stairs and lift differ) leave by a banned arc
                bans: list[int] = []
                for path, key in zip(accepted, keys, strict=True):
                    if path.hops > i and key[:i] == last_key[:i]:
                        bans.extend(self._parallel(spur, path.arcs[i]))
                spur_limit = None if constraints.max_hops is None else constraints.max_hops - i
                spur_path = self.shortest(
                    spur,
                    t,
                    Constraints(max_hops=spur_limit),
                    ban_nodes=root[:-1],
                    ban_arcs=np.array(sorted(set(bans)), np.int64),
                    banned=banned,
                    node_ok=node_ok,
                    budget=budget,
                )
                if spur_path is not None:
                    path = self._path(s, np.array(last.arcs[:i] + spur_path.arcs, np.int64))
                    key = self._key(path)
                    if key not in seen:
                        seen.add(key)
                        order += 1
                        heapq.heappush(candidates, (path.cost, order, path))
            if not candidates:
                break
            _, _, best = heapq.heappop(candidates)
            accepted.append(best)
            keys.append(self._key(best))
        return accepted

    def _parallel(self, u: int, slot: int) -> list[int]:
        """The arcs out of ``u`` that count as the same way as ``slot``."""
        g = self.graph
        dst, cls_ = g.f_dst[slot], g.f_cls[slot]
        return [a for a in g.out_slots(u) if g.f_dst[a] == dst and g.f_cls[a] == cls_]

    def _key(self, path: Path) -> tuple[tuple[int, int], ...]:
        g = self.graph
        return tuple((int(g.f_dst[a]), int(g.f_cls[a])) for a in path.arcs)


def _account(budget: Budget, work: int, status: int) -> None:
    """Spend a kernel's work; a kernel that stopped early was over the budget or flagged."""
    budget.spend(work)
    if status == kernels.STOPPED:
        raise budget.over()  # the flag was not set (spend checked it): the work ran out
