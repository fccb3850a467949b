"""A mixed load at saturation against one uvicorn worker, on SQLite and on PostgreSQL.

The site is the ELMA demo plus a synthetic building of ``--nodes`` nodes
(bench/_site.py); a simulation of ELMA runs in real time throughout,
writing its poses and values.  Locust (bench/_locustfile.py) drives
``--users`` users with no think time: LOM reads, value batches (a fifth of
the requests, ``--batch`` rooms' temperatures reported in each ``POST
/values``), slice reads with window acknowledgements, routes, merge patches
with If-Match on a hot set of nodes, and the run's state; each user holds
one of eight write tokens, and the per-token rate limit is on (``--rate`` a
second per token).  A 412 (a race lost) and a 429 (a token over its rate)
are intended; anything else at or above 400 is an error, and the target is
none.  The server's own
count of frames lost (the target is none) and merged is read from
``GET /api/v1/health`` at the end.

Peer, measured in the same run with the same locust: bare Starlette serving
the LOM bytes from memory (bench/_bare.py) under LOM reads only, the most
this load tool can drive on this machine.

Targets (issue 21): the ratio to the peer at least 0.4 on SQLite and 0.3 on
PostgreSQL, LOM reads' p99 under 50 ms, no error but 412 and 429, and the
simulation at 0.95 of real time or better with no frame lost.

    python bench/load.py [--nodes 10000] [--seconds 60] [--users 32] [--batch 50]
                         [--backend both]
"""

from __future__ import annotations

import argparse
import csv
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
from sqlalchemy.engine import make_url

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from bench import _smoke as smoke  # noqa: E402
from bench._databases import drop_schema, postgres_url, sqlite_url  # noqa: E402
from bench._servers import admin_token, start  # noqa: E402
from bench._site import node_id  # noqa: E402

BIN = Path(sys.executable).parent
WRITE_TOKENS = 8
FILE_BYTES = 256 * 1024
HOT = 32


def tokens(url: str, count: int) -> list[str]:
    return [admin_token(url) for _ in range(count)]


def locust(
    base: str, env: dict[str, str], users: int, seconds: int, work: Path
) -> tuple[list[dict[str, str]], list[str]]:
    """Locust's rows, one an operation, and each kind of failure it saw."""
    prefix = work / f"locust-{secrets.token_hex(3)}"
    subprocess.run(
        [
            str(BIN / "locust"),
            "-f",
            str(ROOT / "bench" / "_locustfile.py"),
            "--headless",
            "--users",
            str(users),
            "--spawn-rate",
            str(users),
            "--run-time",
            f"{seconds}s",
            "--host",
            base,
            "--csv",
            str(prefix),
            "--only-summary",
            "--loglevel",
            "WARNING",
            "--exit-code-on-error",
            "0",
        ],
        env={**os.environ, **env},
        check=True,
        capture_output=True,
        cwd=ROOT,
    )
    with open(f"{prefix}_failures.csv", newline="") as f:
        failures = [
            f"{row['Name']}: {row['Error'][:300]} ({row['Occurrences']}x)"
            for row in csv.DictReader(f)
        ]
    with open(f"{prefix}_stats.csv", newline="") as f:
        return list(csv.DictReader(f)), failures


def ours(
    backend: str, args: argparse.Namespace, work: Path
) -> tuple[list[dict[str, str]], dict[str, Any]]:
    schema = None
    if backend == "sqlite":
        url = sqlite_url(args.nodes, work)
    else:
        url, schema = postgres_url(args.nodes)
    try:
        return loaded(url, args, work)
    finally:
        if schema is not None:
            drop_schema(schema)


