# fpm_guard: `make demo` runs the guard on the bundled demo hexapod, `make test`
# runs the test suite.  Both build .venv themselves (pinned requirements.txt).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test quick bench lint colcon-test clean venv

venv: $(STAMP)

$(STAMP): requirements.txt requirements-plot.txt setup.py package.xml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet -r requirements.txt > $(VENV)/pip.log 2>&1 \
	  || (tail -n 40 $(VENV)/pip.log; exit 1)
	# the optional extra of `fpm-guard locus --png` (matplotlib)
	$(PY) -m pip install --quiet -r requirements-plot.txt >> $(VENV)/pip.log \
	  2>&1 || (tail -n 40 $(VENV)/pip.log; exit 1)
	$(PY) -m pip install --quiet --no-deps --no-build-isolation --use-pep517 -e . \
	  >> $(VENV)/pip.log 2>&1 || (tail -n 40 $(VENV)/pip.log; exit 1)
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m fpm_guard.ros.demo

# The whole suite, on 3 workers (each with a ROS domain of its own); the
# tests that share one node (xdist_group, see test/conftest.py) stay on one.
# FPM_GUARD_SOAK=1 make test: the long soundness walks too (test/helpers.py).
# Bytecode is cached (PYTHONDONTWRITEBYTECODE cleared): the suite starts some
# 60 Python processes (nodes, CLI runs, workers), and each would compile the
# package and pytest would rewrite every test module again.  The linters
# skip the files that passed unchanged (test/test_lint.py; `make lint`
# checks them all).
test: $(STAMP)
	PYTHONDONTWRITEBYTECODE= $(PY) -m pytest -n 3 --dist loadgroup

# The edit loop: everything but the real-node, launch and colcon tests.
quick: $(STAMP)
	PYTHONDONTWRITEBYTECODE= $(PY) -m pytest -n 3 --dist loadgroup --ignore=test/test_node.py \
	  --ignore=test/test_node_hostile.py --ignore=test/test_node_attack.py \
	  --ignore=test/test_node_outputs.py --ignore=test/test_launch.py \
	  --ignore=test/test_colcon.py --ignore=test/test_demo.py

bench: $(STAMP)
	$(PY) bench/core.py

# ament flake8 and pep257 over the package, tests, bench and launch file,
# every file (no cache).
lint: $(STAMP)
	FPM_GUARD_LINT_CACHE=0 $(PY) -m pytest -q test/test_lint.py

# The whole suite under `colcon test` in a temporary workspace built from
# this tree (one pytest process, about 4 minutes here); fails when a test
# fails, which `colcon test` itself does not (test/colcon_suite.py).
colcon-test: $(STAMP)
	$(PY) test/colcon_suite.py

clean:
	rm -rf $(VENV) build install log .pytest_cache
