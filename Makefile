# The two commands of the README:  `make repro` (set up + run the pipeline)  and  `make test`.
SHELL := /bin/bash
export PATH := $(CURDIR)/.venv/bin:$(PATH)

.PHONY: setup repro test test-fast params check-params lint format

setup:                ## create/refresh .venv from uv.lock (idempotent)
	@bash tools/setup.sh

repro: setup          ## run the whole DVC pipeline on the embedded synthetic default
	dvc repro

# The suite runs on every core (pytest-xdist): one worker per usable core, each test file on one
# worker, so that a file's module fixtures (the tiny `dvc repro`) are built once. `-n 0` runs it in
# one process (e.g. `python -m pytest -n 0 tests/test_x.py`). "Usable" as the stages count them
# (the CPU affinity, as `jobs: 0` does); xdist's own `auto` counts the host's physical cores.
PYTEST_XDIST_AUTO_NUM_WORKERS ?= $(shell python3 -c 'import os; print(len(os.sched_getaffinity(0)))' 2>/dev/null || echo 1)
export PYTEST_XDIST_AUTO_NUM_WORKERS
PYTEST := python -m pytest -n auto --dist loadfile

test: setup           ## run the whole test suite (real-fixture tests need TERRAINRISK_REAL_FIXTURES)
	$(PYTEST)

test-fast: setup      ## skip the slow end-to-end and remote tests
	$(PYTEST) -m "not slow"

params:               ## regenerate params.yaml from conf/ (as `dvc exp run` does)
	python tools/compose_params.py $(if $(FORCE),--force)

check-params:
	python tools/compose_params.py --check

lint:
	ruff check . && ruff format --check .

format:
	ruff check --fix . && ruff format .
