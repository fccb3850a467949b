"""Series reads: a day in 1-minute buckets and a week in 1-hour buckets, against DuckDB.

One node with ``--series`` variables, each reporting every second for
``--days`` days (7 days of 10: 6,048,000 points), stored as ingest stores
them: the points and their 1 min and 1 h rollups (storage.rollups).  Ours:
``GET /nodes/{id}/nv/{name}/series?every=…&agg=mean,min,max`` through one
uvicorn worker, over SQLite and over PostgreSQL, ``--reps`` times each, the
p50 and p99 of the answer's time.  Also the same day asked from a second
past midnight, which no rollup is aligned with, so the points are read.

Peer, in the same run: DuckDB (from PyPI) running the same aggregation over
the same points in a Parquet file (series, t_us, num), read by the query
each time.  Targets (issue 21): p50 under 20 ms, and within 2x of DuckDB.

    python bench/series.py [--series 10] [--days 7] [--reps 30] [--backend both]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from bench import _smoke as smoke  # noqa: E402
from bench._databases import database, lom  # noqa: E402
from bench._servers import lom_server  # noqa: E402
from bench._site import OUT  # noqa: E402

NODE = "meter"
_TODAY = datetime.now(UTC).replace(hour=0, minute=0, second=0, microsecond=0)
T0 = _TODAY - timedelta(days=14 + _TODAY.weekday())
"""A Monday at midnight, two weeks or so ago: aligned to every rollup, and its week within
the raw points' retention (LOM_SERIES_RETENTION_S, 30 days), as a running server keeps."""
CHUNK = 86_400


def points(series: int, days: float) -> tuple[Any, Any]:
    """One variable's times (µs) and readings: a daily cycle with noise, 0.01 steps."""
    import numpy as np

    rng = np.random.default_rng(series)
    seconds = np.arange(int(days * 86_400), dtype=np.int64)
    t_us = int(T0.timestamp()) * 1_000_000 + seconds * 1_000_000
    daily = np.sin(2 * np.pi * seconds / 86_400 + series)
    num = np.round(20 + 3 * daily + rng.normal(0, 0.3, seconds.size), 2)
    return t_us, num


def node_body(count: int) -> dict[str, Any]:
    variables = [
        {"name": f"nvoV{k}", "direction": "out", "type": "SNVT_temp_p"} for k in range(count)
    ]
    return {
        "id": NODE,
        "name": "A meter",
        "lom": {"control": {"blocks": [{"name": "meter", "network_variables": variables}]}},
    }


def fill(url: str, args: argparse.Namespace) -> None:
    """The node, its points and their rollups, written as fast as the database takes them."""
    from sqlalchemy import insert

    from lom.access import SYSTEM
    from lom.node import NodeCreate
    from storage import nodes, orm, rollups, values
    from storage.compiled import Compiled
    from storage.config import Settings
    from storage.db import Database

    append = Compiled(insert(orm.SeriesPoint))
    lom({"LOM_DATABASE_URL": url}, "db", "upgrade")
    database = Database.open(Settings(database_url=url))
    try:
        with database.write() as session:
            node = nodes.create_node(
                session, NodeCreate.model_validate(node_body(args.series)), actor=SYSTEM
            )
            pk = nodes.pk_of(session, node.id)
            made = values.series_ids(
                session, {(pk, f"nvoV{k}") for k in range(args.series)}, create=True
            )
        for k in range(args.series):
            number = made[(pk, f"nvoV{k}")]
            t_us, num = points(k, args.days)
            for first in range(0, t_us.size, CHUNK):
                day = slice(first, first + CHUNK)
                rows = [
                    {"series": number, "t_us": int(t), "num": float(n), "value": str(float(n))}
                    | {"source": "rest"}
                    for t, n in zip(t_us[day], num[day], strict=True)
                ]
                with database.write() as session:
                    append.run(session, rows)  # the value as the driver takes a JSON one
                    rollups.add(session, rows, set())
        if database.postgres:  # as a server running for days has it: vacuumed, analysed
            with database.engine.connect() as conn:
                tables = ", ".join(t.__tablename__ for t in (orm.SeriesPoint, orm.SeriesRollup))
                conn.execution_options(isolation_level="AUTOCOMMIT").exec_driver_sql(
                    f"VACUUM ANALYZE {tables}"
                )
    finally:
        database.dispose()


def parquet(args: argparse.Namespace, path: Path) -> None:
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    tables = []
    for k in range(args.series):
        t_us, num = points(k, args.days)
        tables.append(
            pa.table(
                {
                    "series": pa.array(np.full(t_us.size, k, dtype=np.int32)),
                    "t_us": pa.array(t_us),
                    "num": pa.array(num),
                }
            )
        )
    pq.write_table(pa.concat_tables(tables), path)


