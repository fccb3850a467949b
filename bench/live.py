"""A simulation frame's writes: one robot's seven nodes, their moving variables, per transaction.

Ours: ``storage.values.ingest``, as the simulation's frames call it (the
variables' rows, one point a value in its series, each node's revision moved
once; no document rendered, no history).  Peer, measured in the same run on
the same database: the values written as model edits, a validated
``storage.nodes.save`` of each node with its history, which is how values
were written before they had a path of their own (and how a twin server
that stores a thing whole writes them).

    python bench/live.py [--frames 200]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from bench import _smoke as smoke  # noqa: E402
from bench._site import OUT  # noqa: E402

BIN = Path(sys.executable).parent
LEGS = ("l1", "l2", "l3", "r1", "r2", "r3")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=200)
    args = smoke.parse(parser, frames=5)
    OUT.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(dir=OUT))
    try:
        url = f"sqlite:///{work / 'live.db'}"
        env = {**os.environ, "LOM_DATABASE_URL": url}
        for step in (["db", "upgrade"], ["seed", "elma"]):
            subprocess.run([str(BIN / "lom"), *step], env=env, check=True, capture_output=True)
        from datetime import timedelta

        from lom.access import SYSTEM
        from lom.node import NodeCreate
        from storage import nodes, values
        from storage.config import Settings
        from storage.db import Database
        from storage.nodes import rows
        from storage.types import utcnow

        database = Database.open(Settings(database_url=url))

        def frame_values(k: int) -> dict[str, dict[str, float | int]]:
            out: dict[str, dict[str, float | int]] = {
                f"elma-leg-{leg}": {"nvoAlphaPos": k * 0.1, "nvoBetaPos": 1.0, "nvoLegState": k % 3}
                for leg in LEGS
            }
            out["elma-head"] = {f"nviAlphaPos{leg.upper()}": k * 0.1 for leg in LEGS}
            return out

        def ours(k: int) -> None:
            items = [
                values.Value(node, name, value)
                for node, of_node in frame_values(k).items()
                for name, value in of_node.items()
            ]
            with database.write() as session:
                values.ingest(
                    session,
                    items,
                    actor=SYSTEM,
                    may_set=values.BOTH,
                    source="sim",
                    now=utcnow(),
                    max_future=timedelta(0),
                    deliver=False,
                )

        def peer(k: int) -> None:
            with database.write() as session:
                for node, of_node in frame_values(k).items():
                    stored = nodes.lock(session, node)
                    content = nodes.editable(stored.doc())
                    for block in rows.blocks_of(content["lom"]["control"]):
                        for variable in block["network_variables"]:
                            if variable["name"] in of_node:
                                variable["value"] = of_node[variable["name"]]
                    nodes.save(
                        session,
                        stored,
                        NodeCreate.model_validate(content),
                        actor=SYSTEM,
                        label="control",
                    )

        timings = {}
        for name, write in (("ours", ours), ("peer", peer)):
            write(0)  # warm caches and statements
            started = time.perf_counter()
            for k in range(1, args.frames + 1):
                write(k)
            timings[name] = (time.perf_counter() - started) / args.frames * 1000
        database.dispose()
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"One robot's frame (7 nodes) per transaction, SQLite, {args.frames} frames:")
    print(f"  storage.values.ingest                    {timings['ours']:7.2f} ms")
    print(f"  storage.nodes.save of each node (peer)   {timings['peer']:7.2f} ms")
    print(f"  ratio {timings['peer'] / timings['ours']:.1f} times faster")


if __name__ == "__main__":
    main()
