# The two entry points of the README. Everything installs into .venv from PyPI.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

$(BIN)/.installed: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ".[test]"
	touch $@

.PHONY: run test test-fast test-slow test-all install
install: $(BIN)/.installed

# A short evolution of the default walker (CPU if there is no GPU): ~2 minutes on 2 cores.
run: $(BIN)/.installed
	$(BIN)/mjx-biped evolve configs/quick.toml --out runs/quick-$$(date +%Y%m%d-%H%M%S)

# One worker per core (at most 4); a test file stays on one worker, so its module fixtures build once.
PYTEST := $(BIN)/python -m pytest -q -n auto --maxprocesses 4 --dist loadfile
# The inner loop: every test but those marked slow (end-to-end runs of several programs, the slow physics
# options' compiles, trajectories of seconds); <= 15 min on 2 cores with a cold compile cache.
test: $(BIN)/.installed
	$(PYTEST) -m "not slow"
# Each module's basic path, <= 3 min.
test-fast: $(BIN)/.installed
	$(PYTEST) -m fast
# The tests marked slow alone.
test-slow: $(BIN)/.installed
	$(PYTEST) -m slow
# Everything in one run, as CI runs it (.ci/run).
test-all: $(BIN)/.installed
	$(PYTEST)
