# QR01: `make run` installs and runs the main job, `make test` installs and runs the tests.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-dev
# The versions the tests were run with (pyproject.toml keeps lower bounds for library users).
LOCK := requirements-dev.lock
PYTEST_ARGS ?=
# one pytest worker per core, at most 4, each taking whole test files (module fixtures are
# built once): `make test PYTEST_WORKERS=0` runs them in this process, one after another
PYTEST_WORKERS ?= auto --maxprocesses 4 --dist loadfile

.PHONY: run video design test lint typecheck bench lock lock-upgrade references clean

$(STAMP): pyproject.toml $(LOCK) scripts/system-deps.sh
	bash scripts/system-deps.sh
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c $(LOCK) -e ".[sim,test,dev]"
	touch $@

run: $(STAMP)
	$(VENV)/bin/qr01 simulate --out runs/latest

video: $(STAMP)
	$(VENV)/bin/qr01 simulate --video --out runs/latest

design: $(STAMP)
	$(VENV)/bin/qr01 design --out out/design

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

typecheck: $(STAMP)
	$(VENV)/bin/mypy

test: lint typecheck
	$(VENV)/bin/pytest -n $(PYTEST_WORKERS) $(PYTEST_ARGS)

# the PX4 benches need a PX4 build and a loopback-only network namespace (root): by hand,
# with the commands in their docstrings (docs/px4.md, docs/ros2.md)
PX4_BENCHES := bench/bench_px4.py bench/bench_dds_latency.py bench/bench_dds_intruder.py
bench: $(STAMP)
	$(PY) -m pip install -q -c $(LOCK) -e ".[sim,test,dev,bench]" || true
	for b in $(filter-out $(PX4_BENCHES),$(wildcard bench/bench_*.py)); do $(PY) $$b || exit 1; done
	@echo "not run here (need PX4 and a network namespace): $(PX4_BENCHES)"

# `make lock` after a change of dependencies in pyproject.toml: keeps the pins it can and adds
# what is new. `make lock-upgrade`: every pin to the newest version the index serves. Run
# `make test` after either.
LOCK_ARGS := --extra sim --extra test --extra dev --strip-extras --no-emit-index-url \
  --no-emit-find-links -o $(LOCK)
lock: $(STAMP)
	$(PY) -m pip install -q pip-tools
	CUSTOM_COMPILE_COMMAND="make lock" $(VENV)/bin/pip-compile --quiet $(LOCK_ARGS) pyproject.toml

lock-upgrade: $(STAMP)
	$(PY) -m pip install -q pip-tools
	CUSTOM_COMPILE_COMMAND="make lock" $(VENV)/bin/pip-compile --quiet --upgrade $(LOCK_ARGS) \
	  pyproject.toml

# Re-record the reference run of tests/sim/test_navigation.py (an intended change only).
references: $(STAMP)
	$(PY) scripts/record_references.py

clean:
	rm -rf $(VENV) out runs .pytest_cache .ruff_cache
