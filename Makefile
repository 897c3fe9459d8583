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

# Generates the demo data (if missing); trains the tiny detector briefly (its test writes detections) and the
# demo CPU schedule of FS-Net (Med5, tested on ground-truth boxes); then tests FS-Net on the detector's boxes.
DEMO_DATA ?= data/synthetic
DEMO_LOGS ?= logs/demo
demo: install
	test -f $(DEMO_DATA)/dataset_card.json || $(VENV)/bin/fsnet-synth +preset=demo root=$(DEMO_DATA)
	$(VENV)/bin/fsnet-data check $(DEMO_DATA) --no-progress | tail -n 4
	$(VENV)/bin/fsnet-train +experiment=detector_tiny +schedule=detector_demo_cpu data.root=$(DEMO_DATA) \
		hydra.run.dir=$(DEMO_LOGS)/detector_tiny
	$(VENV)/bin/fsnet-train +experiment=med5 model=fsnet_cpu +schedule=demo_cpu data.root=$(DEMO_DATA) hydra.run.dir=$(DEMO_LOGS)/med5
	$(VENV)/bin/fsnet-train +experiment=med5 model=fsnet_cpu +schedule=demo_cpu data.root=$(DEMO_DATA) train=false \
		ckpt_path=$(DEMO_LOGS)/med5/checkpoints/last.ckpt data.test_boxes=detections \
		data.detections=$(DEMO_LOGS)/detector_tiny/detections_test.json hydra.run.dir=$(DEMO_LOGS)/med5_on_detections

bench: install
	$(PY) experiments/bench_metrics.py
	$(PY) experiments/bench_synth.py
	$(PY) experiments/bench_data.py
	$(PY) experiments/bench_shape_net.py --quick
	$(PY) experiments/bench_detector.py
	$(PY) experiments/bench_pipeline.py

clean:
	rm -rf $(VENV) .pytest_cache
