# Everything runs from a project-local virtual environment that the first target builds.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
export MUJOCO_GL ?= egl

.PHONY: setup demo demo-train test lint format bench clean browser

$(STAMP): pyproject.toml requirements.lock
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --disable-pip-version-check -r requirements.lock
	$(BIN)/pip install --quiet --disable-pip-version-check --no-deps -e .
	touch $(STAMP)

setup: $(STAMP)

# Quick start: the released CW10 continual policy (policies/cw10-ecd) on the simulated UR5e, push
# and hammer, recorded to MCAP; prints the success table and the `ecd view` command (~3 min).
demo: $(STAMP)
	$(BIN)/ecd demo --tasks push-v3,hammer-v3 --episodes 2

# Learning, shown: two tasks cloned from 10 scripted demonstrations each, success rising while the
# first task is remembered through the policy-distillation KL (~3 min on 2 cores).
demo-train: $(STAMP)
	$(BIN)/ecd train --sequence window-close-v3,faucet-close-v3 --learner bc --demos 10 \
		--method pd --memory-size 500 --steps-per-task 1500 --eval-every 500 --eval-episodes 5 \
		--eval-workers 0 --seed 0 --out runs/demo-train-$$(date +%Y%m%d-%H%M%S)

# The viewer's end-to-end test (marked `browser`) drives Debian's headless Chromium; `make test`
# installs it where it is missing (as root). Without it: .venv/bin/python -m pytest -m 'not slow and not browser'.
browser:
	@command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || \
		{ echo "installing chromium for the viewer's browser test"; \
		  apt-get update -qq && apt-get install -y -qq chromium >/dev/null; }

test: $(STAMP) browser
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: $(STAMP)
	$(BIN)/python bench/sac_throughput.py

clean:
	rm -rf $(VENV)
