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

demo: setup
	$(BIN)/callibench demo --out $(DEMO)

test: setup
	$(BIN)/python -m pytest -n 2 -q

test-fast:
	$(BIN)/python -m pytest -q -x

clean:
	rm -rf $(DEMO) build dist *.egg-info
