"""A simulation frame's writes: one robot's seven nodes, their moving variables, per transaction.

Ours: ``storage.nodes.live.write_values`` (values edited in the stored documents and rows).  Peer,
measured in the same run on the same database: ``storage.nodes.variables.report_outputs`` for each
leg (validated saves with history, each output delivered along its connections to the
brain), the path a bridge would take through the ordinary services.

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
        from storage.config import Settings
        from storage.db import Database
        from storage.nodes import live, variables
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
            with database.write() as session:
                live.write_values(session, frame_values(k), utcnow())

        def peer(k: int) -> None:
            with database.write() as session:
                for node, values in frame_values(k).items():
                    if node != "elma-head":  # the brain's inputs arrive by delivery
                        variables.report_outputs(session, node, values, source="sim")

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
    print(f"  storage.nodes.live.write_values          {timings['ours']:7.2f} ms")
    print(f"  storage.nodes.variables.report_outputs   {timings['peer']:7.2f} ms")
    print(f"  ratio {timings['peer'] / timings['ours']:.1f} times faster")


if __name__ == "__main__":
    main()
