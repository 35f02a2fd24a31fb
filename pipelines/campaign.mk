# Whole-campaign pipeline, driven by the top-level Makefile: make all CAMPAIGN=<name or folder>.
# Each stage is a real fmtvproc command; stages are added as they are built (see the issues): decode ->
# coastdown / bsfc / shifts / economy -> simulate / optimize-shifts / variants -> gap -> report.
FMTVPROC ?= fmtvproc
CAMPAIGN ?= fmtv_m1078_2009
SIM := build/$(CAMPAIGN)/sim
MODELS := fmtv_allison_baseline fmtv_eaton_base_fd fmtv_zf_base_fd

.PHONY: all configs decode coastdown bsfc shifts economy fdr simulate gap variants

all: configs decode coastdown bsfc shifts economy fdr simulate gap variants

# every config under configs/ loads and passes its checks (sources, ranges, schedule order, WOT power)
configs:
	$(FMTVPROC) config check

# raw recordings -> build/<campaign>/decoded/*.parquet, coast-down runs -> runs/*.parquet and .csv
decode:
	$(FMTVPROC) --campaign $(CAMPAIGN) decode --csv

# study §4.2, §4.5, §6.1: SAE J2263 road load from the coast-down runs, anemometer calibration, analytical check
coastdown: decode
	$(FMTVPROC) --campaign $(CAMPAIGN) coastdown

# study §4.4, Appendix 1: steady-state filter, nine-term fuel-rate regression, bsfc_map.parquet
bsfc: decode
	$(FMTVPROC) --campaign $(CAMPAIGN) bsfc

# study §4.4: the speed-based shift schedule from the drive-cycle tests' requested shifts
shifts: decode
	$(FMTVPROC) --campaign $(CAMPAIGN) shifts

# study §4.4: fuel economy per test and for the campaign, with the outlier test
economy: decode
	$(FMTVPROC) --campaign $(CAMPAIGN) economy

# study §7.3: N/V and the final drive for the AMT variants
fdr:
	$(FMTVPROC) fdr

# the study's models over FTP-72 (study §6.4, §7.2), with the configs' road load and the default fuel map
simulate:
	@for m in $(MODELS); do $(FMTVPROC) --campaign $(CAMPAIGN) simulate --model $$m --cycle ftp72 || exit $$?; done

# study §6.4's open question: where the model and the truck disagree, and the missing effect that explains it,
# on the campaign's fitted parameters (docs/gap.md)
gap: coastdown bsfc shifts
	$(FMTVPROC) --campaign $(CAMPAIGN) gap

# study §7 (Figures 42-52): the §7.1 optimizer for the Allison, ZF and Eaton, the fuel comparison at the base axle
# and at final drive 4.50 on FTP-72, HWFET and US06 with the campaign's fitted road load and fuel map, paired
# uncertainty bands, and the readings of the study's printed tables (docs/variants.md)
variants: coastdown bsfc shifts
	$(FMTVPROC) --campaign $(CAMPAIGN) variants
