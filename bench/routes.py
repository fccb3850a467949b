"""Route search (issue 6): one exact route between two nodes of a multi-floor building.

Buildings of 10^4, 10^5 and 10^6 nodes (bench/spikes/route_search's
generator, seeded: corridor grids per floor, rooms with doors, stair cores
and lift shafts between floors, 2 % ramps, 5 % one-way corridors), and
seeded pairs from the largest strongly connected component.

1. In process: ``lom.routing`` (``Graph.build`` from an ``EdgeTable``,
   farthest-point landmarks, ``Router.shortest``) against the peer,
   networkx's ``bidirectional_dijkstra`` on a ``DiGraph`` of the same arcs,
   on the same pairs in the same run.  Every cost must agree within 1e-9
   relative.  Target: at least 20x networkx at 10^5.
2. Through the API: ``lom serve`` over a SQLite database holding the
   building, ``GET /api/v1/routes?from=A&to=B`` for the same pairs, one
   client, sequential, keep-alive.  Target: p50 < 10 ms at 10^5.
3. Server memory: resident set before the first route request and once the
   graph and landmarks are ready.  Target: the graph in under 300 MiB at 10^6.
4. Edit visibility: a cheap edge added through ``PATCH .../lom/adjacency``
   must show in the very next route.  Target: < 100 ms from the edit's answer.

The databases are written directly (migrations by ``lom db upgrade``, then
the rows ``lom import`` would write, built by the same storage functions)
and cached under var/bench/ by size, seed and schema; ``--rebuild`` makes
them afresh.

    python bench/routes.py [--sizes 1e4,1e5,1e6] [--pairs 200] [--json PATH]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing
import os
import shutil
import socket
import sqlite3
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from bench import _smoke as smoke  # noqa: E402
from bench._servers import admin_token  # noqa: E402
from bench._site import imported_rows  # noqa: E402

BIN = Path(sys.executable).parent
CACHE = ROOT / "var" / "bench"
FORMAT = 1
"""Bump when the generator or the rows it writes change: cached databases are keyed by it."""
KINDS = ("corridor", "door", "stairs", "lift", "ramp")
CORRIDOR, DOOR, STAIRS, LIFT, RAMP = range(len(KINDS))
ROLES = ("corridor", "room", "lift-lobby")
LETTER = ("c", "r", "l")
REL_TOL = 1e-9
API_P50_TARGET_MS = 10.0
GRAPH_MIB_TARGET = 300.0
EDIT_TARGET_MS = 100.0
RATIO_TARGET = 20.0
MIB = 1024 * 1024


def landmark_count(n: int) -> int:
    """The server's rule: ``LOM_ROUTE_LANDMARKS``, else 16, or 8 above ``MANY_NODES``."""
    if os.environ.get("LOM_ROUTE_LANDMARKS"):
        return int(os.environ["LOM_ROUTE_LANDMARKS"])
    try:
        from storage.route_graph import MANY_NODES
    except ImportError:  # the rule of the spike
        MANY_NODES = 300_000  # noqa: N806
    return 16 if n <= MANY_NODES else 8


# -- the building -----------------------------------------------------------------------------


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


# -- in process -------------------------------------------------------------------------------


def rss_mib(pid: int | str = "self") -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for {pid}")


def stats(seconds: list[float]) -> dict[str, float]:
    ms = np.asarray(seconds) * 1e3
    return {
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "mean_ms": float(ms.mean()),
        "n": int(ms.size),
    }


def agree(a: float, b: float) -> bool:
    return abs(a - b) <= REL_TOL * max(abs(a), abs(b), 1e-300)


