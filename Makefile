# Every target sets itself up: a fresh clone needs nothing but python3 (>= 3.11).
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
PYTEST_ARGS ?=

.PHONY: all setup test test-rt test-vcan test-vcan-rt check lint typecheck pytest docs fuzz bench soak demo clean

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

# The vcan tests run apart (test-vcan), inside a User-Mode Linux guest where needed.
pytest: $(STAMP)
	$(BIN)/pytest -m "not rt and not vcan" $(PYTEST_ARGS)

# The SocketCAN integration tests (marker vcan) on vcan0 with can-utils: natively where
# the kernel has vcan, else in one User-Mode Linux guest booted for the whole run
# (lab/uml.py; Debian packages user-mode-linux kmod iproute2 can-utils). Without either,
# the tests skip and say why (under CI=true they fail). docs/vcan.md says more.
VCAN_TESTS := tests/integration/vcan tests/transport/test_bus.py
VCAN_TIMEOUT_S ?= 480
# The real-time closed loop (vcan and rt) needs a quiet machine: VCAN_MARK=vcan adds it.
VCAN_MARK ?= vcan and not rt
# The unit under systemd boots a guest of its own (systemd as PID 1), so it runs on the host.
test-vcan: $(STAMP)
	$(BIN)/python -m lab.uml --native-fallback --timeout-s $(VCAN_TIMEOUT_S) -- \
		$(CURDIR)/$(BIN)/pytest -m "$(VCAN_MARK)" -p no:cacheprovider -rs $(PYTEST_ARGS) \
		$(VCAN_TESTS)
	$(BIN)/pytest -m vcan -p no:cacheprovider -rs $(PYTEST_ARGS) tests/integration/systemd

# The real-time checks (marker rt): they depend on the machine running every process on
# time, so run them on a quiet one. Timing targets are judged by make bench and make soak.
test-rt: $(STAMP)
	$(BIN)/pytest -m "rt and not vcan"
	$(MAKE) --no-print-directory test-vcan-rt

# The real-time SocketCAN check alone (the closed loop with the real-time vehicle
# process), in a UML guest where needed: its criteria need a machine that runs a 1 kHz
# loop and the service on time, which a UML guest (one CPU) does not (docs/vcan.md).
test-vcan-rt: $(STAMP)
	$(BIN)/python -m lab.uml --native-fallback --timeout-s $(VCAN_TIMEOUT_S) -- \
		$(CURDIR)/$(BIN)/pytest -m "vcan and rt" -p no:cacheprovider -rs $(PYTEST_ARGS) \
		tests/integration/vcan

# The documentation site: --strict turns every broken link or anchor into a failure.
docs: $(STAMP)
	$(BIN)/mkdocs build --strict --site-dir build/site

test: check docs pytest test-vcan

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
