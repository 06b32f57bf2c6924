# Quick start: `make run` (the main job) and `make test` (the suite).
# Each creates .venv, installs the project into it, and runs.
# Needs from the system: Python >= 3.11 with its venv module (Debian/Ubuntu: python3-venv)
# and make. Afterwards the CLI is .venv/bin/vesselguide (or `source .venv/bin/activate`).
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: run report test test-fast sim lint bench clean

$(STAMP): pyproject.toml constraints.txt
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null || { \
	  echo "vesselguide needs Python >= 3.11 as '$(PYTHON)' (or: make PYTHON=python3.11 ...)"; \
	  exit 1; }
	@echo "creating $(VENV) ($$($(PYTHON) --version))"
	@$(PYTHON) -m venv $(VENV) || { rm -rf $(VENV); \
	  echo "'$(PYTHON) -m venv' failed: on Debian/Ubuntu install python3-venv"; exit 1; }
	@echo "installing vesselguide and its dependencies into $(VENV) with pip"
	@echo "(pymavlink, numpy, scipy, matplotlib, pytest...): about a minute on a first run"
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[dev,plot,campaign]'
	@touch $(STAMP)
	@echo "installed: the CLI is $(BIN)/vesselguide (or 'source $(BIN)/activate', then vesselguide)"

# The paper's scenario as SITL: 600 s of simulated time, about 10 s of wall time in lockstep.
run: $(STAMP)
	$(BIN)/vesselguide sitl configs/paper.toml --log out/run.tlog --out out/run.csv \
	  --summary out/summary.json --report out/report
	@echo "figures: out/report/*.png, with the page out/report/report.md"
	@echo "more: $(BIN)/vesselguide --help (or 'source $(BIN)/activate', then vesselguide)"

# The figures again from out/run.csv; the config is taken from out/summary.json.
report: $(STAMP)
	$(BIN)/vesselguide report out/run.csv --out out/report

sim: $(STAMP)
	$(BIN)/vesselguide sim configs/paper.toml --out out/sim.csv --summary out/sim_summary.json

# The whole suite: what does not depend on the wall clock on two workers, then the
# timing-sensitive tests (marked serial in tests/conftest.py) one at a time.
test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 -m 'not serial' --durations=10
	$(BIN)/python -m pytest -q -m serial --durations=10

# Skips the tests marked slow (realtime runs, long simulations): under a minute.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 -m 'not slow and not serial'
	$(BIN)/python -m pytest -q -m 'serial and not slow'

bench: $(STAMP)
	$(BIN)/vesselguide bench

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) out .pytest_cache
