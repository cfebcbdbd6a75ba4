# Every target bootstraps what it needs: a fresh machine only needs python3 (>=3.11) and make.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
EXTRAS ?= dev,viz,gym,play,tensorboard,gymnax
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

train: $(STAMP)  ## train the racing driver, the lap table measured on it, the strategist, then both together, then the stint race (driver fine-tuned on every compound, its fit, the stint strategist, its report), into runs/racing (26-80 min on 2 cores, by host)
	$(VENV)/bin/jaxrace train all --preset racing --out runs/racing --force

# make race: the stint race (compounds, fuel load, safety cars) of the committed stint pair on 5 held-out tracks;
# make race RACE=laps: the lap-table race (box or stay out: Strategy-v0's race on track), the racing joint pair
# beside the pair trained apart on track 1000, a safety car on laps 3-4
RACE ?= stints
RACE_stints = --driver experiments/pretrained/stints/driver.npz --pit experiments/pretrained/stints/pit.npz --seeds 1000-1004 \
	--gif runs/race/pit_lap.gif
RACE_laps = --driver experiments/pretrained/racing/joint/driver.npz --pit experiments/pretrained/racing/joint/pit.npz \
	--versus experiments/pretrained/racing/driver.npz,experiments/pretrained/racing/pit.npz \
	--table experiments/pretrained/racing/lap_table.json --seed 1000 --sc-rate 0.1 --gif runs/race/pit_lap.gif

race: $(STAMP)  ## race report of the committed stint pair: learned strategist vs expectimax, best rule, open-loop plans, expert; 5 tracks x 25 laps with safety cars (~1 min; RACE=laps: the lap-table race)
	@test -n "$(RACE_$(RACE))" || { echo "make race: RACE must be stints or laps, got '$(RACE)'" >&2; exit 2; }
	$(VENV)/bin/jaxrace race $(RACE_$(RACE)) --out runs/race --force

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
