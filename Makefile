# Quick start: `make run` (the main job) and `make test` (the suite).
# Each creates .venv, installs the project into it (uv, else pip), and runs.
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
	@echo "installing vesselguide and its dependencies into $(VENV) (pymavlink, numpy, scipy,"
	@echo "matplotlib, pytest...) with uv, about 15 s; with pip if uv cannot be had, about a minute"
	@$(BIN)/python -m pip install --quiet --disable-pip-version-check -c constraints.txt uv \
	  >/dev/null 2>&1 && $(BIN)/uv pip install --quiet --compile-bytecode \
	  --python $(BIN)/python -c constraints.txt -e '.[dev,plot,campaign]' || \
	  $(BIN)/python -m pip install --quiet --disable-pip-version-check -c constraints.txt \
	  -e '.[dev,plot,campaign]'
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
	$(BIN)/vesselguide report out/run.csv --out-dir out/report

sim: $(STAMP)
	$(BIN)/vesselguide sim configs/paper.toml --out out/sim.csv --summary out/sim_summary.json

# The whole suite in two parts: what does not depend on the wall clock (CPU-bound) on two
# workers, then the timing-sensitive tests (marked serial in tests/conftest.py) three at a
# time, with each other only: they mostly wait on a clock (1.4-1.5 of the 2 cores busy in
# two measured runs).
# A timing-sensitive test that fails there is run again alone, once, and the suite passes
# only if it passes then (said in a line; a real defect fails both times).
# --dist loadgroup keeps the tests of one costly module fixture on one worker.
# pytest's exit 5 (no test selected) is a broken selection, not a pass: said and failed.
PYTEST   := $(BIN)/python -m pytest -q --dist loadgroup
SAY_NONE  = [ $$rc -ne 5 ] || echo "make $@: pytest selected no test (exit 5)"
NO_TESTS  = { rc=$$?; $(SAY_NONE); exit $$rc; }
ALONE     = { rc=$$?; if [ $$rc -ne 1 ]; then $(SAY_NONE); exit $$rc; fi; \
              echo "make $@: timing-sensitive failures above: each run again alone, once"; \
              $(BIN)/python -m pytest -q -m serial --last-failed \
                --last-failed-no-failures none; }

# Bytecode for the project first: where PYTHONDONTWRITEBYTECODE is set (this CI machine),
# each of the suite's ~300 child processes would otherwise compile every module it imports.
COMPILE   = $(BIN)/python -m compileall -q -j 2 controller sim bridge benchmarks tests >/dev/null

test: $(STAMP)
	$(COMPILE)
	$(PYTEST) -n 2 -m 'not serial' --durations=10 || $(NO_TESTS)
	$(PYTEST) -n 3 -m serial --durations=10 || $(ALONE)

# Skips the tests marked slow (realtime runs, long simulations): under a minute.
test-fast: $(STAMP)
	$(COMPILE)
	$(PYTEST) -n 2 -m 'not slow and not serial' || $(NO_TESTS)
	$(PYTEST) -n 2 -m 'serial and not slow' || $(NO_TESTS)

bench: $(STAMP)
	$(BIN)/vesselguide bench

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) out .pytest_cache