def in_process(b: Building, pairs: list[tuple[int, int]], nx_pairs: int) -> dict[str, Any]:
    first_in_process = "lom.routing" not in sys.modules
    before_import = rss_mib()
    started = time.perf_counter()
    from lom.routing import landmarks
    from lom.routing.graph import EdgeTable, Graph
    from lom.routing.search import Router

    # the kernels once on a toy graph: numba compiles them, or loads its cache
    toy = Graph.build(
        ["a", "b"],
        [False, False],
        EdgeTable(
            np.array([b"a"]),
            np.array([b"b"]),
            np.array([1.0]),
            ["corridor"],
            np.array([True]),
            np.array([True]),
            np.zeros(1, np.int16),
        ),
    )
    Router(toy, landmarks.choose(toy, 1)).shortest(0, 1)
    warm_s = time.perf_counter() - started
    numba_mib = rss_mib() - before_import

    names = np.array(b.ids, dtype=np.bytes_)
    table = EdgeTable(
        owner=names[b.owner],
        to=names[b.to],
        difficulty=b.difficulty,
        kind=[KINDS[k] for k in b.kind.tolist()],
        step_free=b.step_free,
        two_way=b.two_way,
        position=b.position,
    )
    started = time.perf_counter()
    graph = Graph.build(b.ids, np.zeros(b.n, bool), table)
    build_s = time.perf_counter() - started
    count = landmark_count(b.n)
    started = time.perf_counter()
    marks = landmarks.choose(graph, count)
    landmarks_s = time.perf_counter() - started
    router = Router(graph, marks)

    def ix(i: int) -> int:
        found = graph.index(b.ids[i])
        assert found is not None
        return found

    ours: list[float] = []
    costs: list[float] = []
    hops: list[int] = []
    for s, t in pairs:
        si, ti = ix(s), ix(t)
        started = time.perf_counter()
        path = router.shortest(si, ti)
        ours.append(time.perf_counter() - started)
        assert path is not None, f"no route {b.ids[s]} -> {b.ids[t]}"
        arcs = np.array(path.arcs, np.int64)
        assert (path.nodes[0], path.nodes[-1]) == (si, ti), "the route's ends"
        assert np.array_equal(graph.f_src[arcs[1:]], graph.f_dst[arcs[:-1]]), "a broken route"
        assert agree(float(graph.f_w[arcs].sum()), path.cost), "a cost not its arcs' sum"
        costs.append(path.cost)
        hops.append(path.hops)
    scratch = sum(a.nbytes for a in (router.df, router.dr, router.pf, router.pr, router.pot)) + sum(
        a.nbytes for a in (router.sf, router.sr, router.ps, router.ban_node)
    )

    import networkx as nx

    before_nx = rss_mib()
    started = time.perf_counter()
    src, dst, w = b.arcs()
    order = np.lexsort((w, dst, src))  # the cheapest of parallel arcs first, kept
    src, dst, w = src[order], dst[order], w[order]
    first = np.ones(src.size, bool)
    first[1:] = (src[1:] != src[:-1]) | (dst[1:] != dst[:-1])
    peer = nx.DiGraph()
    peer.add_nodes_from(range(b.n))
    peer.add_weighted_edges_from(
        zip(src[first].tolist(), dst[first].tolist(), w[first].tolist(), strict=True)
    )
    nx_build_s = time.perf_counter() - started
    nx_mib = rss_mib() - before_nx
    theirs: list[float] = []
    for k, (s, t) in enumerate(pairs[:nx_pairs]):
        started = time.perf_counter()
        length, _ = nx.bidirectional_dijkstra(peer, s, t, weight="weight")
        theirs.append(time.perf_counter() - started)
        if not agree(float(length), costs[k]):
            raise AssertionError(
                f"{b.ids[s]} -> {b.ids[t]}: lom.routing {costs[k]!r}, networkx {length!r}"
            )
    del peer
    same = stats(ours[: len(theirs)])
    nx_stats = stats(theirs)
    return {
        "landmarks": count,
        "first_in_process": first_in_process,
        "warm_up_s": warm_s,
        "numba_rss_mib": numba_mib,
        "build_s": build_s,
        "landmarks_s": landmarks_s,
        "graph_mib": graph.nbytes() / MIB,
        "landmarks_mib": marks.nbytes() / MIB,
        "graph_and_landmarks_mib": (graph.nbytes() + marks.nbytes()) / MIB,
        "router_scratch_mib": scratch / MIB,
        "ours": stats(ours),
        "ours_on_nx_pairs": same,
        "networkx": nx_stats,
        "networkx_build_s": nx_build_s,
        "networkx_rss_mib": nx_mib,
        "ratio_p50": nx_stats["p50_ms"] / same["p50_ms"],
        "ratio_mean": nx_stats["mean_ms"] / same["mean_ms"],
        "costs_checked": len(theirs),
        "mean_hops": float(np.mean(hops)),
        "costs": costs,
    }


# -- the database -----------------------------------------------------------------------------

