# Two commands on a fresh machine: `make demo` (the graph on the simulated rig, with results)
# and `make test` (every test). Both build the project venv first.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
PKGS := hoist_msgs_py hoist_plant hoist_observers hoist_control hoist_bags hoist_experiments
# Each demo run lands in its own directory: recorded bags are never overwritten.
OUT ?= bags/demo/$(shell date +%Y%m%d-%H%M%S)

.PHONY: venv demo offline test lint bench colcon clean

venv: $(VENV)/.installed

$(VENV)/.installed: requirements.txt requirements-rig.txt $(foreach p,$(PKGS),$(p)/setup.py)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.txt
	$(BIN)/python -m pip install --quiet $(foreach p,$(PKGS),-e ./$(p))
	touch $@

demo: venv
	$(BIN)/hoist-experiment --mode graph --controllers all --out $(OUT)

offline: venv
	$(BIN)/hoist-experiment --mode offline --controllers all --out bags/offline

test: venv
	$(BIN)/python -m pytest

lint: venv
	$(BIN)/python -m flake8 $(PKGS) tests bench

bench: venv
	for b in bench/*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf build install log .pytest_cache
