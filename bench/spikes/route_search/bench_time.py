"""Usage: bench_time.py SIZE METHOD [NPAIRS]
Times single-pair queries for METHOD on the same pairs; writes results/time_SIZE_METHOD.json
with per-query costs so exactness can be checked against networkx.
METHOD in: nx, scipy_full, scipy_limit_oracle, scipy_limit_doubling, numba, rx, igraph"""
import sys, time, json, os
import numpy as np
from common import load, pct, save, RES

size, method = sys.argv[1], sys.argv[2]
npairs = int(sys.argv[3]) if len(sys.argv) > 3 else 200
n, src, dst, w, kind, pairs = load(size)
pairs = pairs[:npairs]

# arc lookup for path validation
key = src.astype(np.int64) * n + dst
ordk = np.argsort(key); skey = key[ordk]; sw = w[ordk]


def path_cost(nodes):
    a = np.asarray(nodes, np.int64)
    if a.size < 2:
        return 0.0
    k = a[:-1] * n + a[1:]
    i = np.searchsorted(skey, k)
    assert np.all(skey[np.minimum(i, skey.size - 1)] == k), "path uses a non-existent arc"
    return float(sw[i].sum())


t0 = time.perf_counter()
if method == "nx":
    import networkx as nx
    G = nx.DiGraph()
    G.add_nodes_from(range(n))
    G.add_edges_from((u, v, {"weight": x, "kind": k}) for u, v, x, k in
                     zip(src.tolist(), dst.tolist(), w.tolist(), kind.tolist()))

    def q(s, t):
        c, p = nx.bidirectional_dijkstra(G, s, t, weight="weight")
        return c, p
elif method.startswith("scipy"):
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra
    A = sp.csr_array((w, (src, dst)), shape=(n, n))
    A.indices = A.indices.astype(np.int32); A.indptr = A.indptr.astype(np.int32)

    def walk(pred, s, t):
        p = [t]
        while p[-1] != s:
            p.append(int(pred[p[-1]]))
        return p[::-1]

    if method == "scipy_full":
        def q(s, t):
            d, pred = dijkstra(A, directed=True, indices=s, return_predecessors=True)
            return float(d[t]), walk(pred, s, t)
    elif method == "scipy_limit_oracle":
        # best case: limit = exact distance (known only in hindsight) -> bounds work of a uni-directional early exit
        ref = json.load(open(os.path.join(RES, f"time_{size}_numba.json")))["costs"]
        lim = {p: c for p, c in zip(map(tuple, json.load(open(os.path.join(RES, f"time_{size}_numba.json")))["pairs"]), ref)}

        def q(s, t):
            d, pred = dijkstra(A, directed=True, indices=s, return_predecessors=True, limit=lim[(s, t)] * (1 + 1e-12))
            return float(d[t]), walk(pred, s, t)
    elif method == "scipy_limit_doubling":
        def q(s, t):
            L = 32.0
            while True:
                d, pred = dijkstra(A, directed=True, indices=s, return_predecessors=True, limit=L)
                if np.isfinite(d[t]) or L > 1e12:
                    return float(d[t]), walk(pred, s, t)
                L *= 2.0
elif method == "numba":
    from common import CSR, path_nodes
    G = CSR(n, src, dst, w, kind)

    def q(s, t):
        c, p = G.query(s, t)
        return c, path_nodes(G, s, p)
elif method.startswith("numba_alt"):   # numba_alt[L][_64]  e.g. numba_alt16, numba_alt8_64
    from common import ALT, path_nodes
    spec = method[len("numba_alt"):] or "16"
    L = int(spec.split("_")[0]); dt = np.float64 if spec.endswith("_64") else np.float32
    G = ALT(n, src, dst, w, kind, L=L, dtype=dt)
    print("landmark prep", round(G.prep_s, 2), "s; tables", round(G.nbytes_landmarks() / 2**20, 1), "MiB")

    def q(s, t):
        c, p = G.query(s, t)
        return c, path_nodes(G, s, p)
elif method == "rx":
    import rustworkx as rx
    G = rx.PyDiGraph()
    G.add_nodes_from([None] * n)
    G.add_edges_from(list(zip(src.tolist(), dst.tolist(), w.tolist())))

    def q(s, t):
        p = rx.digraph_dijkstra_shortest_paths(G, s, target=t, weight_fn=float)[t]
        return None, list(p)
elif method == "rx_len":   # lengths-only call with goal (early exit), no path
    import rustworkx as rx
    G = rx.PyDiGraph()
    G.add_nodes_from([None] * n)
    G.add_edges_from(list(zip(src.tolist(), dst.tolist(), w.tolist())))

    def q(s, t):
        c = rx.digraph_dijkstra_shortest_path_lengths(G, s, edge_cost_fn=float, goal=t)[t]
        return c, None
elif method == "igraph":
    import igraph as ig
    G = ig.Graph(n=n, edges=np.column_stack([src, dst]).tolist(), directed=True)
    G.es["weight"] = w.tolist()

    def q(s, t):
        ep = G.get_shortest_path(s, t, weights="weight", mode="out", output="epath")
        return float(w[ep].sum()), [s] + dst[ep].tolist()
else:
    raise SystemExit("unknown method")
build = time.perf_counter() - t0

s0, t0_ = pairs[0]
t1 = time.perf_counter(); q(s0, t0_); first = time.perf_counter() - t1
times, costs = [], []
for s, t in pairs:
    t1 = time.perf_counter()
    c, p = q(s, t)
    times.append(time.perf_counter() - t1)
    if p is not None:
        assert p[0] == s and p[-1] == t
        pc = path_cost(p)
        if c is None:
            c = pc
        assert abs(pc - c) <= 1e-9 * max(1, c), (pc, c)
    costs.append(float(c))
res = {"size": size, "method": method, "build_s": build, "first_call_s": first, **pct(times),
       "costs": costs, "pairs": pairs}
save(f"time_{size}_{method}", res)
print(f"{size:4s} {method:22s} build {build:7.2f}s first {first*1e3:9.2f}ms  p50 {res['p50_ms']:9.3f}ms  "
      f"p99 {res['p99_ms']:9.3f}ms  n={len(times)}")
