# The two set-up commands of the README. Each creates .venv itself on a fresh machine with Python 3.11.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: run test test-fast docs install install-test

$(BIN)/activate:
	$(PYTHON) -m venv $(VENV)

install: $(BIN)/activate
	$(BIN)/python -m pip install --quiet -e .

install-test: $(VENV)/.installed-test

# Reinstalled only when pyproject.toml changes, so the test targets start at once.
$(VENV)/.installed-test: pyproject.toml | $(BIN)/activate
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

# Main job: the dashboard on the shipped checkpoints (http://127.0.0.1:8000, viser scene on :8080; Ctrl-C stops).
run: install
	$(BIN)/batlab serve

# Tests: the whole pytest suite (differential tests against overcooked==0.2.1 included), in two pytest-xdist
# workers of one torch thread each: 932 s instead of 1035 s for the 760 tests on this 2-core machine (2026-12-17).
test: install-test
	$(BIN)/python -m pytest -q -n 2 --durations=25

# The fast loop after each edit (640 tests in 134 s here after issue 25, 2026-12-17): every package's tests but those marked slow; CI runs them all.
test-fast: install-test
	$(BIN)/python -m pytest -q -m "not slow"

# The documentation site, built as the test suite builds it (warnings are errors).
docs: install-test
	$(BIN)/mkdocs build --strict
