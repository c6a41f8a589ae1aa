# The two commands of the README. Each creates its own virtual environment in .venv.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet ".[test]"
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/uavjax eval $(ARGS)

test: $(STAMP)
	$(BIN)/pytest

bench: $(STAMP)
	$(BIN)/python -m uavjax.bench.tracking
	$(BIN)/python -m uavjax.bench.eval
	$(BIN)/python -m uavjax.bench.verify
	$(BIN)/python -m uavjax.bench.warmstart
	$(BIN)/python -m uavjax.bench.relax
	$(BIN)/python -m uavjax.bench.proofs
	$(BIN)/python -m uavjax.bench.grid
	$(BIN)/python -m uavjax.bench.horizon

clean:
	rm -rf $(VENV) outputs multirun build *.egg-info
