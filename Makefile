# callibench developer tasks. `make setup` is idempotent.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
DEMO := demo-data

.PHONY: setup demo test test-fast clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

setup: $(BIN)/python
	$(BIN)/pip install --quiet -c constraints.txt -e ".[all,dev]"

# The main job on built-in data: fetch the character data, build the small built-in
# CalliTraj-synth configuration (cached), evaluate the built-in methods into runs/ and
# print that run's leaderboard.
demo: setup
	CB=$(BIN)/callibench PY=$(BIN)/python bash scripts/quickstart.sh

test: setup
	$(BIN)/python -m pytest -n 2 -q

test-fast:
	$(BIN)/python -m pytest -q -x

clean:
	rm -rf $(DEMO) runs/quickstart build dist *.egg-info
