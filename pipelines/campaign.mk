# Whole-campaign pipeline, driven by the top-level Makefile: make all CAMPAIGN=<name or folder>.
# Each stage is a real fmtvproc command; stages are added here as they are built (see the issues): decode ->
# coastdown / bsfc / shifts / economy -> simulate / optimize-shifts / variants -> gap -> report.
FMTVPROC ?= fmtvproc
CAMPAIGN ?= fmtv_m1078_2009

.PHONY: all configs

all: configs
	@if [ -f sample_logs/$(CAMPAIGN)/manifest.toml ] || [ -f $(CAMPAIGN)/manifest.toml ]; then \
	  echo "campaign $(CAMPAIGN): found; no processing stage is installed yet"; \
	else \
	  echo "campaign $(CAMPAIGN): no manifest.toml yet (the sample campaign comes with the emulator)"; \
	fi

# every config under configs/ loads and passes its checks (sources, ranges, schedule order, WOT power)
configs:
	$(FMTVPROC) config check
