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

# Main job: a short demo rollout of the scripted chef pair, printed as ASCII frames.
run: install
	$(BIN)/batlab play --layout coordination_ring --policy scripted --steps 60 --every 20

# Tests: the whole pytest suite (differential tests against overcooked==0.2.1 included).
test: install-test
	$(BIN)/python -m pytest -q