def queried(args: argparse.Namespace) -> int:
    """The variable every query reads: the fourth (any would do), or the last of fewer."""
    return min(3, args.series - 1)


def timed(call: Any, reps: int) -> tuple[float, float]:
    call()  # warm
    took = []
    for _ in range(reps):
        began = time.perf_counter()
        call()
        took.append((time.perf_counter() - began) * 1000)
    took.sort()
    return statistics.median(took), took[int(0.99 * (len(took) - 1))]


def queries(args: argparse.Namespace) -> list[tuple[str, datetime, datetime, int]]:
    day = min(3.0, max(args.days - 1, 0))
    start = T0 + timedelta(days=day)
    span = timedelta(days=min(1.0, args.days))
    week = timedelta(days=args.days)
    return [
        ("a day in 1-minute buckets", start, start + span, 60),
        ("the whole range in 1-hour buckets", T0, T0 + week, 3600),
        (
            "a day in 1-minute buckets from 00:00:01 (the points)",
            start + timedelta(seconds=1),
            start + span + timedelta(seconds=1),
            60,
        ),
    ]


def ours(base: str, args: argparse.Namespace) -> list[tuple[float, float]]:
    out = []
    with httpx.Client(base_url=f"{base}/api/v1", timeout=60) as c:
        for _, start, end, every in queries(args):
            params = {
                "from": start.isoformat(),
                "to": end.isoformat(),
                "every": f"{every}s",
                "agg": "mean,min,max",
            }

            def ask(params: dict[str, str] = params) -> None:
                answer = c.get(f"/nodes/{NODE}/nv/nvoV{queried(args)}/series", params=params)
                answer.raise_for_status()

            out.append(timed(ask, args.reps))
    return out


def duckdb_peer(path: Path, args: argparse.Namespace) -> list[tuple[float, float]]:
    import duckdb

    con = duckdb.connect()
    sql = (
        f"SELECT (t_us - $from) // $every AS k, avg(num), min(num), max(num) "
        f"FROM read_parquet('{path}') WHERE series = {queried(args)} "
        "AND t_us >= $from AND t_us < $to "
        "GROUP BY k ORDER BY k"
    )
    out = []
    for _, start, end, every in queries(args):
        params = {
            "from": int(start.timestamp() * 1e6),
            "to": int(end.timestamp() * 1e6),
            "every": every * 1_000_000,
        }
        out.append(timed(lambda params=params: con.execute(sql, params).fetchall(), args.reps))
    con.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--series", type=int, default=10)
    parser.add_argument("--days", type=float, default=7)
    parser.add_argument("--reps", type=int, default=30)
    parser.add_argument("--backend", choices=["sqlite", "postgresql", "both"], default="both")
    args = smoke.parse(parser, series=4, days=0.05, reps=3)
    if not 0 < args.days <= 14 or args.series < 1 or args.reps < 1:
        parser.error("--days is over (0, 14] (the points end by today), --series and --reps >= 1")
    backends = ["sqlite", "postgresql"] if args.backend == "both" else [args.backend]
    OUT.mkdir(parents=True, exist_ok=True)
    results = {}
    with tempfile.TemporaryDirectory(dir=OUT) as kept:  # a week of points: gone after
        work = Path(kept)
        path = work / "points.parquet"
        parquet(args, path)
        peer = duckdb_peer(path, args)
        for backend in backends:
            with database(backend, work, nodes=None, name="series") as url:
                began = time.perf_counter()
                fill(url, args)
                filled = time.perf_counter() - began
                with lom_server({"LOM_DATABASE_URL": url}) as base:
                    results[backend] = (ours(base, args), filled)
    points_count = int(args.series * args.days * 86_400)
    print(
        f"Series reads, {args.series} variables x {args.days:g} days at 1 Hz "
        f"({points_count:,} points), p50 / p99 of {args.reps}:"
    )
    for i, (what, *_rest) in enumerate(queries(args)):
        print(f"  {what}:")
        print(f"    DuckDB over Parquet    {peer[i][0]:7.2f} / {peer[i][1]:7.2f} ms")
        for backend, (timings, _) in results.items():
            p50, p99 = timings[i]
            print(
                f"    {backend:10} (HTTP)      {p50:7.2f} / {p99:7.2f} ms   "
                f"ratio {p50 / peer[i][0]:.2f} of DuckDB's p50"
            )
    for backend, (_, filled) in results.items():
        print(f"  ({backend} filled in {filled:.0f} s)")


if __name__ == "__main__":
    main()
