# Every target sets itself up: a fresh clone needs nothing but python3 (>= 3.11).
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
PYTEST_ARGS ?=

.PHONY: all setup test test-rt check lint typecheck pytest docs fuzz bench soak demo clean

all: test

$(STAMP): pyproject.toml constraints.txt
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --upgrade pip
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[dev,sim,logs,fleet]'
	@touch $(STAMP)

setup: $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check gateway lab tests benchmarks

typecheck: $(STAMP)
	$(BIN)/mypy

check: lint typecheck

pytest: $(STAMP)
	$(BIN)/pytest -m "not rt" $(PYTEST_ARGS)

# The real-time checks (marker rt): they depend on the machine running every process on
# time, so run them on a quiet one. Timing targets are judged by make bench and make soak.
test-rt: $(STAMP)
	$(BIN)/pytest -m rt

# The documentation site: --strict turns every broken link or anchor into a failure.
docs: $(STAMP)
	$(BIN)/mkdocs build --strict --site-dir build/site

test: check docs pytest

# Nightly: the hostile-traffic fuzz suite with many more examples than make test runs.
FUZZ_EXAMPLES ?= 5000
fuzz: $(STAMP)
	FUZZ_EXAMPLES=$(FUZZ_EXAMPLES) $(BIN)/pytest -m fuzz -p no:cacheprovider tests/fuzz

bench: $(STAMP)
	@mkdir -p build
	$(BIN)/python -m benchmarks --out build/bench.json

soak: $(STAMP)
	@mkdir -p build
	$(BIN)/python -m benchmarks.soak --out build/soak.json

demo: $(STAMP)
	$(BIN)/asr-gateway demo --out build/demo

clean:
	rm -rf build .mypy_cache .ruff_cache .pytest_cache .hypothesis
