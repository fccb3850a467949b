"""Usage: bench_mem.py METHOD [SIZE]  -> RSS growth (MiB) of holding the graph in METHOD's representation.
Imports happen before the baseline; input arrays are loaded before the baseline; temporaries are freed and
malloc_trim'd before measuring. Also reports RSS after 20 queries (workspace pages touched)."""
import sys, time
import numpy as np
from common import load, rss, trim, save

method = sys.argv[1]
size = sys.argv[2] if len(sys.argv) > 2 else "1e6"
MiB = 2 ** 20
r_start = rss()
if method.startswith("numba"):
    import numba  # noqa
    from common import CSR, ALT, path_nodes
elif method == "nx":
    import networkx as nx
elif method == "scipy":
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra
elif method == "rx":
    import rustworkx as rx
elif method == "igraph":
    import igraph as ig
r_import = rss()
if method.startswith("numba"):
    # load the JIT-compiled kernels (from cache) on a tiny graph first, so the JIT/LLVM runtime memory
    # is not attributed to the graph structure; report it separately.
    _n, _s, _d, _w, _k, _p = load("1e4")
    _G = ALT(_n, _s, _d, _w, _k, L=2); _G.query(*_p[0]); CSR.query(_G, *_p[0])
    del _G; trim()
r_jit = rss()
n, src, dst, w, kind, pairs = load(size)
trim()
r0 = rss()
t0 = time.perf_counter()
extra = {}
if method == "numba_csr":
    G = CSR(n, src, dst, w, kind)
    del G.orig_to_eid
    extra["nominal_graph_MiB"] = G.nbytes_graph() / MiB
    q = lambda s, t: G.query(s, t)
elif method.startswith("numba_alt"):
    G = ALT(n, src, dst, w, kind, L=int(method[9:] or 16), dtype=np.float32)
    del G.orig_to_eid
    extra["nominal_graph_MiB"] = G.nbytes_graph() / MiB
    extra["nominal_landmarks_MiB"] = G.nbytes_landmarks() / MiB
    extra["prep_s"] = G.prep_s
    q = lambda s, t: G.query(s, t)
elif method == "nx":
    G = nx.DiGraph()
    G.add_nodes_from(range(n))
    G.add_edges_from((u, v, {"weight": x, "kind": k}) for u, v, x, k in
                     zip(src.tolist(), dst.tolist(), w.tolist(), kind.tolist()))
    q = lambda s, t: nx.bidirectional_dijkstra(G, s, t)
elif method == "scipy":
    A = sp.csr_array((w, (src, dst)), shape=(n, n))
    A.indices = A.indices.astype(np.int32); A.indptr = A.indptr.astype(np.int32)
    kind_csr = None
    extra["nominal_graph_MiB"] = (A.data.nbytes + A.indices.nbytes + A.indptr.nbytes) / MiB
    q = lambda s, t: dijkstra(A, directed=True, indices=s, return_predecessors=True)
elif method == "rx":
    G = rx.PyDiGraph()
    G.add_nodes_from([None] * n)
    G.add_edges_from(list(zip(src.tolist(), dst.tolist(), w.tolist())))
    q = lambda s, t: rx.digraph_dijkstra_shortest_paths(G, s, target=t, weight_fn=float)
elif method == "igraph":
    G = ig.Graph(n=n, edges=np.column_stack([src, dst]).tolist(), directed=True)
    G.es["weight"] = w.tolist()
    q = lambda s, t: G.get_shortest_path(s, t, weights="weight", output="epath")
build = time.perf_counter() - t0
trim()
r1 = rss()
for s, t in pairs[:20 if method not in ("nx", "scipy") else 3]:
    q(s, t)
trim()
r2 = rss()
res = {"method": method, "size": size, "import_MiB": (r_import - r_start) / MiB, "jit_load_MiB": (r_jit - r_import) / MiB,
       "graph_MiB": (r1 - r0) / MiB, "after_queries_MiB": (r2 - r0) / MiB, "build_s": build, **extra}
save(f"mem_{size}_{method}", res)
print(" ".join(f"{k}={v:.1f}" if isinstance(v, float) else f"{k}={v}" for k, v in res.items()))
