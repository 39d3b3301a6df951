# The two commands a newcomer needs:  make run   (the paper experiment, with its report)
#                                     make test  (lint, types and the whole test suite)
PY      ?= python3.11
VENV    := .venv
VPY     := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
CONFIG  ?= config/paper.yaml
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export RMW_IMPLEMENTATION ?= rmw_fastrtps_cpp

.PHONY: setup run sim test test-fast lint bench bench-sweep soak clean

# Idempotent: (re)installs only when requirements.txt or setup.py changed; then compiles the
# core into its cache (cartpend_ros.core.warmup), so the first run does not. --use-pep517: an
# editable wheel puts the console scripts in .venv/bin (the legacy `setup.py develop` would
# honour setup.cfg's ament script_dir and put them in .venv/lib/cartpend_ros).
setup: $(STAMP)
$(STAMP): requirements.txt setup.py setup.cfg package.xml
	test -x $(VPY) || $(PY) -m venv $(VENV)
	$(VPY) -m pip install -q --disable-pip-version-check -r requirements.txt
	$(VPY) -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation --use-pep517 -e .
	$(VPY) -m cartpend_ros.core.warmup
	touch $(STAMP)

# The main job: the paper experiment through the ROS 2 graph, then its run directory.
run: setup
	$(VENV)/bin/cartpend run $(CONFIG)

# The same experiment offline (core only, no ROS).
sim: setup
	$(VENV)/bin/cartpend sim $(CONFIG)

lint: setup
	$(VPY) -m ruff check cartpend_ros test bench scripts setup.py
	$(VPY) -m mypy

test: lint
	$(VPY) -m pytest -q

test-fast: setup
	$(VPY) -m pytest -q -m "not ros and not slow"

# Every benchmark (under 15 minutes here), then the table into the README.
bench: setup
	$(VPY) bench/run_all.py
	$(VPY) scripts/update_readme.py

# The 10,000-sample sweep throughput, on its own (minutes).
bench-sweep: setup
	$(VPY) bench/bench_sweep.py --samples 10000

soak: setup
	$(VPY) bench/bench_soak.py

clean:
	rm -rf $(VENV) build install log .mypy_cache .pytest_cache .ruff_cache
