# Fresh-machine entry points. Everything a new machine needs is installed from here.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
SECONDS ?= 0
CONFIG ?= config/sim.toml
SCENARIO ?= sim/scenarios/paper-static.toml
DATASET ?=
SPEED ?= 1

.PHONY: run test test-slow bench venv clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

# The main job: simulated tripod on virtual serial ports plus the daemon, printing heading.
# `make run DATASET=septentrio-1m [SPEED=10]`: a real receiver pair's recording (datasets/NAME.toml)
# on the ports instead, the daemon on the configuration the simulator writes for it.
run: $(STAMP)
ifneq ($(DATASET),)
	$(BIN)/compass demo --dataset datasets/$(DATASET).toml --speed $(SPEED) --seconds $(SECONDS)
else
	$(BIN)/compass demo --config $(CONFIG) --scenario $(SCENARIO) --seconds $(SECONDS)
endif

# The whole default suite (slow fuzz/soak/Monte Carlo runs are excluded; see test-slow).
test: $(STAMP)
	$(BIN)/python -m pytest -q

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

bench: $(STAMP)
	$(BIN)/compass bench

clean:
	rm -rf $(VENV) build *.egg-info
