# Everything a fresh machine needs: `make train` and `make test` create .venv/ and install first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
export MUJOCO_GL ?= egl

.PHONY: install train test test-slow lint format bench study

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# torch first, pinned: this version's CPU wheel is on disk here; a bare `torch` requirement would pull a CUDA build.
$(STAMP): setup.cfg pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e ".[tests,study,fleet]"
	touch $(STAMP)

install: $(STAMP)

train: install
	$(BIN)/python train.py --algo recap --env RecapReach-v0 -f logs -P --seed 0
	$(BIN)/python evaluate.py -f logs --algo recap --env RecapReach-v0

# the suite without its end-to-end set (a few minutes); test-slow runs that set (the study pipeline, an Optuna search,
# SACfD through train.py). CI runs both. The suite runs in TEST_WORKERS pytest-xdist processes (one per core here); the
# Ray tests share one of them (--dist loadgroup), since a second local cluster may join the first.
TEST_WORKERS ?= 2
test: install
	$(BIN)/python -m pytest tests -q -m "not slow" -n $(TEST_WORKERS) --dist loadgroup

test-slow: install
	$(BIN)/python -m pytest tests -q -m slow

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: install
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

bench: install
	$(BIN)/python benchmarks/bench_env.py

# The study (docs/results.md and its plots): about an hour on 2 cores; resumable, finished runs are kept in logs/study.
study: install
	$(BIN)/python -m study.run
