# Everything runs from a project-local virtual environment that the first target builds.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
export MUJOCO_GL ?= egl

.PHONY: setup demo test lint format bench clean browser

$(STAMP): pyproject.toml requirements.lock
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --disable-pip-version-check -r requirements.lock
	$(BIN)/pip install --quiet --disable-pip-version-check --no-deps -e .
	touch $(STAMP)

setup: $(STAMP)

# Quick start: a short 3-task continual run (a few minutes on 2 cores) that prints its results.
demo: $(STAMP)
	$(BIN)/ecd train --sequence window-close-v3,faucet-close-v3,handle-press-side-v3 \
		--method finetune --steps-per-task 4000 --start-steps 1000 --update-after 1000 \
		--eval-every 2000 --eval-episodes 5 --checkpoint-every 2000 --seed 0 \
		--out runs/demo-$$(date +%Y%m%d-%H%M%S)

# The viewer's end-to-end test drives Debian's headless Chromium; install it where it is missing.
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
