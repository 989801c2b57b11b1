# pose_interp: environment, tests, demo, benchmarks. From a fresh clone: `make setup`, `make test`.
# `make help` lists the targets. Every target that needs the venv builds or refreshes it first.

SHELL := /bin/bash
.DEFAULT_GOAL := help

VENV := .venv
PY := $(VENV)/bin/python
COMPAT_VENV := .venv-compat
SETUP_LOCK := build/setup.lock

# Inputs whose change makes a setup step stale.
IFACE_SRCS := $(wildcard interfaces/*/CMakeLists.txt interfaces/*/package.xml \
	interfaces/*/srv/*.srv interfaces/*/msg/*.msg)
IFACE_TOOLS := tools/setup.sh tools/build_interfaces.sh tools/cmake/strip_foreign_includes.cmake
PROJECT_SRCS := setup.py setup.cfg package.xml resource/pose_interp \
	$(wildcard config/*.yaml launch/*.py) $(wildcard pose_interp/core/_ext/*.[ch]) \
	$(wildcard pose_interp/ros/_ext/*.[ch])

# The core tests (no rclpy) that also run under Ubuntu 24.04's numpy 1.26.4 / scipy 1.11.4.
CORE_TESTS = $(wildcard test/test_so3.py test/test_spline*.py test/test_methods_*.py \
	test/test_averaging.py test/test_core_purity.py test/test_averaging_moving.py \
	test/test_numerics_bounds.py test/test_fuzz_core.py test/test_frames.py \
	test/test_covariance_core.py test/test_covariance_methods.py)

TESTS ?= test
PYTEST_ARGS ?= -q -rs

.PHONY: help setup _setup test demo bench lint constraints core-compat colcon-check clean

help:
	@echo 'make setup        build .venv: Jazzy wheels, pinned deps, interfaces, pose_interp -e'
	@echo 'make test         the whole test suite in .venv (TESTS=..., PYTEST_ARGS=...)'
	@echo 'make demo         node + DDS feed + get_pose vs. lerp/slerp (DATA=<TUM/EuRoC file>)'
	@echo 'make bench        run every benchmarks/*.py'
	@echo 'make lint         ruff (99 columns, single quotes)'
	@echo 'make core-compat  core tests under numpy 1.26.4 / scipy 1.11.4 (.venv-compat)'
	@echo 'make colcon-check build a colcon workspace against .venv and run the installed node'
	@echo 'make constraints  re-resolve tools/requirements*.in and rewrite constraints*.txt'
	@echo 'make clean        remove .venv, .venv-compat and build/'

# One setup at a time per clone (several shells may start `make test` at once).
setup:
	@mkdir -p $(dir $(SETUP_LOCK))
	@flock $(SETUP_LOCK) $(MAKE) --no-print-directory _setup

_setup: $(VENV)/.setup-ok
	@true

$(VENV)/.stamp-venv:
	@bash tools/setup.sh venv $(VENV)
	@touch $@

$(VENV)/.stamp-deps: $(VENV)/.stamp-venv constraints.txt tools/requirements.in
	@bash tools/setup.sh deps $(VENV)
	@touch $@

$(VENV)/.stamp-interfaces: $(VENV)/.stamp-deps $(IFACE_SRCS) $(IFACE_TOOLS)
	@bash tools/setup.sh interfaces $(VENV)
	@touch $@

$(VENV)/.stamp-project: $(VENV)/.stamp-deps $(PROJECT_SRCS) tools/setup.sh
	@bash tools/setup.sh project $(VENV)
	@touch $@

$(VENV)/.setup-ok: $(VENV)/.stamp-interfaces $(VENV)/.stamp-project tools/setup.sh
	@bash tools/setup.sh check $(VENV)

test: setup
	@bash tools/pytest.sh $(PY) $(TESTS) $(PYTEST_ARGS)

# Demo and benchmarks run in a ROS domain of their own, with discovery kept on this machine.
ROS_ENV := $(PY) tools/ros_env.py

demo: setup
	$(ROS_ENV) $(PY) -m pose_interp.demo $(if $(DATA),--data '$(DATA)')

bench: setup
	@shopt -s nullglob; files=(benchmarks/[!_]*.py); \
	if [ $${#files[@]} -eq 0 ]; then echo 'bench: no benchmarks/*.py yet'; exit 0; fi; \
	for f in "$${files[@]}"; do \
		echo "== $$f"; \
		$(ROS_ENV) timeout -k 5 600 $(PY) $$f || exit 1; \
	done

RUFF_ARGS ?=

lint: setup
	$(PY) -m ruff check $(RUFF_ARGS) .

constraints:
	@bash tools/constraints.sh

$(COMPAT_VENV)/.setup-ok: constraints-compat.txt tools/requirements-compat.in
	@bash tools/setup.sh compat $(COMPAT_VENV)

core-compat: $(COMPAT_VENV)/.setup-ok
	@bash tools/setup.sh ext $(COMPAT_VENV)
	@if [ -z "$(strip $(CORE_TESTS))" ]; then echo 'core-compat: no core test files yet'; exit 0; fi; \
	echo "core-compat: $$($(COMPAT_VENV)/bin/python -c 'import numpy, scipy; print("numpy", numpy.__version__, "scipy", scipy.__version__)'): $(CORE_TESTS)"; \
	PYTHONPATH=$(CURDIR) bash tools/pytest.sh $(COMPAT_VENV)/bin/python -p no:cacheprovider \
		$(CORE_TESTS) $(PYTEST_ARGS)

# A Jazzy workspace: colcon builds this checkout and the installed node answers (docs/node.md).
colcon-check: setup
	@bash tools/colcon_check.sh

clean:
	rm -rf $(VENV) $(COMPAT_VENV) build
