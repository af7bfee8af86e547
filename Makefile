# cdpm_fk: one obvious way to run everything.
#   make demo    simulated robot + fusion + live accuracy against ground truth
#   make demo-calibration  an imperfect simulated robot recorded, self-calibrated from
#                the bag, and run again on the calibrated file (docs/calibration.md)
#   make test    unit, node/topic, lint and colcon tests
#   make bench   solver, node, harness, bag replay and compile benchmarks (docs/benchmarks.md),
#                and the core beside the commit before the kernels (docs/compare_91a032f.md)
#   make eval    the paper's simulation study (tables + figures under docs/)
#   (run by hand without --out docs, both write under build/ instead: a quick run
#   never overwrites the committed results)
#   make colcon  colcon build of the package into build/colcon (install layout check)
# Each target creates .venv from requirements.txt on first use and reuses it.

SHELL := /bin/bash
PYTHON_SYS ?= $(shell for p in python3.14 python3.13 python3.12 python3.11 python3; do \
	  if command -v $$p >/dev/null 2>&1 && $$p -c 'import sys; sys.exit(sys.version_info < (3, 11))' >/dev/null 2>&1; then \
	    echo $$p; break; fi; done)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
DURATION ?= 20
ROBOT ?=
PYTEST_ARGS ?=

# DDS stays on loopback, on a private domain, with logs under an ignored folder.
# Tests pick their own domain ids per test (test/conftest.py); this is the default
# for the demo and benchmarks.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= 61
export ROS_HOME := $(CURDIR)/.ros
export ROS_LOG_DIR := $(CURDIR)/.ros/log
export PYTHONPATH := $(CURDIR)$(if $(PYTHONPATH),:$(PYTHONPATH))
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: venv kernels demo demo-calibration test bench eval colcon lint clean

venv: $(STAMP)

$(STAMP): requirements.txt
	@test -n "$(PYTHON_SYS)" || { echo "error: need Python >= 3.11 on PATH" >&2; exit 1; }
	@test -x $(PY) || $(PYTHON_SYS) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt
	@touch $(STAMP)

# compile the kernels once (or load them from the cache) before the processes that use them
kernels: $(STAMP)
	$(PY) -m cdpm_fk.core.kernels

demo: kernels
	$(PY) -m cdpm_fk.tools.demo --duration $(DURATION) $(if $(ROBOT),--geometry-file $(ROBOT))

demo-calibration: kernels
	$(PY) -m cdpm_fk.tools.demo_calibration $(if $(ROBOT),--robot $(ROBOT))

test: kernels
	$(PY) -m pytest test $(PYTEST_ARGS)

lint: $(STAMP)
	$(PY) -m pytest test/test_flake8.py test/test_pep257.py

bench: kernels
	$(PY) bench/run_all.py --out docs
	$(PY) bench/compare_commits.py 91a032f --rounds 2 --out docs/compare_91a032f.md

eval: kernels
	$(PY) -m cdpm_fk.tools.evaluate --out docs

colcon: $(STAMP)
	rm -rf build/colcon && mkdir -p build/colcon/src
	mkdir -p build/colcon/src/cdpm_fk && tar -c --exclude=./.venv --exclude=./build --exclude=./.git --exclude=./.ros . | tar -x -C build/colcon/src/cdpm_fk
	cd build/colcon && ../../$(VENV)/bin/colcon build --base-paths src
	@echo "installed to build/colcon/install"

clean:
	rm -rf build .ros .pytest_cache