_BUILDING: Building | None = None
"""The building the render workers inherit (fork)."""
_OWNED: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None


def owned_edges(b: Building) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Edge indices by owner (in position order), and each owner's first and count."""
    by_owner = np.argsort(b.owner, kind="stable")
    counts = np.bincount(b.owner, minlength=b.n)
    return by_owner, np.cumsum(counts) - counts, counts


def declared(b: Building, i: int, edges: tuple[np.ndarray, np.ndarray, np.ndarray]) -> list[int]:
    by_owner, first, counts = edges
    return by_owner[first[i] : first[i] + counts[i]].tolist()  # type: ignore[no-any-return]


def _node(b: Building, i: int, owned: list[int]) -> dict[str, Any]:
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


def _render(span: tuple[int, int, Any]) -> tuple[list[dict[str, Any]], ...]:
    """Node, history and edge rows for nodes ``start..stop``, as ``lom import`` builds them."""
    from lom import rules
    from lom.control import NEURON_NV_LIMIT
    from lom.node import NodeCreate

    start, stop, now = span
    assert _BUILDING is not None
    assert _OWNED is not None
    b = _BUILDING
    node_rows, history, edges = [], [], []
    for i in range(start, stop):
        node = NodeCreate.model_validate(_node(b, i, declared(b, i, _OWNED)))
        rules.check_node(node, nv_limit=NEURON_NV_LIMIT)
        node_row, entry, node_edges = imported_rows(node, i + 1, now)
        node_rows.append(node_row)
        history.append(entry)
        edges += node_edges
    return node_rows, history, edges


def schema_key() -> str:
    """Alembic's head and the shape of a rendered node: a cached database must match both."""
    from alembic.script import ScriptDirectory

    from lom.node import NodePublic
    from storage import migrate, rows

    head = ScriptDirectory.from_config(migrate.alembic_config()).get_current_head()
    at = datetime(2000, 1, 1, tzinfo=UTC)
    probe = NodePublic.model_validate(
        {
            "id": "probe",
            "name": "Probe",
            "revision": 1,
            "created_at": at,
            "updated_at": at,
            "lom": {"adjacency": {"edges": [{"to": "probe", "difficulty": 1.0}]}},
        }
    )
    shape = rows.render(probe)[0].decode()
    digest = hashlib.sha1(f"{head}|{shape}|{FORMAT}".encode()).hexdigest()[:10]
    return f"{head}-{digest}"


def database(b: Building, seed: int, rebuild: bool) -> tuple[Path, float | None]:
    """The cached database of the building (built when missing), and the seconds a build took."""
    path = CACHE / f"routes-{b.n}-s{seed}-{schema_key()}.db"
    if path.exists() and not rebuild:
        return path, None
    CACHE.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".part")
    for stale in (partial, Path(f"{partial}-wal"), Path(f"{partial}-shm")):
        stale.unlink(missing_ok=True)
    started = time.perf_counter()
    env = {**os.environ, "LOM_DATABASE_URL": f"sqlite:///{partial}"}
    subprocess.run(
        [str(BIN / "lom"), "db", "upgrade"], env=env, check=True, capture_output=True, cwd=CACHE
    )
    fill(partial, b)
    check_rows(partial, b)
    with sqlite3.connect(partial) as con:
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.close()
    Path(f"{partial}-wal").unlink(missing_ok=True)
    Path(f"{partial}-shm").unlink(missing_ok=True)
    os.replace(partial, path)
    return path, time.perf_counter() - started


def progress(text: str) -> None:
    if sys.stdout.isatty():
        print(f"\r  {text:60s}\r", end="", flush=True)


