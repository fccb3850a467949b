"""Import 100,000 nodes with 300,000 edges into SQLite through ``lom import``, then upsert them.

Targets (issue 2): under 60 s, peak memory under 1 GiB.  Peer, measured in
the same run: the floor any importer has to pay, parsing the same file with
the standard library's json and writing only the node and edge rows with
sqlite3.executemany, no validation, no documents, no history.

Target (issue 19): ``lom import --upsert`` within 1.5x of the plain import,
measured in the same run on the database it made: once with the same site
(every node written again as it stands), once with every node's edges and
values changed.

    python bench/import.py [--nodes 100000]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from bench import _smoke as smoke
from bench._site import OUT, site_file

LOM = Path(sys.executable).parent / "lom"


def ours(path: Path, db: Path) -> tuple[float, float]:
    """Seconds for ``lom import`` and its peak RSS in MiB (migration not counted)."""
    db.unlink(missing_ok=True)
    subprocess.run([str(LOM), "db", "upgrade"], env=_env(db), check=True, capture_output=True)
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    seconds = _lom_import(path, db)
    peak_kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    if peak_kib <= before:
        print("warning: peak RSS not measurable (an earlier child peaked higher)")
    return seconds, peak_kib / 1024


def upsert(path: Path, db: Path) -> float:
    """Seconds for ``lom import --upsert`` onto the database :func:`ours` filled."""
    return _lom_import(path, db, "--upsert")


def _env(db: Path) -> dict[str, str]:
    return {**os.environ, "LOM_DATABASE_URL": f"sqlite:///{db}"}


def _lom_import(path: Path, db: Path, *options: str) -> float:
    start = time.perf_counter()
    subprocess.run(
        [str(LOM), "import", *options, str(path)],
        env=_env(db),
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    return time.perf_counter() - start


def peer(path: Path, db: Path) -> float:
    db.unlink(missing_ok=True)
    start = time.perf_counter()
    data = json.loads(path.read_bytes())
    con = sqlite3.connect(db)
    con.execute("PRAGMA journal_mode=WAL")
    con.execute("CREATE TABLE nodes (pk INTEGER PRIMARY KEY, id TEXT UNIQUE, name TEXT)")
    con.execute("CREATE TABLE edges (src INTEGER, dst TEXT, difficulty REAL, kind TEXT)")
    con.execute("CREATE INDEX ix_dst ON edges (dst)")
    with con:
        con.executemany(
            "INSERT INTO nodes (pk, id, name) VALUES (?, ?, ?)",
            ((i, n["id"], n["name"]) for i, n in enumerate(data["nodes"])),
        )
        con.executemany(
            "INSERT INTO edges VALUES (?, ?, ?, ?)",
            (
                (i, e["to"], e["difficulty"], e["kind"])
                for i, n in enumerate(data["nodes"])
                for e in n["lom"]["adjacency"]["edges"]
            ),
        )
    con.close()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--nodes", type=int, default=100_000)
    args = smoke.parse(parser, nodes=500)
    path = site_file(args.nodes)
    edges = args.nodes * 3
    db = OUT / f"import-{args.nodes}.db"
    seconds, peak = ours(path, db)
    again = upsert(path, db)
    changed = upsert(site_file(args.nodes, seed=8), db)
    floor = peer(path, OUT / "peer.db")
    size = path.stat().st_size / 2**20
    print(f"import of {args.nodes:,} nodes and {edges:,} edges ({size:.0f} MiB JSON)")
    print(
        f"  lom import (SQLite):        {seconds:7.1f} s   peak RSS {peak:6.0f} MiB"
        "   target < 60 s, < 1024 MiB"
    )
    print(f"  peer json+sqlite3 rows only:{floor:7.1f} s")
    print(
        f"  ratio lom/peer: {seconds / floor:.1f}x the floor   "
        f"[{'PASS' if seconds < 60 and peak < 1024 else 'MISS'}]"
    )
    for what, upserted in (("as they stand", again), ("every node changed", changed)):
        ratio = upserted / seconds
        print(
            f"  lom import --upsert, {what + ':':19}{upserted:7.1f} s   "
            f"ratio upsert/import: {ratio:.2f}x   target <= 1.5x "
            f"[{'PASS' if ratio <= 1.5 else 'MISS'}]"
        )


if __name__ == "__main__":
    main()
