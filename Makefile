# Robot Learning and Control: the two commands are `make lab` and `make test`.
#
# Both create .venv if it is missing and install the course into it. torch is
# pinned here (not in pyproject.toml, which accepts a range because Colab ships
# its own torch): an unpinned torch would pull a multi-GB CUDA build.

PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
TORCH  := torch==2.13.0
PYTEST_NOTEBOOKS := --nbval-lax --nbval-current-env --nbval-cell-timeout=600 -p no:cacheprovider

.PHONY: lab test test-notebooks-full install install-dev install-bench lint build bench bench-panda bench-ppo bench-marl clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# stamps: reinstall when pyproject.toml changes
$(VENV)/.installed: $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet $(TORCH) -e .
	touch $@

$(VENV)/.installed-dev: $(VENV)/.installed
	$(BIN)/python -m pip install --quiet $(TORCH) -e '.[dev]'
	touch $@

install: $(VENV)/.installed
install-dev: $(VENV)/.installed-dev

## make lab: set up and open JupyterLab on the course
lab: install
	$(BIN)/rlcourse lab

## make test: set up with the dev extra and run the whole suite (unit tests, every
## notebook in fast mode under nbval, the exercise build, lint)
test: install-dev
	COURSE_FAST=1 MPLBACKEND=Agg $(BIN)/python -m pytest -n 2 --dist loadscope \
		$(PYTEST_NOTEBOOKS) tests notebooks solutions exercises

## every notebook in full mode (the real budgets), HTML into build/html
test-notebooks-full: install
	COURSE_FAST=0 MPLBACKEND=Agg $(BIN)/rlcourse run --out build/html \
		notebooks/*.ipynb solutions/*.ipynb exercises/*.ipynb

lint: install-dev
	$(BIN)/ruff check .

build: install
	$(BIN)/rlcourse build

## benchmarks (not part of `make test`); they need the bench extra for the reference systems
install-bench: $(VENV)/.installed
	$(BIN)/python -m pip install --quiet $(TORCH) -e '.[bench]'

bench: install-bench  ## the quick ones (minutes); bench-panda and bench-ppo take longer
	$(BIN)/python benchmarks/tabular.py
	$(BIN)/python benchmarks/gae.py
	$(BIN)/python benchmarks/grade.py
	$(BIN)/python benchmarks/speed_panda_env.py
	$(BIN)/python benchmarks/distributed_td.py --steps 5000

bench-panda: install-bench
	$(BIN)/python benchmarks/panda_reach.py --seeds 0 1 2 --paper

bench-ppo: install-bench  ## about an hour on two cores
	$(BIN)/python benchmarks/ppo_walker.py

bench-marl: install  ## lectures 05 and 06: about 25 minutes on two cores
	$(BIN)/python benchmarks/marl.py
	$(BIN)/python benchmarks/mappo.py
	$(BIN)/python benchmarks/pursuit_evasion.py --episodes 350

clean:
	rm -rf $(VENV) build .pytest_cache .ruff_cache