def fill(path: Path, b: Building) -> None:
    """Insert the nodes, their history and edges in one transaction, as ``lom import`` does."""
    global _BUILDING, _OWNED
    from storage import adjacency, orm, rows
    from storage.config import Settings
    from storage.db import Database
    from storage.types import utcnow

    _BUILDING, _OWNED = b, owned_edges(b)
    now = utcnow()
    chunk = 10_000
    spans = [(s, min(s + chunk, b.n), now) for s in range(0, b.n, chunk)]
    database = Database.open(Settings(database_url=f"sqlite:///{path}"))
    try:
        fork = multiprocessing.get_context("fork")  # the workers inherit the building
        with (
            ProcessPoolExecutor(os.cpu_count() or 2, mp_context=fork) as pool,
            database.write() as s,
        ):
            assert rows.allocate_pks(s, orm.Node, b.n)[:1] == [1], "the database is not empty"
            edges: list[dict[str, Any]] = []
            for done, (node_rows, history, edge_rows) in enumerate(pool.map(_render, spans)):
                rows.insert_rows(s, orm.Node, node_rows)
                rows.insert_rows(s, orm.HistoryEntry, history)
                edges += edge_rows
                progress(f"writing {b.n:,} nodes: {min(1, (done + 1) * chunk / b.n):4.0%}")
            progress(f"writing {len(edges):,} edges")
            rows.insert_rows(s, orm.Edge, edges)
            adjacency.bump(s, adjacency.WHOLE_GRAPH)
            progress("")
    finally:
        database.dispose()
        _BUILDING = _OWNED = None


def check_rows(path: Path, b: Building, samples: int = 25) -> None:
    """Sampled nodes' cached documents say what their rows say; every edge leads to a node."""
    import orjson
    from sqlalchemy import func, select

    from storage import orm, rows
    from storage.config import Settings
    from storage.db import Database

    database = Database.open(Settings(database_url=f"sqlite:///{path}"))
    try:
        with database.read() as session:
            assert session.scalar(select(func.count()).select_from(orm.Node)) == b.n
            assert session.scalar(select(func.count()).select_from(orm.Edge)) == b.owner.size
            broken = session.connection().exec_driver_sql("PRAGMA foreign_key_check").all()
            assert not broken, f"rows break foreign keys: {broken[:5]}"
            rng = np.random.default_rng(3)
            for pk in rng.integers(1, b.n + 1, samples).tolist():
                node = session.get(orm.Node, pk)
                assert node is not None
                cached = orjson.loads(node.document)
                assert rows.document_from_rows(session, node) == cached, node.id
                lom = orjson.loads(rows.lom_slice(node.document, node.lom_offset))
                assert lom == cached["lom"], node.id
    finally:
        database.dispose()


# -- the server -------------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def serve(db: Path, work: Path) -> tuple[subprocess.Popen[bytes], str, Path]:
    """``lom serve`` over ``db`` on a free port, once it answers; the process, URL and log."""
    port = free_port()
    log = work / "server.log"
    env = {
        **os.environ,
        "LOM_DATABASE_URL": f"sqlite:///{db}",
        "LOM_LOG_LEVEL": "warning",
        "LOM_RATE_PER_S": "0",  # one client as fast as it can: what the limit stops
        "LOM_ANONYMOUS_RATE_PER_S": "0",
    }
    with log.open("wb") as out:
        proc = subprocess.Popen(
            [str(BIN / "lom"), "serve", "--host", "127.0.0.1", "--port", str(port)],
            env=env,
            cwd=work,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"lom serve exited:\n{log.read_text()[-3000:]}")
        try:
            if httpx.get(base + "/api/v1/health", timeout=5).status_code == 200:
                return proc, base, log
        except httpx.TransportError:
            pass
        time.sleep(0.1)
    proc.kill()
    raise SystemExit("lom serve did not start")


def check_nodes(api: httpx.Client, b: Building, samples: int = 5) -> int:
    """The server reads sampled nodes with the adjacency the building gave them."""
    rng = np.random.default_rng(11)
    owned = owned_edges(b)
    for i in rng.integers(0, b.n, samples).tolist():
        got = api.get(f"/nodes/{b.ids[i]}")
        assert got.status_code == 200, f"GET /nodes/{b.ids[i]}: {got.status_code} {got.text}"
        want = _node(b, i, declared(b, i, owned))["lom"]["adjacency"]["edges"]
        edges = got.json()["lom"]["adjacency"]["edges"]
        fields = ("to", "difficulty", "kind", "step_free", "direction")
        assert [{k: e[k] for k in fields} for e in edges] == want, b.ids[i]
    return samples


def route(api: httpx.Client, s: str, t: str, **params: Any) -> tuple[float, httpx.Response]:
    started = time.perf_counter()
    got = api.get("/routes", params={"from": s, "to": t, **params})
    return time.perf_counter() - started, got


