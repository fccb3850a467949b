"""A site's adjacency as flat arrays that edits patch in place.

Each node's adjacency model lists edges *from* it.  An edge becomes one arc
``owner -> to``; a two-way edge (``direction: both``) also becomes the
mirror arc ``to -> owner`` at the same difficulty.  Where both ends declare
the link, both arcs exist and a search takes the cheaper.  Arcs of the same
ends, kind and step-free flag count as one way in the k-best routes.

Layout (``n`` nodes, ``m`` arc slots): each node owns a run of slots in the
forward arrays (``f_*``) and a run in the reverse index (``r_arc``), given by
start, length and capacity per node.  A node whose run is full moves it to
the tail, so an edit costs O(degree) and never a rebuild; the holes it
leaves are reclaimed when they outgrow the live arcs (:meth:`compact`).
Per arc: 25 bytes forward, 4 reverse; per node: 26 bytes; ids live in one
fixed-width byte array, not a Python object per node.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from lom.adjacency import MAX_DIFFICULTY
from lom.routing.names import NodeNames

SLACK: Final = 1 / 16
"""Spare arc slots allocated at the tail, as a share of the arcs, for edits to grow into."""
MIN_RUN: Final = 4
"""Capacity of a relocated run, at least: a node gaining edges one by one moves rarely."""
MIRROR: Final = 1
"""Flag of an arc that is the reverse of a two-way edge declared by its head."""

Int32 = npt.NDArray[np.int32]
Int64 = npt.NDArray[np.int64]


@dataclass(frozen=True, slots=True)
class EdgeSpec:
    """One edge of a node's adjacency, as the graph needs it."""

    to: str
    difficulty: float
    kind: str
    step_free: bool
    two_way: bool
    position: int


@dataclass(frozen=True, slots=True)
class EdgeTable:
    """Every edge of a site, column-wise: the bulk form :meth:`Graph.build` takes."""

    owner: npt.NDArray[np.bytes_]
    to: npt.NDArray[np.bytes_]
    difficulty: npt.NDArray[np.float64]
    kind: Sequence[str] | npt.NDArray[np.str_]
    step_free: npt.NDArray[np.bool_]
    two_way: npt.NDArray[np.bool_]
    position: npt.NDArray[np.int16]


@dataclass(frozen=True, slots=True)
class Arc:
    """An arc as a route reports it: which edge of which node it comes from."""

    slot: int
    src: int
    dst: int
    difficulty: float
    kind: str
    step_free: bool
    mirror: bool
    owner: int
    position: int


