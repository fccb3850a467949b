"""Startup costs: `import numba` time/RSS, JIT compile of the kernels (cold cache) vs cache load (warm).
Usage: bench_compile.py  (spawns subprocesses with a fresh NUMBA_CACHE_DIR)"""
import subprocess, sys, os, shutil, json
PY = sys.executable
HERE = os.path.dirname(os.path.abspath(__file__))
child = r'''
import time, json, sys
t0 = time.perf_counter(); import numpy; t_np = time.perf_counter() - t0
import psutil; r0 = psutil.Process().memory_info().rss
t0 = time.perf_counter(); import numba; t_nb = time.perf_counter() - t0
r1 = psutil.Process().memory_info().rss
t0 = time.perf_counter(); import common; t_common = time.perf_counter() - t0
n, src, dst, w, kind, pairs = common.load("1e4")
G = common.CSR(n, src, dst, w, kind)
t0 = time.perf_counter(); G.query(*pairs[0]); t_bidij = time.perf_counter() - t0
t0 = time.perf_counter(); G.query(*pairs[1]); t_bidij2 = time.perf_counter() - t0
t0 = time.perf_counter(); A = common.ALT(n, src, dst, w, kind, L=16); t_altprep = time.perf_counter() - t0
t0 = time.perf_counter(); A.query(*pairs[0]); t_alt = time.perf_counter() - t0
r2 = psutil.Process().memory_info().rss
print(json.dumps({"import_numpy_s": t_np, "import_numba_s": t_nb, "import_numba_rss_MiB": (r1 - r0) / 2**20,
                  "import_common_s": t_common, "bidij_first_call_s": t_bidij, "bidij_second_call_s": t_bidij2,
                  "alt_prep_incl_sssp_jit_s": t_altprep, "alt_first_call_s": t_alt,
                  "rss_after_jit_MiB": (r2 - r0) / 2**20}))
'''
cache = os.path.join(HERE, "numba_cache_compiletest")
shutil.rmtree(cache, ignore_errors=True)
out = {}
for label in ("cold_cache", "warm_cache"):
    env = dict(os.environ, NUMBA_CACHE_DIR=cache)
    r = subprocess.run([PY, "-c", child], cwd=HERE, env=env, capture_output=True, text=True)
    if r.returncode:
        print(r.stderr); sys.exit(1)
    out[label] = json.loads(r.stdout.strip().splitlines()[-1])
    print(label, {k: round(v, 3) for k, v in out[label].items()})
sz = lambda p: sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(p) for f in fs) / 2**20
sp = os.path.join(HERE, "venv/lib/python3.11/site-packages")
out["install_MiB"] = {k: round(sz(os.path.join(sp, k)), 1) for k in
                      ("numba", "llvmlite", "rustworkx", "igraph", "scipy", "networkx", "numpy")}
out["cache_dir_MiB"] = round(sz(cache), 2)
print(out["install_MiB"], "numba cache", out["cache_dir_MiB"], "MiB")
json.dump(out, open(os.path.join(HERE, "results/compile.json"), "w"), indent=1)
