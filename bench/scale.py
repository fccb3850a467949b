"""Scale-out over PostgreSQL: reads with one and with two processes, failover, event latency.

* LOM reads (``GET /nodes/{id}/lom`` of random nodes of a 10,000-node site):
  wrk against one process, then two wrk at once against two processes (half
  the connections each), in the same run.  The peer is the one process: the
  figure is the ratio two/one.  Both processes share this 2-core machine
  with PostgreSQL and the load, so the ratio says what a second process buys
  here, not on a larger machine.
* Failover: a run at speed 1 on process A; A is SIGKILLed; the time until
  process B answers for the run with its simulated time moving again.  Three
  trials, each with a fresh A.  B looks for unled runs every
  ``LOM_SIM_CLAIM_S`` (1 s by default).
* Event latency: an SSE client on process B follows a run led by A; each
  ``pose`` event carries the wall time its frame was written; latency is
  its arrival minus that (p50, p99), for about 20 s of frames.

    python bench/scale.py [--nodes 10000] [--seconds 15] [--connections 32]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import statistics
import sys
import threading
import time
from pathlib import Path

import httpx
from sqlalchemy import create_engine, text

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from bench import _smoke as smoke  # noqa: E402
from bench._servers import admin_token, start  # noqa: E402
from bench._site import node_id  # noqa: E402
from bench.load import drop_schema, postgres_url  # noqa: E402
from bench.lom_read import asyncio_load, wrk  # noqa: E402

TARGET = ["api.main:create_app", "--factory"]


def reads(bases: list[str], nodes: int, seconds: int, connections: int) -> tuple[float, float]:
    """Requests a second over all ``bases`` at once, and the worst p99 (ms)."""
    load = wrk if shutil.which("wrk") else asyncio_load
    results: list[tuple[float, float, float]] = []

    def one(base: str) -> None:
        results.append(load(base, nodes, seconds, connections // len(bases)))

    for base in bases:  # warm up each
        load(base, nodes, 2, connections // len(bases))
    threads = [threading.Thread(target=one, args=(b,)) for b in bases]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return sum(r[0] for r in results), max(r[2] for r in results)


def failover(url: str, token: str, heir: str) -> float:
    """Seconds from the leader's SIGKILL to the heir's answer with the run moving again."""
    headers = {"Authorization": f"Bearer {token}"}
    leader, base = start(TARGET, {"LOM_DATABASE_URL": url}, "/api/v1/health")
    try:
        with httpx.Client(headers=headers, timeout=30) as c:
            run = c.post(f"{base}/api/v1/sims", json={"robot": "elma"}).json()["id"]
            c.post(f"{base}/api/v1/sims/{run}/start", json={"speed": 1})
            while c.get(f"{heir}/api/v1/sims/{run}").json()["sim_time_s"] < 3:
                time.sleep(0.05)
            seen = c.get(f"{heir}/api/v1/sims/{run}").json()["sim_time_s"]
            leader.send_signal(signal.SIGKILL)
            killed = time.monotonic()
            leader.wait()
            while True:
                state = c.get(f"{heir}/api/v1/sims/{run}").json()
                if state["state"] == "running" and state["sim_time_s"] > seen + 0.05:
                    took = time.monotonic() - killed
                    break
                time.sleep(0.01)
            c.delete(f"{heir}/api/v1/sims/{run}")
            return took
    finally:
        if leader.poll() is None:
            leader.kill()


def latency(
    url: str, token: str, leader: str, follower: str, seconds: float
) -> tuple[list[float], float, int]:
    """Milliseconds from each pose frame's write (on ``leader``) to its SSE arrival; the
    event-log rows a second the run wrote, and its saved state's size in bytes."""
    headers = {"Authorization": f"Bearer {token}"}
    got: list[float] = []
    engine = create_engine(url)
    with engine.connect() as conn:
        first = conn.execute(text("SELECT coalesce(max(seq), 0) FROM events")).scalar_one()
    with httpx.Client(headers=headers, timeout=30) as c:
        run = c.post(f"{leader}/api/v1/sims", json={"robot": "elma"}).json()["id"]
        c.post(f"{leader}/api/v1/sims/{run}/start", json={"speed": 1})
        until = time.monotonic() + seconds
        with c.stream("GET", f"{follower}/api/v1/sims/{run}/stream") as response:
            kind = ""
            for line in response.iter_lines():
                if line.startswith("event:"):
                    kind = line[6:].strip()
                elif line.startswith("data:") and kind == "pose":
                    got.append((time.time() - json.loads(line[5:])["at"]) * 1e3)
                if time.monotonic() > until:
                    break
        took = time.monotonic() - until + seconds
        with engine.connect() as conn:
            rows = conn.execute(text("SELECT count(*) FROM events WHERE seq > :s"), {"s": first})
            written = rows.scalar_one()
            size = conn.execute(
                text("SELECT octet_length(checkpoint) FROM sim_runs WHERE n = :n"),
                {"n": int(run.removeprefix("sim-"))},
            ).scalar_one()
        c.delete(f"{leader}/api/v1/sims/{run}")
    engine.dispose()
    return got, written / took, int(size or 0)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--nodes", type=int, default=10_000)
    parser.add_argument("--seconds", type=int, default=15)
    parser.add_argument("--connections", type=int, default=32)
    parser.add_argument("--trials", type=int, default=3)
    args = smoke.parse(parser, nodes=300, seconds=1, connections=4, trials=1)
    url, schema = postgres_url(args.nodes)
    token = admin_token(url)
    env = {"LOM_DATABASE_URL": url}
    probe = f"/api/v1/nodes/{node_id(0)}/lom"
    procs = []
    try:
        one, a = start(TARGET, env, probe)
        procs.append(one)
        two, b = start(TARGET, env, probe)
        procs.append(two)
        single = reads([a], args.nodes, args.seconds, args.connections)
        double = reads([a, b], args.nodes, args.seconds, args.connections)
        times = [failover(url, token, b) for _ in range(args.trials)]
        late, rows_per_s, state_bytes = latency(url, token, a, b, 20.0)
        late.sort()
    finally:
        for proc in procs:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=30)
        drop_schema(schema)
    print(
        f"LOM reads over PostgreSQL, {args.nodes:,} nodes, {args.connections} connections, "
        f"{args.seconds} s, {os.cpu_count()} cores"
    )
    print(f"  one process   {single[0]:9.0f} req/s   worst p99 {single[1]:6.2f} ms")
    print(f"  two processes {double[0]:9.0f} req/s   worst p99 {double[1]:6.2f} ms")
    print(f"  ratio two/one: {double[0] / single[0]:.2f}")
    print(
        f"leader failover (SIGKILL to the heir's run moving), {args.trials} trials: "
        + ", ".join(f"{t:.2f}" for t in times)
        + f" s (median {statistics.median(times):.2f} s)"
    )
    print(
        f"pose event latency, leader to an SSE client of another process, {len(late)} frames: "
        f"p50 {late[len(late) // 2]:.1f} ms, p99 {late[int(len(late) * 0.99)]:.1f} ms"
    )
    print(
        f"one robot running: {rows_per_s:.0f} event-log rows a second, "
        f"saved state {state_bytes / 1000:.1f} kB"
    )


if __name__ == "__main__":
    main()