def loaded(
    url: str, args: argparse.Namespace, work: Path
) -> tuple[list[dict[str, str]], dict[str, Any]]:
    """The mixed load against a server over ``url`` (prepared): locust's rows, and the
    run's state and the server's health at the end (``losses``: frames lost, merged)."""
    setup, *writers = tokens(url, WRITE_TOKENS + 1)
    env = {
        "LOM_DATABASE_URL": url,
        "LOM_RATE_PER_S": str(args.rate),
        "LOM_RATE_BURST": str(2 * args.rate),
    }
    proc, base = start(["api.main:create_app", "--factory"], env, "/api/v1/health")
    try:
        auth = {"Authorization": f"Bearer {setup}"}
        with httpx.Client(base_url=f"{base}/api/v1", headers=auth, timeout=60) as api:
            path = f"/nodes/{node_id(0)}/files/2"
            stored = api.put(
                f"{path}?name=load.bin",
                content=bytes(range(256)) * (FILE_BYTES // 256),
                headers={"content-type": "application/octet-stream"},
            )
            stored.raise_for_status()
            run = api.post("/sims", json={"robot": "elma"})
            run.raise_for_status()
            run_id = run.json()["id"]
            api.get("/routes", params={"from": node_id(0), "to": node_id(1)})  # load the graph
            api.post(f"/sims/{run_id}/start", json={"speed": 1}).raise_for_status()
            began = time.monotonic(), api.get(f"/sims/{run_id}").json()["sim_time_s"]
            writer_before = api.get("/health").json().get("sqlite_writer")
            rows, failures = locust(
                base,
                {
                    "BENCH_TOKENS": ",".join(writers),
                    "BENCH_NODES": str(args.nodes),
                    "BENCH_HOT": str(HOT),
                    "BENCH_RUN": run_id,
                    "BENCH_FILE": f"/api/v1{path}",
                    "BENCH_BATCH": str(args.batch),
                },
                args.users,
                args.seconds,
                work,
            )
            state = api.get(f"/sims/{run_id}").json()
            wall_s = time.monotonic() - began[0]
            api.post(f"/sims/{run_id}/stop")
            health = api.get("/health").json()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    return rows, {
        "sim_time_s": state["sim_time_s"],
        "real_time": (state["sim_time_s"] - began[1]) / wall_s,
        "state": state["state"],
        "losses": health.get("losses", {}),
        "failures": failures,
        "writer": writer_use(writer_before, health.get("sqlite_writer"), wall_s),
    }


def writer_use(
    before: dict[str, float] | None, after: dict[str, float] | None, wall_s: float
) -> dict[str, float] | None:
    """SQLite's one writer over the load, from ``GET /health`` before and after: turns
    taken a second, the share of the time one held it, the mean turn in ms (None on
    PostgreSQL, which has no such gate)."""
    if before is None or after is None:
        return None
    writes = after["writes"] - before["writes"]
    held = after["held_s"] - before["held_s"]
    return {
        "per_s": writes / wall_s,
        "busy": held / wall_s,
        "mean_ms": 1000 * held / writes if writes else 0.0,
        "longest_ms": after["longest_held_ms"],
    }


def peer(args: argparse.Namespace, work: Path) -> list[dict[str, str]]:
    db = make_url(sqlite_url(args.nodes, work)).database
    proc, base = start(
        ["bench._bare:app"], {"BENCH_DB": str(db)}, f"/api/v1/nodes/{node_id(0)}/lom"
    )
    try:
        env = {"BENCH_TOKENS": "none", "BENCH_NODES": str(args.nodes), "BENCH_READS_ONLY": "1"}
        rows, failures = locust(base, env, args.users, args.seconds, work)
        for failure in failures:
            print(f"    peer's error: {failure}")
        return rows
    finally:
        proc.terminate()
        proc.wait(timeout=30)


RATIO_TARGET = {"sqlite": 0.4, "postgresql": 0.3}
READ_P99_MS = 50


def met(ok: bool) -> str:
    return " [ok]" if ok else " [MISS]"


def total(rows: list[dict[str, str]]) -> dict[str, str]:
    return next(r for r in rows if r["Name"] == "Aggregated")


def report(title: str, rows: list[dict[str, str]]) -> tuple[float, int]:
    """Print one line per operation; returns (requests a second, unintended errors)."""
    print(f"  {title}")
    print(f"    {'operation':32s} {'req/s':>8s} {'p50 ms':>8s} {'p99 ms':>8s} {'errors':>7s}")
    for r in sorted(rows, key=lambda r: -float(r["Requests/s"])):
        if r["Name"] == "Aggregated":
            continue
        print(
            f"    {r['Name']:32s} {float(r['Requests/s']):8.1f} {float(r['50%']):8.1f} "
            f"{float(r['99%']):8.1f} {int(r['Failure Count']):7d}"
        )
    agg = total(rows)
    print(
        f"    {'all':32s} {float(agg['Requests/s']):8.1f} {float(agg['50%']):8.1f} "
        f"{float(agg['99%']):8.1f} {int(agg['Failure Count']):7d}"
    )
    return float(agg["Requests/s"]), int(agg["Failure Count"])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--nodes", type=int, default=10_000)
    parser.add_argument("--seconds", type=int, default=60)
    parser.add_argument("--users", type=int, default=32)
    parser.add_argument("--rate", type=int, default=500, help="LOM_RATE_PER_S for each token")
    parser.add_argument("--batch", type=int, default=50, help="values in each POST /values")
    parser.add_argument("--backend", choices=["sqlite", "postgresql", "both"], default="both")
    args = smoke.parse(parser, nodes=300, seconds=3, users=4)
    if min(args.nodes, args.seconds, args.users, args.rate, args.batch) < 1:
        parser.error("--nodes, --seconds, --users, --rate and --batch are each at least 1")
    backends = ["sqlite", "postgresql"] if args.backend == "both" else [args.backend]
    work = Path(tempfile.mkdtemp(prefix="load-"))
    try:
        print(
            f"Mixed load, {args.nodes:,} nodes + ELMA running, {args.users} locust users, "
            f"{args.seconds} s each, one uvicorn worker, {args.rate} req/s per token"
        )
        peer_rate, _ = report("peer: bare Starlette, LOM reads only", peer(args, work))
        errors = 0
        for backend in backends:
            rows, sim = ours(backend, args, work)
            rate, failed = report(
                f"lom server on {backend} (the run reached t = {sim['sim_time_s']:.1f} s)", rows
            )
            errors += failed
            for failure in sim["failures"]:
                print(f"    error: {failure}")
            if (writer := sim["writer"]) is not None:
                print(
                    f"    SQLite's writer: {writer['per_s']:.0f} turns/s, held "
                    f"{writer['busy']:.0%} of the time, {writer['mean_ms']:.1f} ms a turn "
                    f"(longest {writer['longest_ms']:.0f} ms)"
                )
            reads = next(r for r in rows if r["Name"] == "GET lom")
            losses = sim["losses"]
            print(
                f"    ratio to the peer: {rate / peer_rate:.2f}"
                f"{met(rate / peer_rate >= RATIO_TARGET[backend])} "
                f"(target >= {RATIO_TARGET[backend]})"
            )
            print(
                f"    LOM reads p99: {float(reads['99%']):.0f} ms"
                f"{met(float(reads['99%']) < READ_P99_MS)} (target < {READ_P99_MS} ms)"
            )
            kept = sim["real_time"]
            print(
                f"    simulation: {kept:.2f} of real time{met(kept >= 0.95)}"
                f"; frames lost: {losses.get('frames_lost')}{met(losses.get('frames_lost') == 0)}, "
                f"merged: {losses.get('frames_merged')}, "
                f"samples thinned: {losses.get('samples_thinned')}"
            )
        print(
            f"unintended errors: {errors} ({'PASS' if errors == 0 else 'MISS'}: the target is none)"
        )
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
