"""The synthetic building: a seeded multi-floor graph of corridor cells, rooms and lift lobbies.

Corridor grids per floor, rooms with one or two doors, stair cores and lift
shafts between floors, 2 % ramps and 5 % one-way corridors (the generator of
bench/spikes/route_search), with node ids, the end that declares each edge and
its position there; the pairs to route between; and each node rendered as the
``NodeCreate`` body ``lom import`` would read.  A change here changes the cached
databases: bump ``database.FORMAT``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

KINDS = ("corridor", "door", "stairs", "lift", "ramp")
CORRIDOR, DOOR, STAIRS, LIFT, RAMP = range(len(KINDS))
ROLES = ("corridor", "room", "lift-lobby")
LETTER = ("c", "r", "l")


@dataclass
class Building:
    """Nodes (corridor cells, rooms, lift lobbies) and the edges each one declares."""

    ids: list[str]
    role: np.ndarray
    floor: np.ndarray
    xy: np.ndarray
    owner: np.ndarray
    to: np.ndarray
    kind: np.ndarray
    difficulty: np.ndarray
    two_way: np.ndarray
    position: np.ndarray

    @property
    def n(self) -> int:
        return len(self.ids)

    @property
    def step_free(self) -> np.ndarray:
        return self.kind != STAIRS

    def arcs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Directed arcs (src, dst, difficulty): each edge, and its mirror when two-way."""
        two = np.flatnonzero(self.two_way)
        src = np.concatenate([self.owner, self.to[two]])
        dst = np.concatenate([self.to, self.owner[two]])
        return src, dst, np.concatenate([self.difficulty, self.difficulty[two]])


def floors_for(n: int) -> int:
    return max(2, round(4 * (n / 1e4) ** 0.4))  # 4, 10 and 25 floors for 10^4, 10^5, 10^6


