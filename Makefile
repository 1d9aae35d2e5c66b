# One-command entry points for a fresh machine: `make demo`, `make test`, `make bench`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo reproduce test lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/katanad run-campaign config/plans/demo.yaml

reproduce: $(STAMP)
	$(BIN)/python tools/reproduce_paper.py --plots out/reproduction

lint: $(STAMP)
	$(BIN)/ruff check katanad drivers protocols tools tests
	$(BIN)/ruff format --check katanad drivers protocols tools tests
	$(BIN)/mypy

test: lint
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python tools/bench.py

clean:
	rm -rf $(VENV) build *.egg-info .mypy_cache .pytest_cache .ruff_cache
