# fsnet: every target installs first, so `make test` or `make demo` on a fresh clone does all the set-up.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip --disable-pip-version-check
STAMP := $(VENV)/.installed-stamp

.PHONY: install test test-full lint demo bench clean

install: $(STAMP)

# Re-installs only when the package metadata changes; torch goes first so nothing pulls a CUDA build.
$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q -c constraints.txt torch==2.13.0
	$(PIP) install -q -c constraints.txt -e '.[dev]'
	touch $(STAMP)

test: install
	$(PY) -m pytest -q

test-full: install
	$(PY) -m pytest -q -m ""

lint: install
	$(VENV)/bin/ruff check src tests experiments

demo: install
	$(VENV)/bin/fsnet-demo

bench: install
	$(PY) experiments/bench_metrics.py

clean:
	rm -rf $(VENV) .pytest_cache
