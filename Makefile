# The two commands a new user needs: `make run` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
NODE_STAMP := node_modules/.package-lock.json
VIEWER := var/viewer/index.html
VIEWER_SOURCES := $(wildcard api/viewer/*.html api/viewer/*.css api/viewer/*.mjs api/viewer/src/*.js)
BROWSERS := /usr/bin/chromium /usr/bin/firefox-esr /usr/bin/Xvfb
KERNELS := lom/routing/__pycache__/.kernels-stamp
OPENAPI_CLIENT := .venv-openapi-client/bin/openapi-python-client

.PHONY: run test lint bench bench-tools bench-smoke clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# the route search's numba kernels, compiled into numba's cache once (10-15 s) so that
# a server or a test loads them in half a second rather than compiling on its first search
$(KERNELS): $(STAMP) lom/routing/kernels.py
	$(BIN)/python -c 'from storage.runtime.route_graph import warm_kernels; warm_kernels()'
	touch $(KERNELS)

# openapi-python-client, which tests/e2e/test_generated_client.py generates a client with, in
# a venv of its own: it pins httpx and typer below the versions the project uses
$(OPENAPI_CLIENT): tests/e2e/openapi-client-requirements.txt
	test -x .venv-openapi-client/bin/python || $(PYTHON) -m venv .venv-openapi-client
	.venv-openapi-client/bin/python -m pip install --quiet -r $<
	touch $(OPENAPI_CLIENT)

# the Node tools the tests use (the Khronos glTF validator), pinned by package-lock.json
$(NODE_STAMP): package.json package-lock.json
	npm ci --no-audit --no-fund --loglevel=error
	touch $(NODE_STAMP)

# the web viewer, bundled with three.js (npm, pinned by package-lock.json); not committed
$(VIEWER): $(NODE_STAMP) $(VIEWER_SOURCES)
	npm run --silent build:viewer

# Debian's browsers for the viewer's tests: Chromium (driven by Playwright) and
# Firefox ESR (over WebDriver BiDi, on an Xvfb screen for its WebGL)
$(BROWSERS) &:
	[ "$$(id -u)" = 0 ] || { echo "the browser tests need: apt-get install chromium firefox-esr xvfb"; exit 1; }
	DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium firefox-esr xvfb >/dev/null \
		|| { apt-get update -q >/dev/null \
		&& DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium firefox-esr xvfb >/dev/null; }

run: $(STAMP) $(KERNELS) $(VIEWER)  ## migrate, seed the ELMA demo on an empty database, serve on LOM_HOST:LOM_PORT
	$(BIN)/lom db upgrade
	$(BIN)/lom seed elma
	$(BIN)/lom token first-admin
	$(BIN)/lom serve

test: $(STAMP) $(KERNELS) $(OPENAPI_CLIENT) $(NODE_STAMP) $(VIEWER) $(BROWSERS)  ## the whole suite, on SQLite and (when reachable, required in CI) PostgreSQL
	$(BIN)/python -m pytest $(PYTEST_ARGS)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/lint-imports --no-cache

# every script in bench/ but its helpers (_*.py): a new one is run without being listed
BENCHES := $(patsubst bench/%.py,%,$(filter-out bench/_%,$(wildcard bench/*.py)))
WRK := command -v wrk >/dev/null || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null \
	&& apt-get install -y -q wrk >/dev/null; } || echo "no wrk: the benches that need it stop"

bench: $(STAMP) $(KERNELS)  ## every bench/ script in full, each printing its ratio to a peer (wrk, locust)
	$(WRK)
	set -e; for b in $(BENCHES); do $(BIN)/python bench/$$b.py; done

bench-tools: $(STAMP) $(KERNELS)  ## what the benches need: wrk (installed if it can be), the kernels
	$(WRK)

bench-smoke: bench-tools  ## every bench/ script at tiny sizes, so none rots (CI runs them too)
	set -e; for b in $(BENCHES); do echo "== bench/$$b.py --smoke"; $(BIN)/python bench/$$b.py --smoke; done

clean:
	rm -rf $(VENV) .venv-openapi-client node_modules var .pytest_cache .mypy_cache .ruff_cache *.egg-info
