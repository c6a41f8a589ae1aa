# The two commands of the README. Each creates its own virtual environment in .venv;
# `test` also installs the optional extras (Ray, the Ray and Slurm launchers, BlueSky, pyarrow)
# so that their tests run, and runs the test files on every core (pytest-xdist; a file's
# tests share one worker: tests/conftest.py).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: run test bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet .
	touch $@

$(VENV)/.installed-test: pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet ".[test,ray,slurm,traffic,archive]"
	touch $@ $(VENV)/.installed

run: $(VENV)/.installed
	$(BIN)/uavjax eval $(ARGS)

test: $(VENV)/.installed-test
	$(BIN)/pytest -n auto --dist loadgroup --no-loadscope-reorder

bench: $(VENV)/.installed-test
	$(BIN)/python -m uavjax.bench.tracking
	$(BIN)/python -m uavjax.bench.encounters
	$(BIN)/python -m uavjax.bench.replay
	$(BIN)/python -m uavjax.bench.eval
	$(BIN)/python -m uavjax.bench.verify
	$(BIN)/python -m uavjax.bench.warmstart
	$(BIN)/python -m uavjax.bench.relax
	$(BIN)/python -m uavjax.bench.proofs
	$(BIN)/python -m uavjax.bench.grid
	$(BIN)/python -m uavjax.bench.horizon
	$(BIN)/python -m uavjax.bench.certify
	$(BIN)/python -m uavjax.bench.chapter2
	$(BIN)/python -m uavjax.bench.traffic
	$(BIN)/python -m uavjax.bench.closed_loop
	$(BIN)/python -m uavjax.bench.falsify

clean:
	rm -rf $(VENV) outputs multirun build *.egg-info