def graph_status(api: httpx.Client) -> dict[str, Any] | None:
    """``GET /routes/graph`` (revision, size, landmarks ready and wanted), when served."""
    got = api.get("/routes/graph")
    if got.status_code != 200:
        return None
    found: dict[str, Any] = got.json()
    return found if "landmarks_wanted" in found else None


def settle(
    api: httpx.Client, pid: int, probes: list[tuple[str, str]], timeout: float
) -> dict[str, Any]:
    """Wait for the landmarks: by ``GET /routes/graph`` when the server has it, else by
    route requests until their latency and the resident set stop moving."""
    started = time.monotonic()
    status = graph_status(api)
    if status is not None:
        while time.monotonic() - started < timeout:
            if status["landmarks"] >= status["landmarks_wanted"] and not status["stale_landmarks"]:
                return {"how": "GET /routes/graph", "seconds": time.monotonic() - started, **status}
            time.sleep(0.1)
            status = graph_status(api) or status
        return {"how": "timeout", "seconds": time.monotonic() - started, **status}
    history: list[tuple[float, float]] = []
    while time.monotonic() - started < timeout:
        times = [route(api, s, t)[0] for s, t in probes]
        history.append((float(np.median(times)) * 1e3, rss_mib(pid)))
        if len(history) >= 6 and time.monotonic() - started >= 3:
            lat = [h[0] for h in history[-5:]]
            mem = [h[1] for h in history[-5:]]
            if max(mem) - min(mem) < 2.0 and max(lat) <= 1.3 * min(lat) + 0.2:
                return {"how": "latency and RSS stable", "seconds": time.monotonic() - started}
        time.sleep(0.25)
    return {"how": "timeout", "seconds": time.monotonic() - started}


def baseline_rss(work: Path) -> float:
    """RSS of a server over an empty database once its (empty) graph is loaded: the peer
    of the memory figure, since the server loads the graph at start-up."""
    empty = work / "empty.db"
    env = {**os.environ, "LOM_DATABASE_URL": f"sqlite:///{empty}"}
    subprocess.run(
        [str(BIN / "lom"), "db", "upgrade"], env=env, check=True, capture_output=True, cwd=work
    )
    proc, base, _ = serve(empty, work)
    try:
        with httpx.Client(base_url=base + "/api/v1", timeout=60) as api:
            api.get("/routes/graph")
            time.sleep(1.0)
            return rss_mib(proc.pid)
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def through_api(
    b: Building, db: Path, pairs: list[tuple[int, int]], costs: list[float]
) -> dict[str, Any]:
    work = Path(tempfile.mkdtemp(prefix="routes-", dir=CACHE))
    out: dict[str, Any] = {}
    try:
        out["rss_before_mib"] = baseline_rss(work)
        served = work / "bench.db"
        shutil.copyfile(db, served)
        auth = {"Authorization": f"Bearer {admin_token(f'sqlite:///{served}')}"}
        started = time.monotonic()
        proc, base, log = serve(served, work)
        try:
            with httpx.Client(base_url=base + "/api/v1", headers=auth, timeout=300) as api:
                out["nodes_checked"] = check_nodes(api, b)
                names = [(b.ids[s], b.ids[t]) for s, t in pairs]
                took, got = route(api, *names[0])
                out["first_request_ms"] = took * 1e3
                out["first_answer_after_start_s"] = time.monotonic() - started
                if got.status_code != 200:
                    out["missing"] = f"GET /routes answered {got.status_code}: {got.text[:300]}"
                    return out
                out["rss_after_first_mib"] = rss_mib(proc.pid)
                out["settle"] = settle(api, proc.pid, names[1:9], 300.0 if b.n > 300_000 else 60.0)
                out["rss_ready_mib"] = rss_mib(proc.pid)
                out["rss_growth_mib"] = out["rss_ready_mib"] - out["rss_before_mib"]
                times, wrong = [], []
                for (s, t), cost in zip(names, costs, strict=True):
                    took, got = route(api, s, t)
                    times.append(took)
                    body = got.json() if got.status_code == 200 else {}
                    if got.status_code != 200 or not agree(float(body["cost"]), cost):
                        wrong.append((s, t, got.status_code, body.get("cost"), cost))
                    elif body["nodes"][0] != s or body["nodes"][-1] != t:
                        wrong.append((s, t, "ends", body["nodes"][:1], body["nodes"][-1:]))
                out["routes"] = stats(times)
                out["wrong"] = wrong[:5]
                out["wrong_count"] = len(wrong)
                out["rss_after_routes_mib"] = rss_mib(proc.pid)
                for name, phase in (
                    ("contract", lambda: contract(api, b, pairs[0][0])),
                    ("edit", lambda: edit_visibility(api, b, names, costs)),
                ):
                    try:
                        out[name] = phase()
                    except (httpx.HTTPError, AssertionError, KeyError, ValueError) as exc:
                        out[name] = {"error": f"{type(exc).__name__}: {exc}"}
        finally:
            proc.terminate()
            proc.wait(timeout=30)
            tail = log.read_text(errors="replace").strip()
            if tail:
                out["server_log_tail"] = tail[-3000:]
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return out


