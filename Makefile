# make setup is idempotent: it (re)creates .venv/ only when pyproject.toml changed.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
SOURCES := common services scenarios bench cli
LINTED := $(SOURCES) tests benchmarks
SHELL := bash
.SHELLFLAGS := -eu -o pipefail -c

.PHONY: setup demo test lint typecheck unit bench docs clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	bash deploy/install-system-deps.sh
	touch $(STAMP)

demo: setup
	$(BIN)/kobo demo

lint: setup
	$(BIN)/ruff check $(LINTED)
	$(BIN)/ruff format --check $(LINTED)
	$(BIN)/lint-imports

# mypy cannot see through setuptools' editable import hook, so it checks a tree of links
# named as installed (.typecheck/kobo/common -> common, ...); paths are printed as ours.
typecheck: setup
	mkdir -p .typecheck/kobo
	for d in $(SOURCES); do ln -sfn ../../$$d .typecheck/kobo/$$d; done
	$(BIN)/mypy | sed 's#^\.typecheck/kobo/##'

unit: setup
	$(BIN)/python -m pytest -q

test: lint typecheck unit

bench: setup
	$(BIN)/python benchmarks/run_all.py $(BENCH_FLAGS)

# Regenerate the tables of docs/architecture.md from the declarations (a test checks them).
docs: setup
	$(BIN)/python -m kobo.cli.docs

clean:
	rm -rf $(VENV) runs .mypy_cache .ruff_cache .pytest_cache .typecheck
