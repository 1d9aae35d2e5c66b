# One-command entry points for a fresh machine: `make demo`, `make test`, `make bench`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
# What katanad needs to run (the demo), and on top of it what its tests and linters need.
STAMP     := $(VENV)/.installed
DEV_STAMP := $(VENV)/.installed-dev

.PHONY: demo reproduce test check lint style bench clean

# pip fetches one package at a time, and a fresh clone's install of the dev extra took 23-34 s
# of `make test`, waiting on the registry; uv (from PyPI, into the venv) fetches them in parallel:
# 2 s to install uv, 12 s to install the rest (5 s without compiling). The bytecode is compiled
# at install, as pip does:
# where PYTHONDONTWRITEBYTECODE is set (CI), every test's subprocess would otherwise compile
# numpy and the rest from source. Should uv not install, pip does the same job.
UV := $(BIN)/uv
define install
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	($(BIN)/python -m pip install --quiet 'uv>=0.9,<1' \
	  && $(UV) pip install --quiet --compile-bytecode --python $(BIN)/python -e '$(1)') \
	|| $(BIN)/python -m pip install --quiet -e '$(1)'
endef

$(STAMP): pyproject.toml
	$(call install,.)
	touch $(STAMP)

# One install for the package and its dev extra (a second would resolve everything again).
$(DEV_STAMP): pyproject.toml
	$(call install,.[dev])
	touch $(STAMP) $(DEV_STAMP)

demo: $(STAMP)
	$(BIN)/katanad run-campaign config/plans/demo.yaml

reproduce: $(STAMP)
	$(BIN)/python tools/reproduce_paper.py --plots out/reproduction

SOURCES := katanad drivers protocols tools tests

lint: style
	$(BIN)/mypy

style: $(DEV_STAMP)
	$(BIN)/ruff check $(SOURCES)
	$(BIN)/ruff format --check $(SOURCES)

# The JSON Schema conformance test compiles the schemas with Ajv (strict mode), from the lock file.
AJV := tests/ajv/node_modules/.installed

$(AJV): tests/ajv/package.json tests/ajv/package-lock.json
	npm ci --prefix tests/ajv --ignore-scripts --no-audit --no-fund --prefer-offline --silent
	touch $(AJV)

# The live-view test holds katanad's server against Foxglove's own protocol client
# (@foxglove/ws-protocol, with ws), from the lock file, the same way.
FOXGLOVE_WS := tests/foxglove_ws/node_modules/.installed

$(FOXGLOVE_WS): tests/foxglove_ws/package.json tests/foxglove_ws/package-lock.json
	npm ci --prefix tests/foxglove_ws --ignore-scripts --no-audit --no-fund --prefer-offline --silent
	touch $(FOXGLOVE_WS)

# Many tests run katanad as a subprocess. Where PYTHONDONTWRITEBYTECODE is
# set (as on the lab's CI machines) none of them caches its bytecode, so each would compile
# katanad from source at start-up (about a third of a second): compile it once, first. pytest
# itself runs without it: it caches the test modules it rewrites for its assertions beside them
# (tests/__pycache__), which every worker would otherwise redo at every run (5 s each).
# pytest-xdist, one worker per core and one more: every test has its own ports and directories,
# and much of a test's time waits on sockets and other processes (two workers keep the two
# cores 70 % busy). On 2 cores, 2026-12-21, one warm checkout: 2 workers 294 s, 3 workers
# 262 s. (A third worker tried before made heartbeat tests fail: that was the driver naming a
# live node lost when the machine held its process up, fixed in drivers/katana/link.py.)
WORKERS := $(shell echo $$(( $$(nproc) + 1 )))
PYTEST := env -u PYTHONDONTWRITEBYTECODE $(BIN)/python -m pytest

test: lint $(AJV) $(FOXGLOVE_WS)
	$(BIN)/python -m compileall -q katanad drivers protocols
	$(PYTEST) -q -n $(WORKERS)

# The edit-run loop: lint, types, and the tests that took under a second when last run (each
# run records every test's time in .pytest-durations.json; before any run, all of them).
check: lint $(AJV) $(FOXGLOVE_WS)
	$(PYTEST) -q -n $(WORKERS) --quick

# The benchmarks run in their own environment, with the peer libraries: pybotics 3 pins
# numpy < 2 (so pip picks roboticstoolbox-python 1.4.x, whose pgraph-python allows it), which the
# project's .venv need not follow. `make test` never touches it.
BENCH_VENV  := .venv-bench
BENCH_STAMP := $(BENCH_VENV)/.installed
BENCH_PEERS := 'roboticstoolbox-python>=1.4' 'pybotics>=3' threadpoolctl 'scipy>=1.15,<2'

$(BENCH_STAMP): pyproject.toml
	test -x $(BENCH_VENV)/bin/python || $(PYTHON) -m venv $(BENCH_VENV)
	$(BENCH_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(BENCH_VENV)/bin/python -m pip install --quiet -e . $(BENCH_PEERS)
	touch $(BENCH_STAMP)

bench: $(BENCH_STAMP)
	$(BENCH_VENV)/bin/python tools/bench.py --markdown docs/BENCHMARKS.md

clean:
	rm -rf $(VENV) build *.egg-info .mypy_cache .pytest_cache .ruff_cache tests/ajv/node_modules \
	tests/foxglove_ws/node_modules
