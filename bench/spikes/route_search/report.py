"""Aggregate results/*.json into the summary tables (exactness vs networkx, p50/p99, memory)."""
import json, glob, os
import numpy as np
R = "results"
def J(p):
    return json.load(open(p)) if os.path.exists(p) else None
methods = ["nx", "scipy_full", "scipy_limit_oracle", "scipy_limit_doubling", "numba", "numba_alt8_64", "numba_alt8", "numba_alt16",
           "rx", "rx_len", "igraph"]
print(f"{'method':22s}" + "".join(f"{s:>28s}" for s in ("1e4", "1e5", "1e6")))
exact = {}
for m in methods:
    row = f"{m:22s}"
    for s in ("1e4", "1e5", "1e6"):
        r = J(f"{R}/time_{s}_{m}.json"); ref = J(f"{R}/time_{s}_nx.json"); ref2 = J(f"{R}/time_{s}_numba.json")
        if not r:
            row += f"{'-':>28s}"; continue
        row += f"{r['p50_ms']:10.3f}/{r['p99_ms']:9.3f} (n={r['n']:3d})"
        c = np.array(r["costs"])
        k = min(len(c), len(ref["costs"])); d = np.abs(c[:k] - np.array(ref["costs"][:k])) / np.array(ref["costs"][:k])
        k2 = min(len(c), len(ref2["costs"])); d2 = np.abs(c[:k2] - np.array(ref2["costs"][:k2])) / np.array(ref2["costs"][:k2])
        exact[(m, s)] = (int((d <= 1e-9).sum()), k, float(d.max()), int((d2 <= 1e-9).sum()), k2)
    print(row)
print("\nexactness: method size  match_nx/n (max rel err)  match_numba/n")
for (m, s), (a, k, e, a2, k2) in exact.items():
    print(f"  {m:22s} {s}: {a}/{k} (max {e:.1e})  vs numba {a2}/{k2}")
print("\nmemory @1e6 (RSS MiB):")
for p in sorted(glob.glob(f"{R}/mem_1e6_*.json")):
    r = J(p); print("  ", {k: (round(v, 1) if isinstance(v, float) else v) for k, v in r.items()})
for p in ["compile.json", "cons_1e5.json", "cons_1e6.json", "yen_1e5.json", "update_1e5.json", "update_1e6.json"]:
    r = J(f"{R}/{p}")
    if r is None: continue
    if p.startswith("yen"):
        r = {k: ({kk: vv for kk, vv in v.items() if kk != "costs"}) for k, v in r.items()}
    print(f"\n{p}:", json.dumps(r, default=str)[:3000])