def contract(api: httpx.Client, b: Building, s: int) -> dict[str, Any]:
    """The statuses the contract promises: 404 for an unknown node, 422 for no route."""
    found: dict[str, Any] = {}
    _, got = route(api, b.ids[s], "b1-f99-x99999")
    found["unknown_node"] = [got.status_code, got.headers.get("content-type")]
    none = unreachable_pair(b, s)
    if none is not None:
        _, got = route(api, b.ids[none[0]], b.ids[none[1]])
        found["no_route"] = [got.status_code, got.headers.get("content-type")]
    return found


def edit_visibility(
    api: httpx.Client, b: Building, names: list[tuple[str, str]], costs: list[float]
) -> dict[str, Any]:
    """Add a cheap one-way corridor s -> t to a pair's start; time until routes use it."""
    src, dst, _ = b.arcs()
    neighbours = set(zip(src.tolist(), dst.tolist(), strict=True))
    index = {name: i for i, name in enumerate(b.ids)}
    s = t = ""
    cost = 0.0
    for (s, t), cost in zip(names, costs, strict=True):
        if cost > 10 and (index[s], index[t]) not in neighbours:
            break
    difficulty = round(cost / 2, 3)
    got = api.get(f"/nodes/{s}/lom/adjacency")
    assert got.status_code == 200, got.text
    edges = got.json()["edges"]
    edges.append({"to": t, "difficulty": difficulty, "kind": "corridor", "direction": "one_way"})
    started = time.perf_counter()
    patched = api.patch(
        f"/nodes/{s}/lom/adjacency",
        content=json.dumps({"edges": edges}),
        headers={"content-type": "application/merge-patch+json", "if-match": got.headers["etag"]},
    )
    answered = time.perf_counter()
    assert patched.status_code == 200, patched.text
    out: dict[str, Any] = {
        "pair": [s, t],
        "old_cost": cost,
        "new_cost": difficulty,
        "patch_ms": (answered - started) * 1e3,
        "visible_after_ms": None,
        "requests_until_visible": None,
        "failures": [],
    }
    requests = 0
    while time.perf_counter() - answered < 10 and len(out["failures"]) < 5:
        try:
            took, got = route(api, s, t)
        except httpx.TransportError as exc:
            out["failures"].append(f"{type(exc).__name__}: {exc}")
            continue
        requests += 1
        if requests == 1:
            out["first_request_ms"] = took * 1e3
        if got.status_code != 200:
            out["failures"].append(f"{got.status_code}: {got.text[:200]}")
        elif agree(float(got.json()["cost"]), difficulty):
            out["visible_after_ms"] = (time.perf_counter() - answered) * 1e3
            out["requests_until_visible"] = requests
            break
    if out["visible_after_ms"] is None:
        return out
    out["next_request_ms"] = route(api, s, t)[0] * 1e3
    out["routes_after_edit"] = stats([route(api, a, z)[0] for a, z in names[1:51]])
    status = graph_status(api)
    if status is not None:
        out["stale_landmarks"] = status["stale_landmarks"]
        started = time.perf_counter()
        while status["stale_landmarks"] and time.perf_counter() - started < 120:
            time.sleep(0.1)
            status = graph_status(api) or status
        out["landmarks_recomputed_s"] = time.perf_counter() - answered
        out["routes_after_recompute"] = stats([route(api, a, z)[0] for a, z in names[1:51]])
    return out


# -- the report -------------------------------------------------------------------------------


def parse_sizes(text: str) -> list[int]:
    return [int(float(part)) for part in text.split(",") if part.strip()]


