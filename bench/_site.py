"""A synthetic site for the benchmarks: N nodes on a grid, about 3 edges each.

Deterministic (one seeded RNG), so every run measures the same data.  Each
node is a realistic small LOM: a functional block with four network
variables, a spoken description, a static feature on every tenth node and a
tag on every hundredth.
"""

from __future__ import annotations

import json
import random
from pathlib import Path
from typing import Any

OUT = Path(__file__).parent / "out"


def node_id(i: int) -> str:
    return f"n{i:06d}"


def site(n: int, edges_per_node: int = 3, seed: int = 7) -> dict[str, Any]:
    rng = random.Random(seed)
    side = max(1, int(n**0.5))
    nodes = []
    for i in range(n):
        x, y = i % side, i // side
        targets: set[int] = set()
        for j in (i + 1, i + side):  # grid neighbours to the east and north
            if j < n and len(targets) < edges_per_node:
                targets.add(j)
        while len(targets) < edges_per_node:
            j = rng.randrange(n)
            if j != i:
                targets.add(j)
        edges = [
            {
                "to": node_id(j),
                "difficulty": round(rng.uniform(0.5, 10.0), 3),
                "kind": rng.choice(("corridor", "door", "corridor", "ramp", "stairs", "lift")),
            }
            for j in sorted(targets)
        ]
        lom: dict[str, Any] = {
            "adjacency": {"edges": edges},
            "control": {
                "blocks": [
                    {
                        "name": "room",
                        "network_variables": [
                            {"name": "nviLamp", "direction": "in", "type": "SNVT_switch"},
                            {"name": "nvoLampFb", "direction": "out", "type": "SNVT_switch"},
                            {
                                "name": "nvoTemp",
                                "direction": "out",
                                "type": "SNVT_temp_p",
                                "value": round(rng.uniform(18, 24), 2),
                            },
                            {"name": "nvoOccupancy", "direction": "out", "type": "SNVT_occupancy"},
                        ],
                    }
                ]
            },
            "localisation": {
                "representations": [{"kind": "speech", "text": f"Room {x}-{y}, floor {y % 5}."}]
            },
        }
        if i % 10 == 0:
            lom["static_features"] = {
                "features": [
                    {"guid": f"urn:bench:feature-{i}", "kind": "telephone", "label": "Telephone"}
                ]
            }
        if i % 100 == 0:
            lom["dynamic_features"] = {"tags": [{"tag": f"tag-{i}", "kind": "person"}]}
        nodes.append(
            {
                "id": node_id(i),
                "name": f"Room {x}-{y}",
                "kind": "room",
                "location": {
                    "site": "bench",
                    "building": f"b{y // 50}",
                    "floor": str(y % 5),
                    "x": float(x),
                    "y": float(y),
                    "z": 0.0,
                },
                "lom": lom,
            }
        )
    return {"nodes": nodes}


def site_file(n: int, seed: int = 7) -> Path:
    """The site as a JSON file, written once and reused.

    Another ``seed`` gives the same nodes with other edges and values: an
    update of every node, for an upsert to write."""
    OUT.mkdir(exist_ok=True)
    path = OUT / (f"site-{n}.json" if seed == 7 else f"site-{n}-seed{seed}.json")
    if not path.exists():
        path.write_text(json.dumps(site(n, seed=seed), separators=(",", ":")))
    return path


def imported_rows(
    node: Any, pk: int, now: Any
) -> tuple[dict[str, Any], dict[str, Any], list[dict[str, Any]]]:
    """A validated ``NodeCreate``'s node columns (``rows.insert_nodes`` writes them), history
    row and edge rows, as ``lom import`` writes them (:func:`storage.bundle.created_rows`),
    for benches that fill a database faster than the import would."""
    from storage.bundle import created_rows
    from storage.nodes import rows

    node_row, history = created_rows(node, pk, now)
    return node_row, history, rows.edge_rows(node, pk)
