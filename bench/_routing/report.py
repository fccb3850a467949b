"""The printed report of one building size, with each target's verdict."""

from __future__ import annotations

from typing import Any

from bench._routing.measure import MIB

API_P50_TARGET_MS = 10.0
GRAPH_MIB_TARGET = 300.0
EDIT_TARGET_MS = 100.0
RATIO_TARGET = 20.0


def verdict(ok: bool) -> str:
    return "ok" if ok else "MISS"


def report(n: int, figures: dict[str, Any]) -> None:
    p = figures["in_process"]
    print(
        f"\n{n:,} nodes, {figures['arcs']:,} arcs, {figures['floors']} floors; "
        f"pairs from the largest SCC ({figures['scc']:,} nodes), mean {p['mean_hops']:.0f} hops"
    )
    print(
        f"  build {p['build_s'] * 1e3:.0f} ms, {p['landmarks']} landmarks "
        f"{p['landmarks_s']:.2f} s, graph {p['graph_mib']:.1f} + landmarks "
        f"{p['landmarks_mib']:.1f} = {p['graph_and_landmarks_mib']:.1f} MiB "
        f"(router scratch {p['router_scratch_mib']:.1f} MiB)"
        + (
            f"; kernels warm-up {p['warm_up_s']:.2f} s, numba +{p['numba_rss_mib']:.0f} MiB RSS"
            if p["first_in_process"]
            else ""
        )
    )
    print(
        f"  networkx DiGraph: built in {p['networkx_build_s']:.1f} s, "
        f"+{p['networkx_rss_mib']:.0f} MiB RSS"
    )
    print(f"  {'in process, ms':28s} {'p50':>9s} {'p99':>9s} {'mean':>9s} {'pairs':>6s}")
    rows_ = [("lom.routing", p["ours"]), ("networkx bidirectional", p["networkx"])]
    if p["networkx"]["n"] != p["ours"]["n"]:
        rows_.insert(1, ("lom.routing, networkx's pairs", p["ours_on_nx_pairs"]))
    for name, s in rows_:
        print(f"  {name:28s} {s['p50_ms']:9.3f} {s['p99_ms']:9.3f} {s['mean_ms']:9.3f} {s['n']:6d}")
    line = (
        f"  networkx / ours: p50 {p['ratio_p50']:.0f}x, mean {p['ratio_mean']:.0f}x; "
        f"costs agree within 1e-9 on all {p['costs_checked']} pairs"
    )
    if n == 100_000:
        line += f"   (target >= {RATIO_TARGET:.0f}x) [{verdict(p['ratio_p50'] >= RATIO_TARGET)}]"
    print(line)
    if n >= 1_000_000:
        mib = p["graph_and_landmarks_mib"]
        print(
            f"  graph and landmarks {mib:.0f} MiB (target < {GRAPH_MIB_TARGET:.0f}) "
            f"[{verdict(mib < GRAPH_MIB_TARGET)}]"
        )
    h = figures.get("http")
    if h is None:
        return
    if h.get("db_build_s") is not None:
        print(f"  database built in {h['db_build_s']:.0f} s: {h['db']} ({h['db_mib']:.0f} MiB)")
    print(
        f"  lom serve: {h['nodes_checked']} sampled nodes read back with their adjacency; "
        f"RSS of the same server over an empty database: {h['rss_before_mib']:.0f} MiB"
    )
    if "missing" in h:
        print(f"  GET /routes not available: {h['missing']}")
        return
    st = h["settle"]
    line = (
        f"  first GET /routes {h['first_request_ms']:.0f} ms, answered "
        f"{h['first_answer_after_start_s']:.1f} s after start-up (the graph loads then; RSS "
        f"{h['rss_after_first_mib']:.0f} MiB); landmarks ready {st['seconds']:.1f} s later "
        f"({st['how']}): RSS {h['rss_ready_mib']:.0f} MiB, {h['rss_growth_mib']:+.0f} MiB"
    )
    if "bytes" in st:
        line += f"; the server counts {st['bytes'] / MIB:.0f} MiB of arrays"
    print(line)
    r = h["routes"]
    line = (
        f"  GET /routes, sequential keep-alive: p50 {r['p50_ms']:.2f} ms, p99 "
        f"{r['p99_ms']:.2f} ms, mean {r['mean_ms']:.2f} ms ({r['n']} pairs, "
        f"{h['wrong_count']} wrong)"
    )
    if n == 100_000:
        line += f"   (target p50 < {API_P50_TARGET_MS:.0f} ms) "
        line += f"[{verdict(r['p50_ms'] < API_P50_TARGET_MS and not h['wrong_count'])}]"
    print(line)
    if h["wrong_count"]:
        print(f"    e.g. {h['wrong']}")
    if n >= 1_000_000:
        growth = h["rss_growth_mib"]
        line = f"  server memory for the graph (target < {GRAPH_MIB_TARGET:.0f} MiB): "
        if "bytes" in st:
            arrays = st["bytes"] / MIB
            line += f"its arrays {arrays:.0f} MiB [{verdict(arrays < GRAPH_MIB_TARGET)}], "
        line += (
            f"RSS growth {growth:.0f} MiB [{verdict(growth < GRAPH_MIB_TARGET)}] "
            "(against the empty-database server, numba loaded in both)"
        )
        print(line)
    print(f"  contract (status, content type): {h['contract']}")
    e = h.get("edit", {})
    if "error" in e:
        print(f"  edit: {e['error']}")
    elif e.get("visible_after_ms") is None:
        print(f"  edit: PATCH adjacency {e['patch_ms']:.1f} ms; never seen: {e['failures'][:2]}")
    elif e:
        seen = e["visible_after_ms"]
        ok = seen < EDIT_TARGET_MS and e["requests_until_visible"] == 1
        print(
            f"  edit: PATCH adjacency {e['patch_ms']:.1f} ms; {e['pair'][0]} -> {e['pair'][1]} "
            f"{e['old_cost']:.2f} -> {e['new_cost']:.3f} seen {seen:.2f} ms after its answer "
            f"(request {e['requests_until_visible']}); the next {e['next_request_ms']:.2f} ms"
            f"   (target < {EDIT_TARGET_MS:.0f} ms) [{verdict(ok)}]"
        )
        a = e["routes_after_edit"]
        line = (
            f"  {e.get('stale_landmarks', '?')} landmarks stale after the edit; 50 routes then: "
            f"p50 {a['p50_ms']:.2f} ms, p99 {a['p99_ms']:.2f} ms"
        )
        if "routes_after_recompute" in e:
            c = e["routes_after_recompute"]
            line += (
                f"; recomputed {e['landmarks_recomputed_s']:.1f} s after the edit, then "
                f"p50 {c['p50_ms']:.2f} ms, p99 {c['p99_ms']:.2f} ms"
            )
        print(line)
    if "Traceback" in h.get("server_log_tail", ""):
        last = h["server_log_tail"].strip().splitlines()[-1]
        print(f"  the server logged errors; the last: {last}")
