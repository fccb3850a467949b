"""Phase 1, in process: ``lom.routing`` against networkx on the same arcs and pairs.

Builds the graph and landmarks as the server would, times ``Router.shortest``
on every pair, checks each route is a chain of arcs summing to its cost, then
times networkx's ``bidirectional_dijkstra`` on a ``DiGraph`` of the same arcs
and requires every cost to agree.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any

import numpy as np

from bench._routing.building import KINDS, Building
from bench._routing.measure import MIB, agree, rss_mib, stats


def landmark_count(n: int) -> int:
    """The server's rule: ``LOM_ROUTE_LANDMARKS``, else 16, or 8 above ``MANY_NODES``."""
    if os.environ.get("LOM_ROUTE_LANDMARKS"):
        return int(os.environ["LOM_ROUTE_LANDMARKS"])
    try:
        from storage.runtime.route_graph import MANY_NODES
    except ImportError:  # the rule of the spike
        MANY_NODES = 300_000  # noqa: N806
    return 16 if n <= MANY_NODES else 8


def in_process(b: Building, pairs: list[tuple[int, int]], nx_pairs: int) -> dict[str, Any]:
    first_in_process = "lom.routing" not in sys.modules
    before_import = rss_mib()
    started = time.perf_counter()
    from lom.routing import landmarks
    from lom.routing.graph import EdgeTable, Graph
    from lom.routing.search import Router

    # the kernels once on a toy graph: numba compiles them, or loads its cache
    toy = Graph.build(
        ["a", "b"],
        [False, False],
        EdgeTable(
            np.array([b"a"]),
            np.array([b"b"]),
            np.array([1.0]),
            ["corridor"],
            np.array([True]),
            np.array([True]),
            np.zeros(1, np.int16),
        ),
    )
    Router(toy, landmarks.choose(toy, 1)).shortest(0, 1)
    warm_s = time.perf_counter() - started
    numba_mib = rss_mib() - before_import

    names = np.array(b.ids, dtype=np.bytes_)
    table = EdgeTable(
        owner=names[b.owner],
        to=names[b.to],
        difficulty=b.difficulty,
        kind=[KINDS[k] for k in b.kind.tolist()],
        step_free=b.step_free,
        two_way=b.two_way,
        position=b.position,
    )
    started = time.perf_counter()
    graph = Graph.build(b.ids, np.zeros(b.n, bool), table)
    build_s = time.perf_counter() - started
    count = landmark_count(b.n)
    started = time.perf_counter()
    marks = landmarks.choose(graph, count)
    landmarks_s = time.perf_counter() - started
    router = Router(graph, marks)

    def ix(i: int) -> int:
        found = graph.index(b.ids[i])
        assert found is not None
        return found

    ours: list[float] = []
    costs: list[float] = []
    hops: list[int] = []
    for s, t in pairs:
        si, ti = ix(s), ix(t)
        started = time.perf_counter()
        path = router.shortest(si, ti)
        ours.append(time.perf_counter() - started)
        assert path is not None, f"no route {b.ids[s]} -> {b.ids[t]}"
        arcs = np.array(path.arcs, np.int64)
        assert (path.nodes[0], path.nodes[-1]) == (si, ti), "the route's ends"
        assert np.array_equal(graph.f_src[arcs[1:]], graph.f_dst[arcs[:-1]]), "a broken route"
        assert agree(float(graph.f_w[arcs].sum()), path.cost), "a cost not its arcs' sum"
        costs.append(path.cost)
        hops.append(path.hops)
    scratch = sum(a.nbytes for a in (router.df, router.dr, router.pf, router.pr, router.pot)) + sum(
        a.nbytes for a in (router.sf, router.sr, router.ps, router.ban_node)
    )

    import networkx as nx

    before_nx = rss_mib()
    started = time.perf_counter()
    src, dst, w = b.arcs()
    order = np.lexsort((w, dst, src))  # the cheapest of parallel arcs first, kept
    src, dst, w = src[order], dst[order], w[order]
    first = np.ones(src.size, bool)
    first[1:] = (src[1:] != src[:-1]) | (dst[1:] != dst[:-1])
    peer = nx.DiGraph()
    peer.add_nodes_from(range(b.n))
    peer.add_weighted_edges_from(
        zip(src[first].tolist(), dst[first].tolist(), w[first].tolist(), strict=True)
    )
    nx_build_s = time.perf_counter() - started
    nx_mib = rss_mib() - before_nx
    theirs: list[float] = []
    for k, (s, t) in enumerate(pairs[:nx_pairs]):
        started = time.perf_counter()
        length, _ = nx.bidirectional_dijkstra(peer, s, t, weight="weight")
        theirs.append(time.perf_counter() - started)
        if not agree(float(length), costs[k]):
            raise AssertionError(
                f"{b.ids[s]} -> {b.ids[t]}: lom.routing {costs[k]!r}, networkx {length!r}"
            )
    del peer
    same = stats(ours[: len(theirs)])
    nx_stats = stats(theirs)
    return {
        "landmarks": count,
        "first_in_process": first_in_process,
        "warm_up_s": warm_s,
        "numba_rss_mib": numba_mib,
        "build_s": build_s,
        "landmarks_s": landmarks_s,
        "graph_mib": graph.nbytes() / MIB,
        "landmarks_mib": marks.nbytes() / MIB,
        "graph_and_landmarks_mib": (graph.nbytes() + marks.nbytes()) / MIB,
        "router_scratch_mib": scratch / MIB,
        "ours": stats(ours),
        "ours_on_nx_pairs": same,
        "networkx": nx_stats,
        "networkx_build_s": nx_build_s,
        "networkx_rss_mib": nx_mib,
        "ratio_p50": nx_stats["p50_ms"] / same["p50_ms"],
        "ratio_mean": nx_stats["mean_ms"] / same["mean_ms"],
        "costs_checked": len(theirs),
        "mean_hops": float(np.mean(hops)),
        "costs": costs,
    }
