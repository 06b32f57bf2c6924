# Quick start: `make run` (the main job) and `make test` (the suite).
# Each creates .venv, installs the project into it, and runs.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: run test test-fast sim lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[dev,plot,campaign]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/vesselguide sitl configs/paper.toml --log out/run.tlog --out out/run.csv --summary out/summary.json

sim: $(STAMP)
	$(BIN)/vesselguide sim configs/paper.toml --out out/sim.csv --summary out/sim_summary.json

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m 'not slow'

bench: $(STAMP)
	$(BIN)/vesselguide bench

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) out .pytest_cache
