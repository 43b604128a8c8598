# Quick start: `make demo` then `make test`. Both create .venv when missing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TESTSTAMP := $(VENV)/.installed-test

.PHONY: demo test test-slow bench bench-peers clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/pip install -q -e .
	touch $@

$(TESTSTAMP): $(STAMP)
	$(BIN)/pip install -q -e '.[test,anim]'
	touch $@

demo: $(STAMP)
	$(BIN)/sioc demo --out results/demo --overwrite

test: $(TESTSTAMP)
	$(BIN)/python -m pytest -q -n 2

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
	rm -rf $(VENV) results .sioc_cache
