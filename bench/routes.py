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
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from bench import _smoke as smoke  # noqa: E402
from bench._routing.building import floors_for, generate, make_pairs  # noqa: E402
from bench._routing.database import database  # noqa: E402
from bench._routing.in_process import in_process  # noqa: E402
from bench._routing.measure import MIB  # noqa: E402
from bench._routing.report import report  # noqa: E402
from bench._routing.through_api import through_api  # noqa: E402


def parse_sizes(text: str) -> list[int]:
    return [int(float(part)) for part in text.split(",") if part.strip()]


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
