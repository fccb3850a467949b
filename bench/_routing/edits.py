"""Phase 4, edit visibility: how soon a route sees an edge added through the API.

Adds a cheap one-way corridor between a pair's ends with ``PATCH
.../lom/adjacency`` and asks for that route until it takes the new edge, then
times routes while the landmarks are stale and once they are recomputed.
"""

from __future__ import annotations

import json
import time
from typing import Any

import httpx

from bench._routing.building import Building
from bench._routing.measure import agree, stats
from bench._routing.server import graph_status, route


def edit_visibility(
    api: httpx.Client, b: Building, names: list[tuple[str, str]], costs: list[float]
) -> dict[str, Any]:
    """Add a cheap one-way corridor s -> t to a pair's start; time until routes use it."""
    src, dst, _ = b.arcs()
    neighbours = set(zip(src.tolist(), dst.tolist(), strict=True))
    index = {name: i for i, name in enumerate(b.ids)}
    s = t = ""
    cost = 0.0
    for (s, t), cost in zip(names, costs, strict=True):
        if cost > 10 and (index[s], index[t]) not in neighbours:
            break
    difficulty = round(cost / 2, 3)
    got = api.get(f"/nodes/{s}/lom/adjacency")
    assert got.status_code == 200, got.text
    edges = got.json()["edges"]
    edges.append({"to": t, "difficulty": difficulty, "kind": "corridor", "direction": "one_way"})
    started = time.perf_counter()
    patched = api.patch(
        f"/nodes/{s}/lom/adjacency",
        content=json.dumps({"edges": edges}),
        headers={"content-type": "application/merge-patch+json", "if-match": got.headers["etag"]},
    )
    answered = time.perf_counter()
    assert patched.status_code == 200, patched.text
    out: dict[str, Any] = {
        "pair": [s, t],
        "old_cost": cost,
        "new_cost": difficulty,
        "patch_ms": (answered - started) * 1e3,
        "visible_after_ms": None,
        "requests_until_visible": None,
        "failures": [],
    }
    requests = 0
    while time.perf_counter() - answered < 10 and len(out["failures"]) < 5:
        try:
            took, got = route(api, s, t)
        except httpx.TransportError as exc:
            out["failures"].append(f"{type(exc).__name__}: {exc}")
            continue
        requests += 1
        if requests == 1:
            out["first_request_ms"] = took * 1e3
        if got.status_code != 200:
            out["failures"].append(f"{got.status_code}: {got.text[:200]}")
        elif agree(float(got.json()["cost"]), difficulty):
            out["visible_after_ms"] = (time.perf_counter() - answered) * 1e3
            out["requests_until_visible"] = requests
            break
    if out["visible_after_ms"] is None:
        return out
    out["next_request_ms"] = route(api, s, t)[0] * 1e3
    out["routes_after_edit"] = stats([route(api, a, z)[0] for a, z in names[1:51]])
    status = graph_status(api)
    if status is not None:
        out["stale_landmarks"] = status["stale_landmarks"]
        started = time.perf_counter()
        while status["stale_landmarks"] and time.perf_counter() - started < 120:
            time.sleep(0.1)
            status = graph_status(api) or status
        out["landmarks_recomputed_s"] = time.perf_counter() - answered
        out["routes_after_recompute"] = stats([route(api, a, z)[0] for a, z in names[1:51]])
    return out
