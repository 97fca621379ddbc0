# One-command setup: every target creates .venv at the repository root and installs what it needs.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: test test-fast demo bench lint models docs clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev,quadprog,devices,sim,viz,solvers,bench,net,robots,mcap,foxglove]'
	touch $(STAMP)

# The whole suite, in two lanes at once: the real-time tests one at a time, the rest on every core
# at the lowest priority (tests/run_suite.py says why).
test: $(STAMP)
	$(BIN)/python tests/run_suite.py

# The contributors' tier: everything but the real-time, browser, process and whole-run tests.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow" -n 2

demo: $(STAMP)
	$(BIN)/qpctrl demo

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_tick.py
	$(BIN)/python benchmarks/bench_selfmotion.py
	$(BIN)/python benchmarks/bench_link.py

lint: $(STAMP)
	$(BIN)/ruff check qpctrl tests benchmarks examples docs
	$(BIN)/mypy

models: $(STAMP)
	$(BIN)/python -m qpctrl.description models

# The API reference from the docstrings (pdoc), written to out/docs/ (open out/docs/index.html).
docs: $(STAMP)
	$(BIN)/python docs/api.py out/docs

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache .mypy_cache
