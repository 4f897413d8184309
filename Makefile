# One command each: `make test`, `make train`, `make bench`.  Each sets up
# .venv first (once; a stamp file records it) so it works on a fresh clone.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# An MJX step loop under XLA's CPU runtime was seen to deadlock on 2-core
# machines with the concurrency-optimized scheduler; it is harmless elsewhere.
export XLA_FLAGS ?= --xla_cpu_enable_concurrency_optimized_scheduler=false
export PYTHONUNBUFFERED := 1

CONFIG ?= cpu
# Extra flags for train.train, e.g. make train ARGS="--seed 1 --run-dir runs/S1"
ARGS   ?=
BATCH  ?= 64
STEPS  ?= 50
BACKENDS ?= mujoco mjx
# The nominal world and the randomized one (pushes, noise, drawn models) side by side.
SCENARIOS ?= straight straight-robust
BENCH_ARGS ?=

.PHONY: help setup test test-fast test-warp lint format train bench results clean

help:
	@echo "make train [CONFIG=quick|gpu|curve|terrain|joystick|robust|anyteam] [ARGS=...]"
	@echo "                    the recipe from scratch (~1 h on 2 cores) into runs/recipe-straight,"
	@echo "                    then its own evaluation; CONFIG picks train/configs/<name>.toml"
	@echo "make test           every test (~8 min on 2 cores); make test-fast: not the slow ones"
	@echo "make results        every headline of RESULTS.md evaluated again and checked (~20 min)"
	@echo "make bench          throughput of both physics backends (PERF.md)"
	@echo "make setup          only the virtual environment (.venv) with the pinned dependencies"
	@echo "make lint | format  ruff; make clean: remove .venv and caches"

setup: $(STAMP)

$(STAMP): pyproject.toml requirements.lock
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --no-compile --upgrade pip
	# --no-compile: Python compiles what it imports on first use, not every file
	# of every package at install (a fresh .venv: 45 s instead of 75 s).
	$(PY) -m pip install -q --no-compile -c requirements.lock -e '.[dev]'
	touch $(STAMP)

# Two workers (one per core of a 2-core machine; compiling is single-threaded),
# tests grouped so each expensive fixture is built once (tests/conftest.py).
TEST_WORKERS ?= 2
PYTEST_ARGS ?=
PYTEST := $(PY) -m pytest -x -q -n $(TEST_WORKERS) --dist loadgroup $(PYTEST_ARGS)

test: setup
	$(PYTEST) tests

# The edit loop: everything but the tests marked slow (MJX compiles, training runs).
test-fast: setup
	$(PYTEST) -m "not slow" tests

# The mjx-warp backend's tests (skipped by `make test`, which has no Warp): its
# own virtual environment, the project with the warp extra (Warp's CPU path).
WARP_VENV := .venv-warp
test-warp:
	test -x $(WARP_VENV)/bin/python || $(PYTHON) -m venv $(WARP_VENV)
	$(WARP_VENV)/bin/python -m pip install -q --no-compile -c requirements.lock -e '.[dev,warp]'
	$(WARP_VENV)/bin/python -m pytest -q tests/test_physics.py -k warp

lint: setup
	$(VENV)/bin/ruff check quadteam train tests
	$(VENV)/bin/ruff format --check quadteam train tests

format: setup
	$(VENV)/bin/ruff format quadteam train tests
	$(VENV)/bin/ruff check --fix quadteam train tests

train: setup
	$(PY) -m train.train --config $(CONFIG) $(ARGS)

bench: setup
	$(PY) -m quadteam.benchmark --scenario $(SCENARIOS) --backend $(BACKENDS) --batch $(BATCH) --steps $(STEPS) $(BENCH_ARGS) --out bench/results/bench.local.json

# Every headline evaluation of RESULTS.md made again, checked against the
# committed numbers, and its figures redrawn (about 20 min on 2 cores).
results: setup
	$(PY) -m train.results $(ARGS)

clean:
	rm -rf $(VENV) $(WARP_VENV) .pytest_cache
