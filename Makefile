# The two commands a new user needs: `make run` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
NODE_STAMP := node_modules/.package-lock.json
VIEWER := var/viewer/index.html
VIEWER_SOURCES := $(wildcard api/viewer/*.html api/viewer/*.css api/viewer/*.mjs api/viewer/src/*.js)
BROWSERS := /usr/bin/chromium /usr/bin/firefox-esr /usr/bin/Xvfb

.PHONY: run test lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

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

run: $(STAMP) $(VIEWER)  ## migrate, seed the ELMA demo on an empty database, serve on LOM_HOST:LOM_PORT
	$(BIN)/lom db upgrade
	$(BIN)/lom seed elma
	$(BIN)/lom token first-admin
	$(BIN)/lom serve

test: $(STAMP) $(NODE_STAMP) $(VIEWER) $(BROWSERS)  ## the whole suite, on SQLite and (when reachable, required in CI) PostgreSQL
	$(BIN)/python -m pytest $(PYTEST_ARGS)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

bench: $(STAMP)  ## bench/import.py, lom_read.py, transfer.py, mesh.py, sim.py, live.py, routes.py, load.py (wrk, locust)
	command -v wrk >/dev/null || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null \
		&& apt-get install -y -q wrk >/dev/null; } || echo "no wrk: lom_read uses its asyncio client"
	$(BIN)/python bench/import.py
	$(BIN)/python bench/lom_read.py
	$(BIN)/python bench/transfer.py
	$(BIN)/python bench/mesh.py
	$(BIN)/python bench/sim.py
	$(BIN)/python bench/live.py
	$(BIN)/python bench/routes.py
	$(BIN)/python bench/load.py

clean:
	rm -rf $(VENV) node_modules var .pytest_cache .mypy_cache .ruff_cache *.egg-info
