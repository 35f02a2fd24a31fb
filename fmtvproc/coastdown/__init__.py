"""SAE J2263 coast-down analysis (study §4.2, §4.5, §6.1): anemometer calibration, run filtering, road-load fits,
the analytical check. Pure computation on tables; files and figures live in ``fmtvproc.stages.coastdown``."""

#: the scope of the road load pooled over every day of the campaign (``--use campaign``, the default)
CAMPAIGN = "campaign"