def verdict(ok: bool) -> str:
    return "ok" if ok else "MISS"


def report(n: int, figures: dict[str, Any]) -> None:
    p = figures["in_process"]
    print(
        f"\n{n:,} nodes, {figures['arcs']:,} arcs, {figures['floors']} floors; "
        f"pairs from the largest SCC ({figures['scc']:,} nodes), mean {p['mean_hops']:.0f} hops"
    )
    print(
        f"  build {p['build_s'] * 1e3:.0f} ms, {p['landmarks']} landmarks "
        f"{p['landmarks_s']:.2f} s, graph {p['graph_mib']:.1f} + landmarks "
        f"{p['landmarks_mib']:.1f} = {p['graph_and_landmarks_mib']:.1f} MiB "
        f"(router scratch {p['router_scratch_mib']:.1f} MiB)"
        + (
            f"; kernels warm-up {p['warm_up_s']:.2f} s, numba +{p['numba_rss_mib']:.0f} MiB RSS"
            if p["first_in_process"]
            else ""
        )
    )
    print(
        f"  networkx DiGraph: built in {p['networkx_build_s']:.1f} s, "
        f"+{p['networkx_rss_mib']:.0f} MiB RSS"
    )
    print(f"  {'in process, ms':28s} {'p50':>9s} {'p99':>9s} {'mean':>9s} {'pairs':>6s}")
    rows_ = [("lom.routing", p["ours"]), ("networkx bidirectional", p["networkx"])]
    if p["networkx"]["n"] != p["ours"]["n"]:
        rows_.insert(1, ("lom.routing, networkx's pairs", p["ours_on_nx_pairs"]))
    for name, s in rows_:
        print(f"  {name:28s} {s['p50_ms']:9.3f} {s['p99_ms']:9.3f} {s['mean_ms']:9.3f} {s['n']:6d}")
    line = (
        f"  networkx / ours: p50 {p['ratio_p50']:.0f}x, mean {p['ratio_mean']:.0f}x; "
        f"costs agree within 1e-9 on all {p['costs_checked']} pairs"
    )
    if n == 100_000:
        line += f"   (target >= {RATIO_TARGET:.0f}x) [{verdict(p['ratio_p50'] >= RATIO_TARGET)}]"
    print(line)
    if n >= 1_000_000:
        mib = p["graph_and_landmarks_mib"]
        print(
            f"  graph and landmarks {mib:.0f} MiB (target < {GRAPH_MIB_TARGET:.0f}) "
            f"[{verdict(mib < GRAPH_MIB_TARGET)}]"
        )
    h = figures.get("http")
    if h is None:
        return
    if h.get("db_build_s") is not None:
        print(f"  database built in {h['db_build_s']:.0f} s: {h['db']} ({h['db_mib']:.0f} MiB)")
    print(
        f"  lom serve: {h['nodes_checked']} sampled nodes read back with their adjacency; "
        f"RSS of the same server over an empty database: {h['rss_before_mib']:.0f} MiB"
    )
    if "missing" in h:
        print(f"  GET /routes not available: {h['missing']}")
        return
    st = h["settle"]
    line = (
        f"  first GET /routes {h['first_request_ms']:.0f} ms, answered "
        f"{h['first_answer_after_start_s']:.1f} s after start-up (the graph loads then; RSS "
        f"{h['rss_after_first_mib']:.0f} MiB); landmarks ready {st['seconds']:.1f} s later "
        f"({st['how']}): RSS {h['rss_ready_mib']:.0f} MiB, +{h['rss_growth_mib']:.0f} MiB"
    )
    if "bytes" in st:
        line += f"; the server counts {st['bytes'] / MIB:.0f} MiB of arrays"
    print(line)
    r = h["routes"]
    line = (
        f"  GET /routes, sequential keep-alive: p50 {r['p50_ms']:.2f} ms, p99 "
        f"{r['p99_ms']:.2f} ms, mean {r['mean_ms']:.2f} ms ({r['n']} pairs, "
        f"{h['wrong_count']} wrong)"
    )
    if n == 100_000:
        line += f"   (target p50 < {API_P50_TARGET_MS:.0f} ms) "
        line += f"[{verdict(r['p50_ms'] < API_P50_TARGET_MS and not h['wrong_count'])}]"
    print(line)
    if h["wrong_count"]:
        print(f"    e.g. {h['wrong']}")
    if n >= 1_000_000:
        growth = h["rss_growth_mib"]
        line = f"  server memory for the graph (target < {GRAPH_MIB_TARGET:.0f} MiB): "
        if "bytes" in st:
            arrays = st["bytes"] / MIB
            line += f"its arrays {arrays:.0f} MiB [{verdict(arrays < GRAPH_MIB_TARGET)}], "
        line += (
            f"RSS growth {growth:.0f} MiB [{verdict(growth < GRAPH_MIB_TARGET)}] "
            "(against the empty-database server, numba loaded in both)"
        )
        print(line)
    print(f"  contract (status, content type): {h['contract']}")
    e = h.get("edit", {})
    if "error" in e:
        print(f"  edit: {e['error']}")
    elif e.get("visible_after_ms") is None:
        print(f"  edit: PATCH adjacency {e['patch_ms']:.1f} ms; never seen: {e['failures'][:2]}")
    elif e:
        seen = e["visible_after_ms"]
        ok = seen < EDIT_TARGET_MS and e["requests_until_visible"] == 1
        print(
            f"  edit: PATCH adjacency {e['patch_ms']:.1f} ms; {e['pair'][0]} -> {e['pair'][1]} "
            f"{e['old_cost']:.2f} -> {e['new_cost']:.3f} seen {seen:.2f} ms after its answer "
            f"(request {e['requests_until_visible']}); the next {e['next_request_ms']:.2f} ms"
            f"   (target < {EDIT_TARGET_MS:.0f} ms) [{verdict(ok)}]"
        )
        a = e["routes_after_edit"]
        line = (
            f"  {e.get('stale_landmarks', '?')} landmarks stale after the edit; 50 routes then: "
            f"p50 {a['p50_ms']:.2f} ms, p99 {a['p99_ms']:.2f} ms"
        )
        if "routes_after_recompute" in e:
            c = e["routes_after_recompute"]
            line += (
                f"; recomputed {e['landmarks_recomputed_s']:.1f} s after the edit, then "
                f"p50 {c['p50_ms']:.2f} ms, p99 {c['p99_ms']:.2f} ms"
            )
        print(line)
    if "Traceback" in h.get("server_log_tail", ""):
        last = h["server_log_tail"].strip().splitlines()[-1]
        print(f"  the server logged errors; the last: {last}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", default="1e4,1e5,1e6", help="node counts, comma-separated")
    parser.add_argument("--pairs", type=int, default=200)
    parser.add_argument(
        "--nx-pairs-1m", type=int, default=20, help="networkx's pairs from 10^6 nodes up"
    )
    parser.add_argument("--seed", type=int, default=12345)
    parser.add_argument("--rebuild", action="store_true", help="write the databases afresh")
    parser.add_argument("--no-server", action="store_true", help="in process only")
    parser.add_argument("--json", type=Path, help="write the figures there")
    args = smoke.parse(parser, sizes="2e3", pairs=20, nx_pairs_1m=5)
    results: dict[str, Any] = {"seed": args.seed, "pairs": args.pairs, "cpus": os.cpu_count()}
    results["sizes"] = {}
    for n in parse_sizes(args.sizes):
        started = time.perf_counter()
        b = generate(n, args.seed)
        pairs, scc = make_pairs(b, args.pairs, args.seed)
        figures: dict[str, Any] = {
            "nodes": b.n,
            "edges": int(b.owner.size),
            "arcs": int(b.owner.size + b.two_way.sum()),
            "floors": floors_for(n),
            "scc": scc,
            "generate_s": time.perf_counter() - started,
        }
        nx_pairs = args.pairs if n < 1_000_000 else min(args.pairs, args.nx_pairs_1m)
        figures["in_process"] = in_process(b, pairs, nx_pairs)
        costs = figures["in_process"].pop("costs")
        if not args.no_server:
            db, built = database(b, args.seed, args.rebuild)
            figures["http"] = through_api(b, db, pairs, costs)
            figures["http"].update(db=str(db.relative_to(ROOT)), db_build_s=built)
            figures["http"]["db_mib"] = db.stat().st_size / MIB
        figures["total_s"] = time.perf_counter() - started
        results["sizes"][str(n)] = figures
        report(n, figures)
        if args.json:
            args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
