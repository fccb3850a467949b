#!/bin/bash
# Second batch (after run_time.sh): compile costs, numba/ALT timings, memory, constraints, Yen, updates.
cd "$(dirname "$0")"; export NUMBA_CACHE_DIR="$PWD/numba_cache"; P=venv/bin/python
$P bench_compile.py
for s in 1e4 1e5 1e6; do $P bench_time.py $s numba; $P bench_time.py $s numba_alt16; done
$P bench_time.py 1e5 numba_alt8_64
for m in numba_csr numba_alt scipy rx igraph nx; do $P bench_mem.py $m 1e6; done
$P bench_constraints.py 1e5 200 30
$P bench_constraints.py 1e6 200 5
$P bench_yen.py 1e5 50 3
$P bench_update.py 1e5 200
$P bench_update.py 1e6 20
echo DONE
