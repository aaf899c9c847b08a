# The README's commands, one target each.
PY ?= python3
VENV ?= .venv
BIN = $(VENV)/bin

.PHONY: setup demo test test-field lint bench reports

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0

# MAVProxy (router for tests/test_mavlink_mavproxy.py) without its ~900 MB of GUI deps.
setup: $(BIN)/python
	$(BIN)/pip install -q -e '.[dev]'
	$(BIN)/pip install -q pyserial defusedxml pynmeagps
	$(BIN)/pip install -q --no-deps mavproxy
	$(BIN)/pip install -q JACK-Client  # rotorloc demo --audio jack (Debian jackd2)

demo: setup
	$(BIN)/rotorloc demo

test: setup
	$(BIN)/python -m pytest -q

test-field: setup
	$(BIN)/python -m pytest -q -m field

lint: setup
	$(BIN)/ruff check sim models companion tests benchmarks tools
	$(BIN)/ruff format --check sim models companion tests benchmarks tools

bench: setup
	$(BIN)/python benchmarks/bench_forward.py
	$(BIN)/python benchmarks/bench_companion.py

# Every report in reports/ (hours on 2 cores; `sh reports/regenerate.sh SECTION` for one).
reports: setup
	R=$(BIN)/rotorloc sh reports/regenerate.sh
