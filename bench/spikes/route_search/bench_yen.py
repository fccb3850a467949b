"""Usage: bench_yen.py SIZE [N_NUMBA_PAIRS] [N_NX_PAIRS]
Yen k-shortest loopless paths on top of the masked numba kernels (ALT and plain bidij) vs
networkx.shortest_simple_paths (islice 3). Verifies the k costs match."""
import sys, time, itertools
import numpy as np
from common import load, pct, save, ALT, yen

size = sys.argv[1] if len(sys.argv) > 1 else "1e5"
nn = int(sys.argv[2]) if len(sys.argv) > 2 else 50
nxn = int(sys.argv[3]) if len(sys.argv) > 3 else 3
n, src, dst, w, kind, pairs = load(size)
G = ALT(n, src, dst, w, kind, L=16)
yen(G, *pairs[0], 3); G.use_alt = False; yen(G, *pairs[0], 3); G.use_alt = True
res = {}
for label, use_alt, K, pp in [("numba_alt_k3", True, 3, pairs[:nn]), ("numba_bidij_k3", False, 3, pairs[:nn]),
                              ("numba_alt_k10", True, 10, pairs[:20])]:
    G.use_alt = use_alt
    ts, costs, spurs = [], [], []
    for s, t in pp:
        t1 = time.perf_counter(); A = yen(G, s, t, K); ts.append(time.perf_counter() - t1)
        costs.append([c for c, _, _ in A])
        for c, nodes, _ in A:
            assert len(set(nodes)) == len(nodes), "path not loopless"
    res[label] = {**pct(ts), "costs": costs}
    print(f"{size} {label:16s} p50 {res[label]['p50_ms']:9.2f}ms p99 {res[label]['p99_ms']:9.2f}ms  n={len(pp)}")
G.use_alt = True
a, b = res["numba_alt_k3"]["costs"], res["numba_bidij_k3"]["costs"]
agree_internal = sum(np.allclose(x, y, rtol=1e-9, atol=0) for x, y in zip(a, b))
print("alt vs plain Yen agree:", agree_internal, "/", len(a))

import networkx as nx
NX = nx.DiGraph(); NX.add_nodes_from(range(n))
NX.add_weighted_edges_from(zip(src.tolist(), dst.tolist(), w.tolist()))
ts, agree = [], 0
for i, (s, t) in enumerate(pairs[:nxn]):
    t1 = time.perf_counter()
    P = list(itertools.islice(nx.shortest_simple_paths(NX, s, t, weight="weight"), 3))
    ts.append(time.perf_counter() - t1)
    c = [sum(NX[u][v]["weight"] for u, v in zip(p, p[1:])) for p in P]
    ok = np.allclose(c, a[i], rtol=1e-9, atol=0)
    agree += ok
    print(f"  nx pair {i}: {ts[-1]:.2f}s costs {np.round(c, 6).tolist()} numba {np.round(a[i], 6).tolist()} match={ok}")
res["nx_k3"] = {**pct(ts), "agree": f"{agree}/{len(ts)}"}
print(f"{size} nx_k3 p50 {res['nx_k3']['p50_ms']:.0f}ms  agree {agree}/{len(ts)}")
save(f"yen_{size}", res)
