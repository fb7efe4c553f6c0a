# callibench developer tasks. `make setup` is idempotent.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
DEMO := demo-data

.PHONY: setup demo test test-fast clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

# The one notice left ("Editable installation": setuptools maps baselines/ under callibench with a
# meta-path finder) is informational; it is silenced so a clean set-up prints nothing.
setup: $(BIN)/python
	PYTHONWARNINGS="ignore:Editable installation" $(BIN)/pip install --quiet -c constraints.txt -e ".[all,dev]"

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
