# Whole-campaign pipeline, driven by the top-level Makefile: make all CAMPAIGN=<name or folder>.
#
# The steps and their file dependencies come from one graph (fmtvproc/pipeline.py), written as make rules to
# build/<campaign>/pipeline.mk by `fmtvproc batch --makefile` and remade when the manifest, the set of models
# or the graph's source (fmtvproc/pipeline.py) changes. `fmtvproc batch` runs the same graph on dask. Every
# target is an artifact:
#   decode/<test>    raw recordings -> build/<campaign>/decoded/<test>.parquet (coast-down tests: and runs/)
#   coastdown        study §4.2, §4.5, §6.1: SAE J2263 road load from the coast-down tests' runs
#   bsfc             study §4.4, Appendix 1: steady-state filter, nine-term fuel-rate regression, fuel map
#   shifts           study §4.4: the speed-based shift schedule from the drive-cycle tests' requested shifts
#   economy          study §4.4: fuel economy per test and for the campaign, with the outlier test
#   converter        study §5.2.2, Figure 20: the torque converter's K and TR, lock-up speeds, from the drive cycles
#   simulate/<model> the study's models over FTP-72 (study §6.4, §7.2) from the configs alone
#   gap              study §6.4's open question: where model and truck disagree, and the missing effect
#   variants         study §7 (Figures 42-52): optimized schedules, the AMT comparison with uncertainty bands
#   report           build/<campaign>/report/index.html and summary.md
# Touching one recording re-decodes that test and reruns only the stages that read it. A failed step deletes
# what it half-wrote (.DELETE_ON_ERROR), so nothing stale looks current.
FMTVPROC ?= fmtvproc
CAMPAIGN ?= fmtv_m1078_2009
RAW := $(patsubst %/,%,$(if $(wildcard $(CAMPAIGN)/manifest.toml),$(CAMPAIGN),sample_logs/$(CAMPAIGN)))
NAME := $(notdir $(RAW))
PLAN := build/$(NAME)/pipeline.mk

.DELETE_ON_ERROR:
.PHONY: all configs fdr
.DEFAULT_GOAL := all

CONFIGS_DIR := $(or $(FMTVPROC_CONFIGS),$(abspath $(dir $(lastword $(MAKEFILE_LIST)))../configs))
# the graph's own source: a new version of the steps' inputs and outputs remakes the plan
GRAPH_SOURCE := $(abspath $(dir $(lastword $(MAKEFILE_LIST)))../fmtvproc/pipeline.py)

$(PLAN): $(RAW)/manifest.toml $(wildcard $(CONFIGS_DIR)/models/*.toml) $(wildcard $(GRAPH_SOURCE))
	$(FMTVPROC) batch $(CAMPAIGN) --makefile $@

include $(PLAN)

all: $(PIPELINE_OUTPUTS)

# checks, not artifacts (they write nothing, so they are not part of all): every config under configs/ loads
# and passes its checks; N/V and the final drive for the AMT variants (study §7.3)
configs:
	$(FMTVPROC) config check

fdr:
	$(FMTVPROC) fdr
