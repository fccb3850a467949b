"""Phases 2 and 3, through the API: ``GET /routes`` on the same pairs, and the server's memory.

Serves a copy of the cached database, reads sampled nodes back, times the first
route (the graph loads then), waits for the landmarks, times every pair on one
keep-alive client against the in-process costs, then checks the contract's
404 and 422 and runs the edit probe.  The memory peer is the same server over an
empty database.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from bench._routing.building import Building, declared, node_create, owned_edges, unreachable_pair
from bench._routing.database import CACHE
from bench._routing.edits import edit_visibility
from bench._routing.measure import agree, rss_mib, stats
from bench._routing.server import graph_status, route, serve
from bench._servers import BIN, admin_token


def check_nodes(api: httpx.Client, b: Building, samples: int = 5) -> int:
    """The server reads sampled nodes with the adjacency the building gave them."""
    rng = np.random.default_rng(11)
    owned = owned_edges(b)
    for i in rng.integers(0, b.n, samples).tolist():
        got = api.get(f"/nodes/{b.ids[i]}")
        assert got.status_code == 200, f"GET /nodes/{b.ids[i]}: {got.status_code} {got.text}"
        want = node_create(b, i, declared(b, i, owned))["lom"]["adjacency"]["edges"]
        edges = got.json()["lom"]["adjacency"]["edges"]
        fields = ("to", "difficulty", "kind", "step_free", "direction")
        assert [{k: e[k] for k in fields} for e in edges] == want, b.ids[i]
    return samples


def settle(
    api: httpx.Client, pid: int, probes: list[tuple[str, str]], timeout: float
) -> dict[str, Any]:
    """Wait for the landmarks: by ``GET /routes/graph`` when the server has it, else by
    route requests until their latency and the resident set stop moving."""
    started = time.monotonic()
    status = graph_status(api)
    if status is not None:
        while time.monotonic() - started < timeout:
            if status["landmarks"] >= status["landmarks_wanted"] and not status["stale_landmarks"]:
                return {"how": "GET /routes/graph", "seconds": time.monotonic() - started, **status}
            time.sleep(0.1)
            status = graph_status(api) or status
        return {"how": "timeout", "seconds": time.monotonic() - started, **status}
    history: list[tuple[float, float]] = []
    while time.monotonic() - started < timeout:
        times = [route(api, s, t)[0] for s, t in probes]
        history.append((float(np.median(times)) * 1e3, rss_mib(pid)))
        if len(history) >= 6 and time.monotonic() - started >= 3:
            lat = [h[0] for h in history[-5:]]
            mem = [h[1] for h in history[-5:]]
            if max(mem) - min(mem) < 2.0 and max(lat) <= 1.3 * min(lat) + 0.2:
                return {"how": "latency and RSS stable", "seconds": time.monotonic() - started}
        time.sleep(0.25)
    return {"how": "timeout", "seconds": time.monotonic() - started}


def baseline_rss(work: Path) -> float:
    """RSS of a server over an empty database once its (empty) graph is loaded: the peer
    of the memory figure, since the server loads the graph at start-up."""
    empty = work / "empty.db"
    env = {**os.environ, "LOM_DATABASE_URL": f"sqlite:///{empty}"}
    subprocess.run(
        [str(BIN / "lom"), "db", "upgrade"], env=env, check=True, capture_output=True, cwd=work
    )
    proc, base, _ = serve(empty, work)
    try:
        with httpx.Client(base_url=base + "/api/v1", timeout=60) as api:
            api.get("/routes/graph")
            time.sleep(1.0)
            return rss_mib(proc.pid)
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def through_api(
    b: Building, db: Path, pairs: list[tuple[int, int]], costs: list[float]
) -> dict[str, Any]:
    work = Path(tempfile.mkdtemp(prefix="routes-", dir=CACHE))
    out: dict[str, Any] = {}
    try:
        out["rss_before_mib"] = baseline_rss(work)
        served = work / "bench.db"
        shutil.copyfile(db, served)
        auth = {"Authorization": f"Bearer {admin_token(f'sqlite:///{served}')}"}
        started = time.monotonic()
        proc, base, log = serve(served, work)
        try:
            with httpx.Client(base_url=base + "/api/v1", headers=auth, timeout=300) as api:
                out["nodes_checked"] = check_nodes(api, b)
                names = [(b.ids[s], b.ids[t]) for s, t in pairs]
                took, got = route(api, *names[0])
                out["first_request_ms"] = took * 1e3
                out["first_answer_after_start_s"] = time.monotonic() - started
                if got.status_code != 200:
                    out["missing"] = f"GET /routes answered {got.status_code}: {got.text[:300]}"
                    return out
                out["rss_after_first_mib"] = rss_mib(proc.pid)
                out["settle"] = settle(api, proc.pid, names[1:9], 300.0 if b.n > 300_000 else 60.0)
                out["rss_ready_mib"] = rss_mib(proc.pid)
                out["rss_growth_mib"] = out["rss_ready_mib"] - out["rss_before_mib"]
                times, wrong = [], []
                for (s, t), cost in zip(names, costs, strict=True):
                    took, got = route(api, s, t)
                    times.append(took)
                    body = got.json() if got.status_code == 200 else {}
                    if got.status_code != 200 or not agree(float(body["cost"]), cost):
                        wrong.append((s, t, got.status_code, body.get("cost"), cost))
                    elif body["nodes"][0] != s or body["nodes"][-1] != t:
                        wrong.append((s, t, "ends", body["nodes"][:1], body["nodes"][-1:]))
                out["routes"] = stats(times)
                out["wrong"] = wrong[:5]
                out["wrong_count"] = len(wrong)
                out["rss_after_routes_mib"] = rss_mib(proc.pid)
                for name, phase in (
                    ("contract", lambda: contract(api, b, pairs[0][0])),
                    ("edit", lambda: edit_visibility(api, b, names, costs)),
                ):
                    try:
                        out[name] = phase()
                    except (httpx.HTTPError, AssertionError, KeyError, ValueError) as exc:
                        out[name] = {"error": f"{type(exc).__name__}: {exc}"}
        finally:
            proc.terminate()
            proc.wait(timeout=30)
            tail = log.read_text(errors="replace").strip()
            if tail:
                out["server_log_tail"] = tail[-3000:]
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return out


def contract(api: httpx.Client, b: Building, s: int) -> dict[str, Any]:
    """The statuses the contract promises: 404 for an unknown node, 422 for no route."""
    found: dict[str, Any] = {}
    _, got = route(api, b.ids[s], "b1-f99-x99999")
    found["unknown_node"] = [got.status_code, got.headers.get("content-type")]
    none = unreachable_pair(b, s)
    if none is not None:
        _, got = route(api, b.ids[none[0]], b.ids[none[1]])
        found["no_route"] = [got.status_code, got.headers.get("content-type")]
    return found
