# Everything a fresh machine needs: `make train` and `make test` create .venv/ and install first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
MUJOCO_VERSION := 4.1.0
METAWORLD_VERSION := 3.1.2
export MUJOCO_GL ?= egl

.PHONY: install train test test-slow docs lint format bench study

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# torch first, pinned: this version's CPU wheel is on disk here; a bare `torch` requirement would pull a CUDA build.
# mujoco pinned to the version the study's records were made with (bit-identical seeded runs). Meta-World without its
# dependencies: its mujoco==3.3.0 pin is stale (it runs on mujoco 4.x); the `metaworld` extra lists what it needs.
$(STAMP): setup.cfg pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e ".[tests,study,fleet,metaworld,docs,datasets]" mujoco==$(MUJOCO_VERSION)
	$(BIN)/pip install --quiet --no-deps metaworld==$(METAWORLD_VERSION)
	touch $(STAMP)

install: $(STAMP)

# make train: RecapReach-v0; make train TASK=pick-place-v3: the Meta-World task RecapMW-pick-place-v3
TASK ?=
ENV_ID := $(if $(TASK),RecapMW-$(TASK),RecapReach-v0)
train: install
	$(BIN)/python train.py --algo recap --env $(ENV_ID) -f logs -P --seed 0
	$(BIN)/python evaluate.py -f logs --algo recap --env $(ENV_ID)

# the suite without its end-to-end set (a few minutes); test-slow runs that set (learning checks, train.py runs, the
# study pipeline, an Optuna search, Ray's fault tests). CI runs both. Each runs in TEST_WORKERS pytest-xdist processes
# (one per core here); the Ray tests share one of them (--dist loadgroup), since a second local cluster may join the first.
TEST_WORKERS ?= 2
test: install
	$(BIN)/python -m pytest tests -q -m "not slow" -n $(TEST_WORKERS) --dist loadgroup

test-slow: install
	$(BIN)/python -m pytest tests -q -m slow -n $(TEST_WORKERS) --dist loadgroup

# the documentation site (mkdocs.yml) into site/: every warning is an error
docs: install
	$(BIN)/mkdocs build --strict --quiet

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: install
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

bench: install
	$(BIN)/python -m benchmarks.bench_env

# The study (docs/results.md and its plots): about an hour on 2 cores; resumable, finished runs are kept in logs/study.
study: install
	$(BIN)/python -m study.run
