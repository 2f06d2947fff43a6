# sfrj-mc: two commands on a fresh machine with Python 3.11 and pip.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TSTAMP := $(VENV)/.installed-test
NSTAMP := $(VENV)/.installed-notebooks

.PHONY: demo test install install-test notebooks lint bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e .
	touch $@

$(TSTAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e ".[test]"
	touch $@ $(STAMP)

$(NSTAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e ".[notebooks]"
	touch $@ $(STAMP)

install: $(STAMP)
install-test: $(TSTAMP)

# the notebooks extra (JupyterLab, ipykernel, nbclient): .venv/bin/jupyter; starts no server
notebooks: $(NSTAMP)
	@echo "open them with: $(BIN)/jupyter lab notebooks/   (or run one: $(BIN)/jupyter execute --inplace notebooks/01_operating_envelope.ipynb)"

demo: $(STAMP)
	$(BIN)/python -m campaigns.demo

lint: $(TSTAMP)
	$(BIN)/ruff check sfrj surrogate campaigns tests benchmarks examples

# one pytest process per test file (tests/run_files.py says why)
test: $(TSTAMP) lint
	$(BIN)/python tests/run_files.py

bench: $(STAMP)
	$(BIN)/sfrj bench --json

clean:
	rm -rf $(VENV) results
