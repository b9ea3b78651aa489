# The two set-up commands of the README. Each creates .venv itself on a fresh machine with Python 3.11.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: run test install install-test

$(BIN)/activate:
	$(PYTHON) -m venv $(VENV)

install: $(BIN)/activate
	$(BIN)/python -m pip install --quiet -e .

install-test: $(BIN)/activate
	$(BIN)/python -m pip install --quiet -e '.[test]'

# Main job: the dashboard on the shipped checkpoints (http://127.0.0.1:8000, viser scene on :8080; Ctrl-C stops).
run: install
	$(BIN)/batlab serve

# Tests: the whole pytest suite (differential tests against overcooked==0.2.1 included).
test: install-test
	$(BIN)/python -m pytest -q