class Graph:
    """Directed multigraph over node indices ``0..n-1``; not thread-safe (callers lock)."""

    def __init__(self, names: NodeNames) -> None:
        self.names = names
        n = len(names)
        self.kinds: list[str] = []
        self._kind_codes: dict[str, int] = {}
        self.alive = np.zeros(n, np.uint8)
        self.out_of_service = np.zeros(n, np.uint8)
        self.node_ok = np.zeros(n, np.uint8)
        """alive and in service: the mask every search applies."""
        self.f_start = np.zeros(n, np.int64)
        self.f_len = np.zeros(n, np.int32)
        self.f_cap = np.zeros(n, np.int32)
        self.r_start = np.zeros(n, np.int64)
        self.r_len = np.zeros(n, np.int32)
        self.r_cap = np.zeros(n, np.int32)
        self._alloc_arcs(0)
        self.f_used = 0
        self.r_used = 0
        self.arcs = 0
        self.min_difficulty = np.inf
        self.inserted: list[tuple[int, int, float]] = []
        """Arcs added since the log was last taken (landmarks check them)."""

    # ------------------------------------------------------------------ building

    @classmethod
    def build(
        cls,
        ids: Sequence[str] | npt.NDArray[np.bytes_],
        out_of_service: Iterable[bool] | npt.NDArray[np.bool_],
        edges: EdgeTable,
    ) -> Graph:
        """The graph of ``ids`` (which must include every edge's ends) in one vectorised pass."""
        names = NodeNames.from_ids(ids)
        graph = cls(names)
        n = len(names)
        graph.alive[:] = 1
        graph.out_of_service[:] = np.fromiter(out_of_service, np.uint8, count=n)
        graph._refresh_ok(np.arange(n))
        owner = names.indices(edges.owner)
        to = names.indices(edges.to)
        kinds, which = np.unique(np.asarray(edges.kind, dtype=np.str_), return_inverse=True)
        codes = np.array([graph.kind_code(str(k)) for k in kinds], np.int64)[which]
        cls_ = (codes * 2 + edges.step_free.astype(np.int64)).astype(np.uint16)
        two = np.flatnonzero(edges.two_way)
        src = np.concatenate([owner, to[two]]).astype(np.int32)
        dst = np.concatenate([to, owner[two]]).astype(np.int32)
        w = np.concatenate([edges.difficulty, edges.difficulty[two]]).astype(np.float64)
        # rows stored before difficulties were bounded: held at the bound, so no sum overflows
        np.minimum(w, MAX_DIFFICULTY, out=w)
        arc_cls = np.concatenate([cls_, cls_[two]])
        pos = np.concatenate([edges.position, edges.position[two]]).astype(np.int16)
        flags = np.concatenate(
            [np.zeros(owner.size, np.uint8), np.full(two.size, MIRROR, np.uint8)]
        )
        graph._lay_out(src, dst, w, arc_cls, pos, flags)
        return graph

    def copy(self) -> Graph:
        """A compact copy (same node indices) for work done without holding the graph's lock."""
        twin = Graph(self.names)
        twin.kinds = list(self.kinds)
        twin._kind_codes = dict(self._kind_codes)
        for attr in ("alive", "out_of_service", "node_ok"):
            setattr(twin, attr, getattr(self, attr).copy())
        for attr in ("f_start", "f_len", "f_cap", "r_start", "r_len", "r_cap"):
            setattr(twin, attr, np.zeros_like(getattr(self, attr)))
        slots = self.live_slots()
        twin._lay_out(
            self.f_src[slots],
            self.f_dst[slots],
            self.f_w[slots],
            self.f_cls[slots],
            self.f_pos[slots],
            self.f_flags[slots],
        )
        return twin

    def compact(self) -> None:
        """Pack the runs again, dropping the holes; node indices (and landmarks) stay valid."""
        slots = self.live_slots()
        self._lay_out(
            self.f_src[slots].copy(),
            self.f_dst[slots].copy(),
            self.f_w[slots].copy(),
            self.f_cls[slots].copy(),
            self.f_pos[slots].copy(),
            self.f_flags[slots].copy(),
        )

    def _lay_out(
        self,
        src: Int32,
        dst: Int32,
        w: npt.NDArray[np.float64],
        arc_cls: npt.NDArray[np.uint16],
        pos: npt.NDArray[np.int16],
        flags: npt.NDArray[np.uint8],
    ) -> None:
        n, m = self.n, src.size
        self._alloc_arcs(m + max(1024, int(m * SLACK)))
        order = np.argsort(src, kind="stable")
        counts = np.bincount(src, minlength=n).astype(np.int32)
        self.f_start[:] = np.cumsum(counts) - counts
        self.f_len[:] = counts
        self.f_cap[:] = counts
        self.f_src[:m] = src[order]
        self.f_dst[:m] = dst[order]
        self.f_w[:m] = w[order]
        self.f_cls[:m] = arc_cls[order]
        self.f_pos[:m] = pos[order]
        self.f_flags[:m] = flags[order]
        slot_of = np.empty(m, np.int64)
        slot_of[order] = np.arange(m)
        by_head = np.argsort(dst, kind="stable")
        rcounts = np.bincount(dst, minlength=n).astype(np.int32)
        self.r_start[:] = np.cumsum(rcounts) - rcounts
        self.r_len[:] = rcounts
        self.r_cap[:] = rcounts
        self.r_arc[:m] = slot_of[by_head]
        self.f_rpos[slot_of[by_head]] = np.arange(m, dtype=np.int32)
        self.f_used = self.r_used = self.arcs = m
        self.min_difficulty = float(w.min()) if m else np.inf

    def _alloc_arcs(self, capacity: int) -> None:
        self.f_src = np.zeros(capacity, np.int32)
        self.f_dst = np.zeros(capacity, np.int32)
        self.f_w = np.zeros(capacity, np.float64)
        self.f_cls = np.zeros(capacity, np.uint16)
        self.f_pos = np.zeros(capacity, np.int16)
        self.f_flags = np.zeros(capacity, np.uint8)
        self.f_rpos = np.zeros(capacity, np.int32)
        self.r_arc = np.zeros(capacity, np.int32)

    # ------------------------------------------------------------------ reading

    @property
    def n(self) -> int:
        return int(self.alive.size)

    def kind_code(self, kind: str) -> int:
        code = self._kind_codes.get(kind)
        if code is None:
            code = len(self.kinds)
            if code >= 2**15:
                raise OverflowError("more than 32768 edge kinds")
            self.kinds.append(kind)
            self._kind_codes[kind] = code
        return code

    def known_kind(self, kind: str) -> bool:
        return kind in self._kind_codes

    def index(self, node_id: str) -> int | None:
        """The node's index, or None when the graph holds no such live node."""
        i = self.names.index(node_id)
        return i if i is not None and self.alive[i] else None

    def arc(self, slot: int) -> Arc:
        flags = int(self.f_flags[slot])
        mirror = bool(flags & MIRROR)
        src, dst = int(self.f_src[slot]), int(self.f_dst[slot])
        cls_ = int(self.f_cls[slot])
        return Arc(
            slot=slot,
            src=src,
            dst=dst,
            difficulty=float(self.f_w[slot]),
            kind=self.kinds[cls_ >> 1],
            step_free=bool(cls_ & 1),
            mirror=mirror,
            owner=dst if mirror else src,
            position=int(self.f_pos[slot]),
        )

    def out_slots(self, u: int) -> range:
        start = int(self.f_start[u])
        return range(start, start + int(self.f_len[u]))

    def among(self, prefixes: Sequence[str], ids: npt.NDArray[np.bytes_]) -> Int64:
        """Indices of the nodes whose id starts with one of ``prefixes`` or is among ``ids``.

        An index may come twice (by its prefix and among ``ids``): a mask does not mind.
        """
        return np.concatenate([self.names.with_prefix(prefixes), self.names.find(ids)])

    def restricted(self, members: Int64) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8]]:
        """(usable, alive) masks as :attr:`node_ok` and :attr:`alive`, for ``members`` only.

        What a search limited to some nodes passes: the others are as absent.
        Removing nodes only lengthens distances, so landmark bounds stay
        admissible and the search exact.
        """
        ok = np.zeros(self.n, np.uint8)
        ok[members] = self.node_ok[members]
        alive = np.zeros(self.n, np.uint8)
        alive[members] = self.alive[members]
        return ok, alive

    def arcs_among(self, alive: npt.NDArray[np.uint8]) -> int:
        """Live arcs with both ends where ``alive`` (a (n,) 0/1 mask) says: O(their arcs)."""
        heads = np.flatnonzero(alive)
        lens = self.f_len[heads].astype(np.int64)
        total = int(lens.sum())
        if total == 0:
            return 0
        before = np.cumsum(lens) - lens
        slots = np.arange(total) + np.repeat(self.f_start[heads] - before, lens)
        return int(np.count_nonzero(alive[self.f_dst[slots]]))

    def nbytes(self) -> int:
        """Bytes held by the arrays (the names included)."""
        arrays = (
            self.alive,
            self.out_of_service,
            self.node_ok,
            self.f_start,
            self.f_len,
            self.f_cap,
            self.r_start,
            self.r_len,
            self.r_cap,
            self.f_src,
            self.f_dst,
            self.f_w,
            self.f_cls,
            self.f_pos,
            self.f_flags,
            self.f_rpos,
            self.r_arc,
        )
        return sum(a.nbytes for a in arrays) + self.names.nbytes()

    # ------------------------------------------------------------------ editing

    def ensure_node(self, node_id: str) -> int:
        """The node's index, adding it (with no arcs, not yet alive) when new."""
        i = self.names.index(node_id)
        if i is not None:
            return i
        i = self.names.add(node_id)
        if i >= self.alive.size:
            grow = max(1024, self.alive.size // 8)
            for attr in ("alive", "out_of_service", "node_ok", "f_len", "f_cap", "r_len", "r_cap"):
                old = getattr(self, attr)
                setattr(self, attr, np.concatenate([old, np.zeros(grow, old.dtype)]))
            for attr in ("f_start", "r_start"):
                old = getattr(self, attr)
                setattr(self, attr, np.concatenate([old, np.zeros(grow, old.dtype)]))
        return i

    def set_node(self, node_id: str, *, out_of_service: bool, edges: Sequence[EdgeSpec]) -> None:
        """Replace what ``node_id`` declares: its state and its edges (ends must be known)."""
        u = self.ensure_node(node_id)
        self._drop_owned(u)
        self.alive[u] = 1
        self.out_of_service[u] = out_of_service
        self._refresh_ok(np.array([u]))
        for edge in edges:
            v = self.names.index(edge.to)
            if v is None:
                raise KeyError(edge.to)
            cls_ = self.kind_code(edge.kind) * 2 + int(edge.step_free)
            w = min(edge.difficulty, MAX_DIFFICULTY)  # as in build
            self._insert(u, v, w, cls_, edge.position, 0)
            if edge.two_way:
                self._insert(v, u, w, cls_, edge.position, MIRROR)

    def remove_node(self, node_id: str) -> None:
        """Forget a deleted node: its arcs go, its index stays (dead) until a rebuild."""
        u = self.names.index(node_id)
        if u is None:
            return
        self._drop_owned(u)
        self.alive[u] = 0
        self._refresh_ok(np.array([u]))

    def take_inserted(self) -> list[tuple[int, int, float]]:
        taken, self.inserted = self.inserted, []
        return taken

    def _refresh_ok(self, nodes: npt.NDArray[np.int64]) -> None:
        self.node_ok[nodes] = self.alive[nodes] & (1 - self.out_of_service[nodes])

    def _drop_owned(self, u: int) -> None:
        # declared arcs leave u; mirrors of u's two-way edges enter it
        start = int(self.f_start[u])
        for slot in range(start + int(self.f_len[u]) - 1, start - 1, -1):
            if not self.f_flags[slot] & MIRROR:
                self._remove(slot)
        rstart = int(self.r_start[u])
        for j in range(rstart + int(self.r_len[u]) - 1, rstart - 1, -1):
            slot = int(self.r_arc[j])
            if self.f_flags[slot] & MIRROR:
                self._remove(slot)

    def _remove(self, slot: int) -> None:
        """Take the arc out of both runs, filling each hole with the run's last entry."""
        u, v = int(self.f_src[slot]), int(self.f_dst[slot])
        j = int(self.f_rpos[slot])
        rlast = int(self.r_start[v]) + int(self.r_len[v]) - 1
        moved = int(self.r_arc[rlast])
        self.r_arc[j] = moved
        self.f_rpos[moved] = j
        self.r_len[v] -= 1
        last = int(self.f_start[u]) + int(self.f_len[u]) - 1
        if last != slot:
            self._move_arc(last, slot)
        self.f_len[u] -= 1
        self.arcs -= 1

    def _move_arc(self, src_slot: int, dst_slot: int) -> None:
        for a in (self.f_src, self.f_dst, self.f_w, self.f_cls, self.f_pos, self.f_flags):
            a[dst_slot] = a[src_slot]
        j = int(self.f_rpos[src_slot])
        self.f_rpos[dst_slot] = j
        self.r_arc[j] = dst_slot

    def _insert(self, u: int, v: int, w: float, cls_: int, position: int, flags: int) -> None:
        if self.f_len[u] == self.f_cap[u]:
            self._relocate_forward(u)
        if self.r_len[v] == self.r_cap[v]:
            self._relocate_reverse(v)
        slot = int(self.f_start[u]) + int(self.f_len[u])
        self.f_src[slot] = u
        self.f_dst[slot] = v
        self.f_w[slot] = w
        self.f_cls[slot] = cls_
        self.f_pos[slot] = position
        self.f_flags[slot] = flags
        self.f_len[u] += 1
        j = int(self.r_start[v]) + int(self.r_len[v])
        self.r_arc[j] = slot
        self.f_rpos[slot] = j
        self.r_len[v] += 1
        self.arcs += 1
        self.min_difficulty = min(self.min_difficulty, w)
        self.inserted.append((u, v, w))

    def _relocate_forward(self, u: int) -> None:
        length = int(self.f_len[u])
        cap = max(MIN_RUN, 2 * length)
        self._reserve_forward(cap)
        old, new = int(self.f_start[u]), self.f_used
        for k in range(length):
            self._move_arc(old + k, new + k)
        self.f_start[u] = new
        self.f_cap[u] = cap
        self.f_used += cap

    def _relocate_reverse(self, v: int) -> None:
        length = int(self.r_len[v])
        cap = max(MIN_RUN, 2 * length)
        self._reserve_reverse(cap)
        old, new = int(self.r_start[v]), self.r_used
        self.r_arc[new : new + length] = self.r_arc[old : old + length]
        self.f_rpos[self.r_arc[new : new + length]] = np.arange(new, new + length, dtype=np.int32)
        self.r_start[v] = new
        self.r_cap[v] = cap
        self.r_used += cap

    def _reserve_forward(self, extra: int) -> None:
        need = self.f_used + extra
        if need <= self.f_src.size:
            return
        size = max(need, self.f_src.size + self.f_src.size // 4 + 1024)
        for attr in ("f_src", "f_dst", "f_w", "f_cls", "f_pos", "f_flags", "f_rpos"):
            old = getattr(self, attr)
            grown = np.zeros(size, old.dtype)
            grown[: old.size] = old
            setattr(self, attr, grown)

    def _reserve_reverse(self, extra: int) -> None:
        need = self.r_used + extra
        if need <= self.r_arc.size:
            return
        size = max(need, self.r_arc.size + self.r_arc.size // 4 + 1024)
        grown = np.zeros(size, np.int32)
        grown[: self.r_arc.size] = self.r_arc
        self.r_arc = grown

    def wasted(self) -> float:
        """Share of the used slots that are holes left by moved runs."""
        used = max(1, self.f_used)
        return 1.0 - self.arcs / used

    def live_slots(self) -> Int64:
        """Slots holding a live arc, (arcs,) int64: inside their tail's current run."""
        slots = np.arange(self.f_used, dtype=np.int64)
        u = self.f_src[: self.f_used]
        start = self.f_start[u]
        live: Int64 = slots[(slots >= start) & (slots < start + self.f_len[u])]
        return live
