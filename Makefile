# make run: create .venv, install fuelsim, generate the reference pump-leakage dataset.
# make test: install the dev extras into .venv and run the whole test suite (less the ml tests).
# make test-ml: install the dev and ml (PyTorch) extras and run the ml tests (pytest -m ml).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: run test test-ml lint clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed: $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-dev: $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $@ $(VENV)/.installed

$(VENV)/.installed-ml: $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e '.[dev,ml]'
	touch $@ $(VENV)/.installed-dev $(VENV)/.installed

run: $(VENV)/.installed
	$(BIN)/fuelsim run --fault pump_leakage --runs 1000 --out data/pump_leakage.h5 --overwrite

test: $(VENV)/.installed-dev
	$(BIN)/python -m pytest

test-ml: $(VENV)/.installed-ml
	$(BIN)/python -m pytest -m ml

lint: $(VENV)/.installed-dev
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

clean:
	rm -rf $(VENV) build *.egg-info
