"""The pipeline's stages as functions (issue 20): inputs and settings in; artifacts written, a summary returned,
warnings given to a ``warn`` callable as they arise. The CLI's commands parse options, call a stage and print;
Python calls the same functions (docs/contract.md §1 lists the stages)::

    from fmtvproc.stages.decode import decode_campaign
    summary = decode_campaign("sample_logs/fmtv_m1078_2009", out="build/x")

A stage reads a campaign's identity and defaults from its manifest, never from the CLI. Layers: a stage imports
the estimators, the io and the configs below it, never ``fmtvproc.cli``."""
