# sepengine: `make serve` runs the service on an embedded SQLite; `make test` runs every test.
# Each target installs what it needs: `serve` (and `warm-up`, `openapi`) the runtime only - the
# `service` extra -, `test` and `lint` add the `test` extra (pytest, Playwright, ruff, mypy, ...).
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
RUNTIME = $(VENV)/.installed-service
DEV     = $(VENV)/.installed-test

.PHONY: install install-test serve warm-up test test-fast lint openapi bench clean

$(RUNTIME): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[service]'
	touch $(RUNTIME)

$(DEV): $(RUNTIME)
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(DEV)

install: $(RUNTIME)

install-test: $(DEV)

serve: $(RUNTIME)
	$(VENV)/bin/sepengine serve

# Compile the engine's kernels into numba's cache now (the workers of `serve` do it otherwise).
warm-up: $(RUNTIME)
	$(VENV)/bin/sepengine warm-up

lint: $(DEV)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(VENV)/bin/lint-imports

# --durations: every run's log lists its 30 slowest test phases (setup included), so a test that
# grows past its share of the 20-minute budget shows up in CI (docs/architecture.md, "Tests").
test: $(DEV)
	$(VENV)/bin/lint-imports
	$(PY) -m pytest -q --durations=30 $(PYTEST_ARGS)

test-fast: $(DEV)
	$(PY) -m pytest -q -m "not slow" $(PYTEST_ARGS)

openapi: $(RUNTIME)
	$(PY) -m app.openapi_export openapi/openapi.json

bench: $(RUNTIME)
	$(PY) bench/engine.py
	$(PY) bench/statistics.py

clean:
	rm -rf $(VENV) var .pytest_cache
