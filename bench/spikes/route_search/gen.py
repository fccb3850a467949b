"""Generate building graphs g1e4/g1e5/g1e6 (.npz with arcs + 200 pairs in the largest SCC)."""
import sys, time, numpy as np
from common import generate, make_pairs, DATA, SIZES
import os
for size in (sys.argv[1:] or list(SIZES)):
    t0 = time.time()
    n, src, dst, w, kind = generate(size)
    pairs, scc, ncomp = make_pairs(n, src, dst)
    np.savez(os.path.join(DATA, f"g{size}.npz"), n=n, src=src, dst=dst, w=w, kind=kind, pairs=np.array(pairs))
    und_oneway = None
    print(f"{size}: n={n} arcs={src.size} avg_out_deg={src.size/n:.2f} kinds={np.bincount(kind, minlength=5).tolist()} "
          f"largest_SCC={scc} ({scc/n:.1%}) comps={ncomp} gen {time.time()-t0:.1f}s")
