"""What sharing a rate bucket across processes costs a request, on PostgreSQL.

Candidates, each timed over the same number of admissions for one key:

* ``local``: the per-process bucket (api.rate.RateLimiter), no database;
* ``upsert_unlogged`` / ``upsert_logged``: one INSERT .. ON CONFLICT DO UPDATE
  a request on the rate_buckets table, unlogged (as the migration makes it) or not;
* ``advisory``: a transaction taking ``pg_advisory_xact_lock`` on the key, then the update;
* ``leased``: what api.rate.SharedRate does, a local share of ``--chunk`` requests taken
  from the shared bucket in one UPSERT (the next asked for while half the share is left).

Run: ``python bench/rate_share.py [--url postgresql+psycopg://postgres@127.0.0.1/test]``.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import time
import uuid
from collections.abc import Callable
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy.dialects.postgresql import insert

from api.rate import RateLimiter, SharedRate
from storage import orm
from storage.config import Settings
from storage.db import Database
from storage.migrate import upgrade

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from bench import _smoke as smoke


def timed(label: str, n: int, step: Callable[[int], None]) -> float:
    samples = []
    for i in range(n):
        started = time.perf_counter()
        step(i)
        samples.append(time.perf_counter() - started)
    return report(label, samples)


def report(label: str, samples: list[float]) -> float:
    """Print the mean and p99; return the mean (µs)."""
    mean = statistics.fmean(samples) * 1e6
    p99 = sorted(samples)[int(len(samples) * 0.99)] * 1e6
    print(f"{label:20} mean {mean:8.1f} µs   p99 {p99:8.1f} µs")
    return mean


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--url", default="postgresql+psycopg://postgres@127.0.0.1:5432/test")
    parser.add_argument("-n", type=int, default=3000)
    parser.add_argument("--chunk", type=int, default=20)
    args = smoke.parse(parser, n=50)
    schema = f"bench_rate_{uuid.uuid4().hex[:8]}"
    admin = sa.create_engine(args.url)
    with admin.begin() as c:
        c.execute(sa.schema.CreateSchema(schema))
    url = sa.make_url(args.url).update_query_dict({"options": f"-csearch_path={schema}"})
    try:
        engine = sa.create_engine(url)
        upgrade(engine)
        logged = sa.Table(
            "rate_buckets_logged",
            sa.MetaData(),
            *(
                sa.Column(c.name, c.type, primary_key=c.primary_key)
                for c in orm.RateBucket.__table__.c
            ),
        )
        logged.create(engine)
        bucket = orm.RateBucket.__table__
        n = args.n

        def upsert(table: sa.Table) -> Callable[[int], None]:
            statement = (
                insert(table)
                .values(key="k", level=1e9, granted=0.0, at=0.0)
                .on_conflict_do_update(index_elements=["key"], set_={"level": table.c.level - 1})
                .returning(table.c.level)
            )

            def step(_: int) -> None:
                with engine.begin() as c:
                    c.execute(statement)

            return step

        limiter = RateLimiter(1e9, 10**9)
        timed("local", n, lambda _: limiter.take("k"))
        peer = timed("upsert_unlogged", n, upsert(bucket))
        timed("upsert_logged", n, upsert(logged))
        lock = sa.select(sa.func.pg_advisory_xact_lock(sa.func.hashtext("k")))
        update = sa.update(bucket).where(bucket.c.key == "k").values(level=bucket.c.level - 1)

        def advisory(_: int) -> None:
            with engine.begin() as c:
                c.execute(lock)
                c.execute(update)

        timed("advisory", n, advisory)
        database = Database.open(Settings(database_url=str(url.render_as_string(False))))
        shared = SharedRate(database, 1e9, 10**9, chunk=args.chunk)

        async def leased() -> list[float]:
            samples = []
            for _ in range(n):
                started = time.perf_counter()
                await shared.take_async("k")
                samples.append(time.perf_counter() - started)
                await asyncio.sleep(0)  # the request's own work: the loop runs other tasks
            await shared.aclose()
            return samples

        ours = report(f"leased (chunk {args.chunk})", asyncio.run(leased()))
        print(f"ratio: an UPSERT a request costs {peer / ours:.1f}x the leased share (mean)")
        database.dispose()
        engine.dispose()
    finally:
        with admin.begin() as c:
            c.execute(sa.schema.DropSchema(schema, cascade=True))
        admin.dispose()


if __name__ == "__main__":
    main()
