#!/bin/bash
# Runs all timing benchmarks sequentially (one process per method/size).
cd "$(dirname "$0")"; export NUMBA_CACHE_DIR="$PWD/numba_cache"
for m in numba nx scipy_full scipy_limit_oracle scipy_limit_doubling rx rx_len igraph; do venv/bin/python bench_time.py 1e5 $m; done
venv/bin/python bench_time.py 1e6 numba 200
venv/bin/python bench_time.py 1e6 nx 20
venv/bin/python bench_time.py 1e6 scipy_full 20
venv/bin/python bench_time.py 1e6 scipy_limit_oracle 20
venv/bin/python bench_time.py 1e6 scipy_limit_doubling 20
venv/bin/python bench_time.py 1e6 rx 200
venv/bin/python bench_time.py 1e6 rx_len 200
venv/bin/python bench_time.py 1e6 igraph 50
