# The two commands of the README's Quickstart: `make demo` and `make test`.
# Both create the virtual environment and install the project on first use.

PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: setup demo test test-host test-vcan vcan-setup lint docs bench clean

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

## The whole suite: lint, types, host tests, then the vcan0 tier.
test: lint vcan-setup test-host test-vcan

## Install the VM path of the vcan tier where allowed (root); elsewhere it says what is missing.
vcan-setup: $(STAMP)
	-$(BIN)/python -m hil.vcan setup

lint: $(STAMP)
	$(BIN)/ruff check hil plant_emulator tests tools
	$(BIN)/mypy
	$(BIN)/lint-imports --no-cache

test-host: $(STAMP)
	$(BIN)/python -m pytest -m "not vcan"

## Two real processes on a real SocketCAN vcan0: natively where the kernel has it, else in a small VM.
## Under CI=true a tier that cannot run is a failure; elsewhere it says why and skips.
test-vcan: $(STAMP)
	$(BIN)/python tools/run_vcan_tier.py

docs: $(STAMP)
	$(BIN)/hil dbc doc -o docs/protocol.md

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache build dist
