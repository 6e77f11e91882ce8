# QR01: `make run` installs and runs the main job, `make test` installs and runs the tests.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-dev

.PHONY: run video design test lint bench clean

$(STAMP): pyproject.toml scripts/system-deps.sh
	bash scripts/system-deps.sh
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[dev]"
	touch $@

run: $(STAMP)
	$(VENV)/bin/qr01 simulate --out runs/latest

video: $(STAMP)
	$(VENV)/bin/qr01 simulate --video --out runs/latest

design: $(STAMP)
	$(VENV)/bin/qr01 design --out out/design

lint: $(STAMP)
	$(VENV)/bin/ruff check .

test: lint
	$(VENV)/bin/pytest

bench: $(STAMP)
	$(PY) -m pip install -q -e ".[dev,bench]" || true
	for b in bench/bench_*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) out runs .pytest_cache .ruff_cache
