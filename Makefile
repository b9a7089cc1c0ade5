# dadt_ros: `make demo` sets everything up and runs the main job; `make test` sets everything up
# and runs lint plus the whole test suite. Both are idempotent.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python

# DDS stays on this host (and on test namespaces we create); big clouds go through shared memory.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export RMW_IMPLEMENTATION := rmw_fastrtps_cpp
export FASTRTPS_DEFAULT_PROFILES_FILE := $(CURDIR)/config/fastdds_shm.xml
export PYTHONUNBUFFERED := 1

PYTEST_ARGS ?=

.PHONY: setup demo test lint bench clean

setup:
	@bash scripts/setup_env.sh

demo: setup
	@bash scripts/demo.sh

lint: setup
	$(VENV)/bin/ruff check dadt_ros research test benchmarks
	$(VENV)/bin/mypy --config-file mypy.ini
	$(VENV)/bin/ruff format --check dadt_ros research test benchmarks

test: lint
	$(VENV)/bin/pytest $(PYTEST_ARGS)

bench: setup
	@for b in $$(ls benchmarks/*.py | grep -v -e __init__ -e harness); do \
		echo "== $$b"; $(PY) -m benchmarks.$$(basename $$b .py) || exit 1; done

clean:
	rm -rf build install log .cache .pytest_cache .ruff_cache .mypy_cache
