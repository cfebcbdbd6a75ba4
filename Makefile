# Every target bootstraps what it needs: a fresh machine only needs python3 (>=3.10) and make.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
EXTRAS ?= dev,viz,gym,play,tensorboard
# Compiled XLA programs persist across runs (tests, benches, training).
export JAX_COMPILATION_CACHE_DIR ?= $(HOME)/.cache/jaxrace/jax

comma := ,
STAMP := $(VENV)/.installed-$(subst $(comma),-,$(EXTRAS))

.PHONY: help install train race test test-all lint bench clean

help:  ## list targets
	@grep -E '^[a-z-]+:.*##' $(MAKEFILE_LIST) | sed 's/:.*##/\t/'

$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q "pip==26.3"

$(VENV)/.installed-%: $(VENV)/bin/python pyproject.toml requirements/constraints.txt
	$(PY) -m pip install -q -c requirements/constraints.txt -e ".[$(EXTRAS)]"
	touch $@

install: $(STAMP)  ## create .venv with the pinned dependency set

train: $(STAMP)  ## train the racing driver, the lap table measured on it, the strategist, then both together, into runs/racing (~25 min)
	$(VENV)/bin/jaxrace train all --preset racing --out runs/racing --force

race: $(STAMP)  ## the 10-lap race report of the committed racing joint pair (and the pair trained apart) against baselines, a safety car on laps 3-4 (~1 min)
	$(VENV)/bin/jaxrace race --driver experiments/pretrained/racing/joint/driver.npz --pit experiments/pretrained/racing/joint/pit.npz \
		--versus experiments/pretrained/racing/driver.npz,experiments/pretrained/racing/pit.npz \
		--table experiments/pretrained/racing/lap_table.json --seed 1000 --sc-rate 0.1 --out runs/race \
		--gif runs/race/pit_lap.gif --force

test: $(STAMP)  ## run the default test suite (fast, small configs)
	$(PY) -m pytest -n 2 --dist loadfile

test-all: $(STAMP)  ## also run the slow learning checks and the multi-process ones
	$(PY) -m pytest -n 2 --dist loadfile -m "slow or not slow"

lint: $(STAMP)  ## ruff
	$(VENV)/bin/ruff check jaxrace tests experiments

bench: $(STAMP)  ## environment throughput table
	$(VENV)/bin/jaxrace bench env

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