def generate(n_target: int, seed: int) -> Building:
    """The spike's building (common.generate), with ids, owners and positions."""
    rng = np.random.default_rng(seed)
    floors = floors_for(n_target)
    per_floor = n_target // floors
    n_lifts = max(3, n_target // 50_000)
    n_stairs = 2 * n_lifts
    rows_, n_corr = max(4, round(np.sqrt(per_floor * 0.70 / 2.0))), int(per_floor * 0.70)
    cols = n_corr // rows_
    n_corr = rows_ * cols
    n_rooms = per_floor - n_corr - n_lifts
    lift_at = rng.choice(n_corr, n_lifts, replace=False)
    stair_at = rng.choice(n_corr, n_stairs, replace=False)
    rr, cc = np.divmod(np.arange(n_corr), cols)
    us: list[np.ndarray] = []
    vs: list[np.ndarray] = []
    ks: list[np.ndarray] = []

    def link(u: np.ndarray, v: np.ndarray, kind: int) -> None:
        us.append(u)
        vs.append(v)
        ks.append(np.full(u.size, kind, np.uint8))

    role = np.empty(floors * per_floor, np.uint8)
    local = np.empty(floors * per_floor, np.int64)
    xy = np.empty((floors * per_floor, 2))
    for f in range(floors):
        base = f * per_floor
        cid = base + np.arange(n_corr)
        h = np.flatnonzero(cc < cols - 1)
        h = h[rng.random(h.size) < 0.95]  # corridor cells east-west, 95 % kept
        v = np.flatnonzero(rr < rows_ - 1)
        v = v[(rng.random(v.size) < 0.55) | (cc[v] == 0) | (cc[v] == cols - 1)]
        link(cid[h], cid[h + 1], CORRIDOR)
        link(cid[v], cid[v + cols], CORRIDOR)
        room = base + n_corr + np.arange(n_rooms)
        anchor = rng.integers(0, n_corr, n_rooms)
        link(room, cid[anchor], DOOR)
        two = np.flatnonzero(rng.random(n_rooms) < 0.10)  # a second door for 10 %
        a2 = anchor[two]
        link(room[two], cid[np.where(cc[a2] < cols - 1, a2 + 1, a2 - 1)], DOOR)
        lobby = base + n_corr + n_rooms + np.arange(n_lifts)
        link(lobby, cid[lift_at], DOOR)
        role[cid], role[room], role[lobby] = 0, 1, 2
        local[cid] = np.arange(n_corr)
        local[room] = np.arange(n_rooms)
        local[lobby] = np.arange(n_lifts)
        xy[cid] = np.column_stack([cc * 3.0, rr * 3.0])
        xy[room] = xy[cid[anchor]] + [1.5, 1.0]
        xy[lobby] = xy[cid[lift_at]] + [0.0, 1.5]
    lobbies = n_corr + n_rooms + np.arange(n_lifts)
    for f in range(floors - 1):
        lo, hi = f * per_floor, (f + 1) * per_floor
        link(lo + lobbies, hi + lobbies, LIFT)
        link(lo + stair_at, hi + stair_at, STAIRS)
    u, v, kind = np.concatenate(us), np.concatenate(vs), np.concatenate(ks)
    corridors = np.flatnonzero(kind == CORRIDOR)
    kind[corridors[rng.random(corridors.size) < 0.02]] = RAMP
    w = np.round(rng.uniform(1.0, 10.0, u.size), 2)
    candidates = np.flatnonzero((kind == CORRIDOR) | (kind == RAMP))
    one_way = np.zeros(u.size, bool)
    one_way[rng.choice(candidates, int(0.05 * u.size), replace=False)] = True
    flip = rng.random(u.size) < 0.5  # which end declares the edge
    owner, to = np.where(flip, v, u), np.where(flip, u, v)
    order = np.argsort(owner, kind="stable")
    counts = np.bincount(owner, minlength=role.size)
    starts = np.cumsum(counts) - counts
    position = np.empty(u.size, np.int16)
    position[order] = np.arange(u.size) - starts[owner[order]]
    floor = np.repeat(np.arange(floors), per_floor)
    ids = [
        f"b1-f{f + 1:02d}-{LETTER[r]}{k:05d}"
        for f, r, k in zip(floor.tolist(), role.tolist(), local.tolist(), strict=True)
    ]
    b = Building(ids, role, floor, xy, owner, to, kind, w, ~one_way, position)
    src, dst, _ = b.arcs()
    assert counts.max() <= 1024, "a node declares more edges than the model allows"
    assert np.unique(src * b.n + dst).size == src.size, "parallel arcs"
    assert not np.any(src == dst)
    return b


def make_pairs(b: Building, count: int, seed: int) -> tuple[list[tuple[int, int]], int]:
    """``count`` seeded pairs from the largest strongly connected component, and its size."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    src, dst, _ = b.arcs()
    graph = sp.csr_matrix((np.ones(src.size), (src, dst)), shape=(b.n, b.n))
    _, label = connected_components(graph, directed=True, connection="strong")
    nodes = np.flatnonzero(label == np.argmax(np.bincount(label)))
    rng = np.random.default_rng(seed + 1)
    found = []
    while len(found) < count:
        s, t = rng.choice(nodes, 2, replace=False)
        found.append((int(s), int(t)))
    return found, int(nodes.size)


def unreachable_pair(b: Building, s: int) -> tuple[int, int] | None:
    """A pair with no route (for the 422), if the building has one."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import breadth_first_order

    src, dst, _ = b.arcs()
    graph = sp.csr_matrix((np.ones(src.size), (src, dst)), shape=(b.n, b.n))
    reach = np.zeros(b.n, bool)
    reach[breadth_first_order(graph, s, return_predecessors=False)] = True
    if not reach.all():
        return s, int(np.flatnonzero(~reach)[0])
    back = np.zeros(b.n, bool)
    back[breadth_first_order(graph.T.tocsr(), s, return_predecessors=False)] = True
    return (int(np.flatnonzero(~back)[0]), s) if not back.all() else None


def owned_edges(b: Building) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Edge indices by owner (in position order), and each owner's first and count."""
    by_owner = np.argsort(b.owner, kind="stable")
    counts = np.bincount(b.owner, minlength=b.n)
    return by_owner, np.cumsum(counts) - counts, counts


def declared(b: Building, i: int, edges: tuple[np.ndarray, np.ndarray, np.ndarray]) -> list[int]:
    by_owner, first, counts = edges
    return by_owner[first[i] : first[i] + counts[i]].tolist()  # type: ignore[no-any-return]


def node_create(b: Building, i: int, owned: list[int]) -> dict[str, Any]:
    """Node ``i`` as a ``NodeCreate`` body: its name, place and the edges it declares."""
    role, floor = int(b.role[i]), int(b.floor[i]) + 1
    x, y = (float(c) for c in b.xy[i])
    label = {0: "Corridor", 1: "Room", 2: "Lift lobby"}[role]
    edges = [
        {
            "to": b.ids[int(b.to[e])],
            "difficulty": float(b.difficulty[e]),
            "kind": KINDS[int(b.kind[e])],
            "step_free": bool(b.kind[e] != STAIRS),
            "direction": "both" if b.two_way[e] else "one_way",
        }
        for e in owned
    ]
    return {
        "id": b.ids[i],
        "name": f"{label} {b.ids[i][3:]}",
        "kind": ROLES[role],
        "location": {
            "site": "bench",
            "building": "b1",
            "floor": str(floor),
            "room": b.ids[i][7:] if role == 1 else None,
            "x": x,
            "y": y,
            "z": 3.5 * (floor - 1),
        },
        "lom": {"adjacency": {"edges": edges}},
    }
