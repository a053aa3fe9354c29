# The two commands of the README's Quickstart: `make demo` and `make check`.
# Both create the virtual environment and install the project on first use.
# `make test` changes nothing outside the repository; `make vcan-setup` (root) is the step that does.

PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: setup demo check test test-host test-vcan vcan-setup lint docs bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	@# The Rerun viewer would try to send usage analytics; this machine keeps its traffic local.
	-$(BIN)/rerun analytics disable >/dev/null 2>&1
	touch $(STAMP)

setup: $(STAMP)

## The main job: the closed loop with its dashboard.
demo: $(STAMP)
	$(BIN)/hil run --scenario demo

## A fresh machine to a passed suite: install the vcan0 tier's VM path (root), then the whole suite.
## Two steps in this order (not prerequisites, which `make -j` would run side by side).
check: $(STAMP)
	@$(MAKE) --no-print-directory vcan-setup
	@$(MAKE) --no-print-directory test

## The whole suite: lint and types, the host tests, then the vcan0 tier. One after the other: the
## tier's realtime test runs a 50 Hz loop on the VM's two emulated CPUs, and the host suite beside it
## was the load that failed it (two of five fresh-clone runs). It installs nothing: where the tier's
## VM path is missing, test-vcan says so in one line (fails under CI=true, else skips).
test: lint
	@$(MAKE) --no-print-directory test-host
	@$(MAKE) --no-print-directory test-vcan

## Install the VM path of the vcan tier where allowed (root): apt packages, a kernel, /lib/modules.
vcan-setup: $(STAMP)
	-$(BIN)/python -m hil.vcan setup

lint: $(STAMP)
	$(BIN)/ruff check hil plant_emulator tests tools
	$(BIN)/ruff format --check hil plant_emulator tests tools
	$(BIN)/mypy
	$(BIN)/lint-imports --no-cache

## One worker per CPU; a module's tests stay on one worker, so its fixtures (a recorded run, a cluster) are made once.
test-host: $(STAMP)
	$(BIN)/python -m pytest -m "not vcan" -n logical --dist loadscope

## Two real processes on a real SocketCAN vcan0: natively where the kernel has it, else in a small VM.
## Under CI=true a tier that cannot run is a failure; elsewhere it says why and skips. Prints each part's time.
test-vcan: $(STAMP)
	$(BIN)/python tools/run_vcan_tier.py

docs: $(STAMP)
	$(BIN)/hil dbc doc -o docs/protocol.md

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache build dist
