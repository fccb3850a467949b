"""Node ids to dense indices and back, for millions of nodes.

A dict of a million ``str`` keys costs some 150 MiB; here the ids sit in
one fixed-width byte array (ids are ASCII slugs) with a sorted permutation
for lookups by binary search, and the few ids added since the last sort in
a small dict.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final

import numpy as np
import numpy.typing as npt

RESORT_AFTER: Final = 4096
"""Ids added since the last sort before the permutation is rebuilt."""


class NodeNames:
    def __init__(self, ids: npt.NDArray[np.bytes_]) -> None:
        self._ids = ids
        self._count = ids.size
        self._order = np.argsort(ids, kind="stable").astype(np.int32)
        ordered = ids[self._order]
        if ordered.size > 1 and np.any(ordered[1:] == ordered[:-1]):
            raise ValueError("duplicate node ids")
        self._sorted = self._count
        self._recent: dict[str, int] = {}
        self._ordered: npt.NDArray[np.bytes_] | None = None
        """The sorted ids themselves, made by the first :meth:`find` (a search's reach)."""

    @classmethod
    def from_ids(cls, ids: Sequence[str] | npt.NDArray[np.bytes_]) -> NodeNames:
        """From ids as strings or as an ASCII byte array (which is kept, not copied)."""
        if isinstance(ids, np.ndarray):
            return cls(ids)
        return cls(np.array([i.encode("ascii") for i in ids], dtype=np.bytes_))

    def __len__(self) -> int:
        return self._count

    def name(self, i: int) -> str:
        return bytes(self._ids[i]).decode("ascii")

    def index(self, node_id: str) -> int | None:
        recent = self._recent.get(node_id)
        if recent is not None:
            return recent
        try:
            key = node_id.encode("ascii")
        except UnicodeEncodeError:
            return None
        lo = self._bisect(key)
        if lo < self._sorted and self._ids[self._order[lo]] == key:
            return int(self._order[lo])
        return None

    def indices(self, keys: npt.NDArray[np.bytes_]) -> npt.NDArray[np.int64]:
        """Indices of many ids at once (every one must be present and sorted in)."""
        ordered = self._ids[self._order[: self._sorted]]
        at = np.searchsorted(ordered, keys)
        if keys.size and (at.max(initial=0) >= ordered.size or np.any(ordered[at] != keys)):
            raise KeyError("an edge names a node the graph does not hold")
        return self._order[at].astype(np.int64)

    def with_prefix(self, prefixes: Sequence[str]) -> npt.NDArray[np.int64]:
        """Indices of the ids starting with any of ``prefixes``, dead ones included, each once.

        Each prefix is a range of the sorted permutation, found by binary
        search: the cost is the matches' count, not the graph's size.
        """
        kept = sorted(set(prefixes))
        # a prefix another one starts is covered by it: the ranges left never overlap
        kept = [p for i, p in enumerate(kept) if not any(p.startswith(q) for q in kept[:i])]
        found: list[npt.NDArray[np.int32]] = []
        for prefix in kept:
            key = prefix.encode("ascii", "replace")
            lo = self._bisect(key)
            hi = self._bisect(key + b"\xff") if key else self._sorted
            found.append(self._order[lo:hi])
        recent = [i for node_id, i in self._recent.items() if node_id.startswith(tuple(kept))]
        found.append(np.array(recent, np.int32))
        return np.concatenate(found).astype(np.int64)

    def _bisect(self, key: bytes) -> int:
        """Where ``key`` would go among the sorted ids (the first id not below it)."""
        lo, hi = 0, self._sorted
        ids, order = self._ids, self._order
        while lo < hi:
            mid = (lo + hi) // 2
            if ids[order[mid]] < key:
                lo = mid + 1
            else:
                hi = mid
        return lo

    def find(self, keys: npt.NDArray[np.bytes_]) -> npt.NDArray[np.int64]:
        """Indices of the ids held among ``keys`` (the others are left out), in no set order."""
        if self._ordered is None:  # kept until the next resort: adding leaves it valid
            self._ordered = self._ids[self._order[: self._sorted]]
        ordered = self._ordered
        keys = np.sort(keys)  # in order, the binary searches walk memory in order: 2x faster
        at = np.minimum(np.searchsorted(ordered, keys), max(ordered.size - 1, 0))
        hit = ordered[at] == keys if ordered.size else np.zeros(keys.size, np.bool_)
        out = [self._order[at[hit]].astype(np.int64)]
        if self._recent:
            late = [self._recent.get(k.decode("ascii")) for k in keys[~hit].tolist()]
            out.append(np.array([i for i in late if i is not None], np.int64))
        return np.concatenate(out)

    def add(self, node_id: str) -> int:
        key = node_id.encode("ascii")
        if len(key) > self._ids.dtype.itemsize:
            self._ids = self._ids.astype(f"S{len(key)}")
        if self._count == self._ids.size:
            grown = np.zeros(max(1024, self._count + self._count // 8), self._ids.dtype)
            grown[: self._count] = self._ids[: self._count]
            self._ids = grown
        i = self._count
        self._ids[i] = key
        self._count += 1
        self._recent[node_id] = i
        if len(self._recent) >= RESORT_AFTER:
            self._resort()
        return i

    def _resort(self) -> None:
        self._order = np.argsort(self._ids[: self._count], kind="stable").astype(np.int32)
        self._sorted = self._count
        self._recent.clear()
        self._ordered = None

    def nbytes(self) -> int:
        held = 0 if self._ordered is None else self._ordered.nbytes
        return int(self._ids.nbytes + self._order.nbytes + held)
