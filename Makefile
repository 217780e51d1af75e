# march_ros developer entry points. Every target that runs ROS code keeps DDS on
# loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST is exported here and set
# again by test/conftest.py and march_ros.ros_env in every process).
SHELL := /bin/bash
PY := .venv/bin/python
# per-test timeout in seconds (pytest-timeout)
TEST_TIMEOUT ?= 300
PYTEST_ARGS ?=
BENCH_ARGS ?=
# bench/hj_reachability_step.py options (see its --help): --threads 1,2 (default, one
# process each), --rounds N; add --kernel-run for the first-order kernel run on
# quadcopter 31x25x41x25 (about 4 more minutes)
HJ_BENCH_ARGS ?= --x64
# bench/hj_stable_kernel.py options (see its --help)
HJ_STABLE_ARGS ?= --start both

export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export FASTDDS_DEFAULT_PROFILES_FILE := $(CURDIR)/config/fastdds_localhost.xml

.PHONY: setup test test-fast demo bench bench-results bench-page bench-hj bench-hj-stable lint clean

setup:
	bash scripts/setup.sh

# pytest's exit code is passed through: 5 ("no tests collected") fails too.
test: setup
	$(PY) -m pytest -q test --timeout=$(TEST_TIMEOUT) $(PYTEST_ARGS)

# the day-to-day tier: no ROS nodes, no long runs (markers in test/conftest.py); CI runs `test`
test-fast: setup
	$(PY) -m pytest -q test --timeout=$(TEST_TIMEOUT) -m "not ros and not slow" $(PYTEST_ARGS)

demo: setup
	$(PY) -m march_ros.demo

# runs bench/__main__.py
bench: setup
	$(PY) -m bench $(BENCH_ARGS)

# the benchmarks that write bench/results/*.json (about an hour on 2 cores, at nice 10; the
# ROS ones keep DDS on loopback), then the result blocks of docs/benchmarks.md
bench-results: setup
	nice -n 10 $(PY) bench/march_vs_global.py --quad-small --neural-small --results
	nice -n 10 $(PY) bench/refine_table.py cruise_settings tube quad_schemes scheme_stability quad_tube --results
	nice -n 10 $(PY) bench/grid_size_scaling.py --repeats 5 --results
	nice -n 10 $(PY) bench/obstacle_rerefine.py --results
	nice -n 10 $(PY) bench/global_cost_estimate.py --config config/quadcopter.yaml --grid 31,25,41,25 \
		--reference-grid 11,9,15,9 --reference-grid 15,13,21,13 --check --results global_cost_quadcopter
	nice -n 10 $(PY) bench/filter_compute.py --results
	nice -n 10 $(PY) bench/quadcopter_monte_carlo.py --results
	nice -n 10 $(PY) bench/quadcopter_kernel_check.py --results
	nice -n 10 $(PY) bench/closed_loop_rate.py --seconds 10 --results
	nice -n 10 $(PY) bench/restart_after_kill.py --cycles 3 --results
	$(MAKE) bench-page

# rewrite the result blocks of docs/benchmarks.md from bench/results/*.json
bench-page:
	$(PY) scripts/render_benchmarks.py

# hj_reachability (JAX) vs our engine, per step on the same grids. Uses its own
# venv .venv-bench (requirements.txt + requirements-bench.txt; scripts/setup_bench.sh),
# not .venv, and is not part of `make test`. Runs at low priority (nice 10).
bench-hj:
	bash scripts/setup_bench.sh
	nice -n 10 .venv-bench/bin/python bench/hj_reachability_step.py $(HJ_BENCH_ARGS)

# hj_reachability vs our march and global from the same V_0 to a stable kernel (quadcopter
# 31x25x41x25 from l and from the neural CBF; tens of minutes). Same venv as bench-hj.
bench-hj-stable:
	bash scripts/setup_bench.sh
	nice -n 10 .venv-bench/bin/python bench/hj_stable_kernel.py $(HJ_STABLE_ARGS)

# ruff (ruff.toml) and the version check; test/project/test_lint.py runs the same in `make test` and CI
lint: setup
	.venv/bin/ruff check .
	$(PY) scripts/check_version.py

# removes the cmake build dir (not the venv)
clean:
	rm -rf build
