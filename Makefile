# fmtvproc — set-up, whole-campaign pipeline, tests, benchmarks.
#   make all   [CAMPAIGN=<name or folder>] [JOBS=2]   create .venv, install, run the pipeline on the campaign
#                                             (only the steps whose inputs changed)
#   make test                                 same set-up, then pytest and ruff
#   make bench [SECTIONS="gap variants"]      benchmarks (medians and ratios against simple baselines), all or some
#   make sample                               regenerate the shipped sample campaign (fmtvproc synth, seed 2009)
#   make clean / make distclean               remove build outputs / also the virtual environment
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
CAMPAIGN ?= fmtv_m1078_2009
STAMP := $(VENV)/.installed

SAMPLE_SEED := 2009
# independent pipeline steps run side by side (make -j)
JOBS ?= 2

.PHONY: all setup test lint bench sample clean distclean

all: setup
	$(MAKE) --no-print-directory -j$(JOBS) -f pipelines/campaign.mk CAMPAIGN=$(CAMPAIGN) FMTVPROC=$(abspath $(BIN))/fmtvproc

setup: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	$(BIN)/python pipelines/warm_numba.py
	@touch $(STAMP)

test: setup
	$(BIN)/python -m pytest
	$(BIN)/ruff check fmtvproc tests pipelines

lint: setup
	$(BIN)/ruff check fmtvproc tests pipelines

bench: setup
	$(BIN)/python pipelines/bench.py $(SECTIONS)

sample: setup
	rm -rf sample_logs/fmtv_m1078_2009
	$(BIN)/fmtvproc synth sample_logs/fmtv_m1078_2009 --seed $(SAMPLE_SEED)

clean:
	rm -rf build .pytest_cache .ruff_cache .hypothesis

distclean: clean
	rm -rf $(VENV) *.egg-info
