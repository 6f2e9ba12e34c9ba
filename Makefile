# Two-command set-up (see README):
#   make eval   - the main job: compare the policies on the shipped default datasets
#   make eval-new-goal - the policies moved to the goals the goal envs draw
#   make test   - install everything into .venv and run the test suite
#   make docs   - the API reference (docs/), its examples run as doctests
# Each creates .venv on first use. torch is installed first at 2.13.0 (a CPU build that this
# project's requirement range accepts), so pip does not pull a multi-GB CUDA build.

PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
TORCH_SPEC ?= torch==2.13.0
# The eval script's outputs, and the RoboTasks9 folder of `make eval-robotasks9`.
RESULTS ?= results
# Units run side by side by `make eval`: WORKERS processes here, or on the Ray cluster at
# RAY_ADDRESS (e.g. `make eval RAY_ADDRESS=auto`).
WORKERS ?= 2
RAY_ADDRESS ?=
PARALLEL := --workers $(WORKERS) $(if $(RAY_ADDRESS),--ray-address $(RAY_ADDRESS))
# Extra se3ds-eval flags, e.g. `make eval EVAL_FLAGS=--overwrite` (the output folder holds a run)
# or EVAL_FLAGS=--resume.
EVAL_FLAGS ?=
ROBOTASKS9 ?= ../shared/data/robotasks9

.PHONY: install test docs lint eval eval-new-goal eval-robotasks9 bench clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip
	$(PY) -m pip install "$(TORCH_SPEC)"
	$(PY) -m pip install -e ".[dev,docs]"
	touch $@

install: $(VENV)/.installed

test: install
	$(PY) -m pytest

# The API reference (docs/): HTML in docs/_build/html, then the docstrings' examples run as
# doctests. A warning or a failing example fails the target; -E rereads every source, so that
# warnings of unchanged files are not hidden by the previous build.
SPHINX := $(PY) -m sphinx -E -W --keep-going
docs: install
	$(SPHINX) -b html docs docs/_build/html
	$(SPHINX) -b doctest docs docs/_build/doctest

# The main job: SE(3) LPV-DS (the paper's model), CLFSE3DS (follows non-monotone demos) and NODE on
# the four shipped sim datasets, the paper's three scenarios offline and in sim, and new-goal in
# sim (BookShelving and PlateMoving run as their goal ids: the paper's scenarios at the plain
# goal), MAIN_SEEDS seeds (95 % intervals); NODE gets 500 training iterations per task.
# BENCHMARKS.md records its wall time.
MAIN_ENVS := --env se3ds_gym/BoxOpening-v0 --env se3ds_gym/Pouring-v0 \
	--env se3ds_gym/BookShelvingGoal-v0 --env se3ds_gym/PlateMovingGoal-v0
MAIN_SEEDS ?= 0,1,2
eval: install
	$(VENV)/bin/se3ds-eval $(MAIN_ENVS) --policies se3-lpvds,clf-se3ds,node \
		--scenarios initial,unmodeled,perturbed,new-goal --seeds $(MAIN_SEEDS) \
		--param node.n_iter=500 --out $(RESULTS)/main $(PARALLEL) $(EVAL_FLAGS)

# Moving a fitted policy to new goals: the goal ids with place goals, four seeds, in simulation
# (each policy moved with with_attractor, beside it not moved; NODE cannot take a goal).
eval-new-goal: install
	$(VENV)/bin/se3ds-eval --env se3ds_gym/BookShelvingGoal-v0 --env se3ds_gym/PlateMovingGoal-v0 \
		--policies se3-lpvds,clf-se3ds,node --param node.n_iter=500 --scenarios new-goal \
		--modes sim --seeds 0,1,2,3 --out $(RESULTS)/new-goal $(PARALLEL) $(EVAL_FLAGS)

# The paper's comparison on every RoboTasks9 task found in $(ROBOTASKS9), offline.
eval-robotasks9: install
	$(VENV)/bin/se3ds-eval --robotasks9 $(ROBOTASKS9) --policies se3-lpvds,clf-se3ds,decoupled-se3ds,node \
		--cost-sizes 300,1000,3000,9000 --out $(RESULTS)/robotasks9 $(PARALLEL) $(EVAL_FLAGS)

lint: install
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

clean:
	rm -rf $(VENV) build *.egg-info
