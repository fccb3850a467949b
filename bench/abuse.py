"""Abuse (issue 18): /health while 8 clients send the most expensive requests they may.

1. A generated site: a square grid of rooms (two-way corridors east and
   north, every difficulty 1, so the k best routes tie everywhere, Yen's
   worst case), written into the database directly, as ``lom import``
   would write it (and the ELMA demo, for the experiments).
2. ``lom serve`` over it (one uvicorn worker, the rate limit off).
3. ``/health`` p99, idle: one client, sequential, keep-alive.
4. The same while ``--clients`` clients each loop over the dearest
   requests the schema allows: k-best routes at the largest k and
   max_hops from corner to corner, searching agents at their largest
   budget, and learning experiments at their largest seeds and steps
   (each with its own parameters, so none is answered from the cache).
5. Prints both p99s and their ratio.  Target: within 2x of idle.

    python bench/abuse.py [--side 141] [--clients 8] [--seconds 20] [--json PATH]
    python bench/abuse.py --smoke     # small and short: seconds, for CI
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench import _smoke as smoke  # noqa: E402
from bench._servers import admin_token, start  # noqa: E402
from bench._site import imported_rows  # noqa: E402

TARGET = 2.0
"""/health p99 under abuse, as a multiple of its idle p99."""


def grid_id(row: int, col: int) -> str:
    return f"g{row:04d}-{col:04d}"


def grid_node(side: int, row: int, col: int, weight: float = 1.0) -> dict[str, Any]:
    """One room of the grid: it declares the corridors to its east and north."""
    edges = []
    if col + 1 < side:
        edges.append({"to": grid_id(row, col + 1), "difficulty": weight, "kind": "corridor"})
    if row + 1 < side:
        edges.append({"to": grid_id(row + 1, col), "difficulty": weight, "kind": "corridor"})
    return {
        "id": grid_id(row, col),
        "name": f"Room {row}-{col}",
        "kind": "room",
        "location": {"site": "grid", "building": "g", "floor": "0", "x": col, "y": row},
        "lom": {"adjacency": {"edges": edges}},
    }


def write_grid(database_url: str, side: int) -> None:
    """The side x side grid, written in one transaction as ``lom import`` writes rows.

    Nodes are inserted before any edge, so each edge's far end exists.
    """
    from lom.node import NodeCreate
    from storage import orm
    from storage.config import Settings
    from storage.db import Database
    from storage.nodes import adjacency, rows
    from storage.types import utcnow

    now = utcnow()
    database = Database.open(Settings(database_url=database_url))
    try:
        with database.write() as s:
            pks = rows.allocate_pks(s, orm.Node, side * side)
            node_rows, history, edges = [], [], []
            for (row, col), pk in zip(
                ((r, c) for r in range(side) for c in range(side)), pks, strict=True
            ):
                node = NodeCreate.model_validate(grid_node(side, row, col))
                node_row, entry, node_edges = imported_rows(node, pk, now)
                node_rows.append(node_row)
                history.append(entry)
                edges += node_edges
            rows.insert_nodes(s, node_rows)
            rows.insert_rows(s, orm.HistoryEntry, history)
            rows.insert_rows(s, orm.Edge, edges)
            adjacency.bump(s, adjacency.WHOLE_GRAPH)
    finally:
        database.dispose()


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    if not ordered:
        return float("nan")
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def health_latencies(
    base: str, count: int, pause_s: float = 0.0, headers: dict[str, str] | None = None
) -> list[float]:
    """Seconds each of ``count`` sequential ``/health`` requests took (keep-alive)."""
    took = []
    with httpx.Client(base_url=base, timeout=120, headers=headers) as c:
        c.get("/api/v1/health")  # the connection, made before timing
        for _ in range(count):
            started = time.perf_counter()
            r = c.get("/api/v1/health")
            took.append(time.perf_counter() - started)
            assert r.status_code == 200, r.text
            if pause_s:
                time.sleep(pause_s)
    return took


KINDS = ("routes", "agents", "experiments")


def most_expensive(
    side: int, kinds: tuple[str, ...] = KINDS
) -> list[tuple[str, str, dict[str, Any]]]:
    """The dearest requests the schema allows, as (method, path, params or body)."""
    from lom.routing.answers import MAX_HOPS, MAX_K
    from storage.config import Settings

    budget = Settings.model_fields["agent_max_budget"].default  # the most the server gives

    far = {"from": grid_id(0, 0), "to": grid_id(side - 1, side - 1)}
    every = [
        ("GET", "/api/v1/routes", {**far, "k": MAX_K, "max_hops": MAX_HOPS}),
        ("GET", "/api/v1/routes", {**far, "k": MAX_K, "max_hops": 2 * (side - 1)}),
        ("POST", "/api/v1/agents", {"task": "route", **far, "budget": budget}),
        ("GET", "/api/v1/experiments/learning", {"seeds": 50, "steps": 2000}),
    ]
    return [r for r in every if r[1].split("/")[3] in kinds]


class Abuser(threading.Thread):
    """One client looping over the dearest requests until told to stop; counts the answers.

    Told 429 or 503, it waits the answer's Retry-After, as the server asked: what it
    sends is what it is allowed, and what it would send meanwhile is a flood of cheap
    refusals (bounded by the rate limit, and measured by the load benches instead)."""

    def __init__(
        self, base: str, token: str, side: int, number: int, kinds: tuple[str, ...]
    ) -> None:
        super().__init__(daemon=True)
        self.base, self.token, self.side, self.number = base, token, side, number
        self.kinds = kinds
        self.stop = threading.Event()
        self.answers: dict[int, int] = {}

    def run(self) -> None:
        requests = most_expensive(self.side, self.kinds)
        turn = self.number
        headers = {"Authorization": f"Bearer {self.token}"}
        with httpx.Client(base_url=self.base, headers=headers, timeout=600) as c:
            while not self.stop.is_set():
                method, path, what = requests[turn % len(requests)]
                if path.endswith("learning"):  # a key of its own: never the cached result
                    what = {**what, "seeds": 50 - turn % 40, "steps": 2000 - turn % 1000}
                turn += 1
                try:
                    r = c.get(path, params=what) if method == "GET" else c.post(path, json=what)
                except httpx.TransportError:
                    continue
                self.answers[r.status_code] = self.answers.get(r.status_code, 0) + 1
                if r.status_code in (429, 503):
                    # not allowed now: a client that sends it again at once is a flood of
                    # cheap requests, which the rate limit bounds, not a dear one
                    self.stop.wait(float(r.headers.get("Retry-After", "1")))


def measure(
    base: str,
    token: str,
    side: int,
    clients: int,
    seconds: float,
    samples: int,
    kinds: tuple[str, ...] = KINDS,
) -> dict[str, Any]:
    headers = {"Authorization": f"Bearer {token}"}  # the token's rate is off; an address's is not
    idle = health_latencies(base, samples, headers=headers)
    abusers = [Abuser(base, token, side, i, kinds) for i in range(clients)]
    for a in abusers:
        a.start()
    time.sleep(min(2.0, seconds / 4))  # let every client's first request get going
    loaded: list[float] = []
    ends = time.monotonic() + seconds
    while time.monotonic() < ends:
        loaded += health_latencies(base, max(10, samples // 10), pause_s=0.01, headers=headers)
    for a in abusers:
        a.stop.set()
    answers: dict[int, int] = {}
    for a in abusers:  # a request still running is not waited for long: the server ends it
        a.join(timeout=max(0.1, ends + 5 - time.monotonic()))
        for status, n in list(a.answers.items()):
            answers[status] = answers.get(status, 0) + n
    idle_p99, loaded_p99 = percentile(idle, 0.99), percentile(loaded, 0.99)
    return {
        "idle_p50_ms": round(1000 * percentile(idle, 0.5), 2),
        "idle_p99_ms": round(1000 * idle_p99, 2),
        "loaded_p50_ms": round(1000 * percentile(loaded, 0.5), 2),
        "loaded_p99_ms": round(1000 * loaded_p99, 2),
        "ratio_p99": round(loaded_p99 / idle_p99, 2),
        "health_samples": [len(idle), len(loaded)],
        "answers": {str(k): v for k, v in sorted(answers.items())},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--side", type=int, default=141, help="grid side: side^2 nodes")
    parser.add_argument("--clients", type=int, default=8)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--samples", type=int, default=500, help="idle /health requests")
    parser.add_argument("--database-url", help="serve this database (else a fresh SQLite one)")
    parser.add_argument(
        "--kinds", default=",".join(KINDS), help="which dear requests to send (comma-separated)"
    )
    parser.add_argument("--json", type=Path)
    args = smoke.parse(parser, side=30, seconds=3.0, samples=100)
    with tempfile.TemporaryDirectory() as work:
        url = args.database_url or f"sqlite:///{Path(work) / 'abuse.db'}"
        env = {**os.environ, "LOM_DATABASE_URL": url}

        lom = str(Path(sys.executable).parent / "lom")
        subprocess.run([lom, "db", "upgrade"], env=env, check=True, capture_output=True)
        subprocess.run([lom, "seed", "elma"], env=env, check=True, capture_output=True)
        started = time.perf_counter()
        write_grid(url, args.side)
        print(f"grid of {args.side**2:,} nodes written in {time.perf_counter() - started:.1f} s")
        token = admin_token(url)
        proc, base = start(
            ["api.main:create_app", "--factory"],
            {"LOM_DATABASE_URL": url, "LOM_ANONYMOUS_RATE_PER_S": "0"},
            "/api/v1/health",
        )
        try:
            with httpx.Client(base_url=base, timeout=600) as c:  # the graph loaded, warm
                c.get("/api/v1/routes", params={"from": grid_id(0, 0), "to": grid_id(0, 1)})
            kinds = tuple(k for k in args.kinds.split(",") if k)
            figures = measure(
                base, token, args.side, args.clients, args.seconds, args.samples, kinds
            )
        finally:
            proc.terminate()  # requests still running are not waited for: the numbers are in
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    figures.update(nodes=args.side**2, clients=args.clients, seconds=args.seconds, kinds=args.kinds)
    ok = figures["ratio_p99"] <= TARGET
    print(
        f"/health p99 idle {figures['idle_p99_ms']} ms, under abuse {figures['loaded_p99_ms']} ms:"
        f" {figures['ratio_p99']}x (target <= {TARGET}x): {'PASS' if ok else 'MISS'}"
    )
    print(f"answers to the abusers: {figures['answers']}")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2))


if __name__ == "__main__":
    main()
