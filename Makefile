# Quick start: `make demo` (about 2 min of run time), `make test`, `make docs`. Each creates .venv when missing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TESTSTAMP := $(VENV)/.installed-test
DOCSTAMP := $(VENV)/.installed-docs

.PHONY: demo reproduce test test-slow docs bench bench-peers clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/pip install -q -e .
	touch $@

$(TESTSTAMP): $(STAMP)
	$(BIN)/pip install -q -e '.[test,anim]'
	touch $@

$(DOCSTAMP): $(STAMP)
	$(BIN)/pip install -q -e '.[docs]'
	touch $@

# the headline results in about 2 minutes; prints a summary and the path of results/demo/index.md
demo: $(STAMP)
	$(BIN)/sioc demo --out results/demo --overwrite --quiet

# every table and figure of the paper (about an hour on 2 cores)
reproduce: $(TESTSTAMP)
	$(BIN)/sioc reproduce all --out results --overwrite

# the documentation site into site/, warnings are errors
docs: $(DOCSTAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --quiet

test: $(TESTSTAMP)
	$(BIN)/python -m pytest -q -n 2 --durations=25

test-slow: $(TESTSTAMP)
	$(BIN)/python -m pytest -q -n 2 -m slow

bench: $(TESTSTAMP)
	$(BIN)/python benchmarks/bench_step.py
	$(BIN)/python benchmarks/bench_delta.py

# the acados peer lives in its own venv (its slim CasADi conflicts with the regular casadi)
bench-peers: $(TESTSTAMP)
	bash scripts/setup_peers.sh
	PYTHONPATH=src .venv-peers/bin/python benchmarks/bench_peers.py
	$(BIN)/python benchmarks/bench_controllers.py

clean:
	rm -rf $(VENV) results .sioc_cache site
