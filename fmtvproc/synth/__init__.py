"""The proving-ground emulator: a 'truth' truck richer than the analysis models, its sensors, CAN bus and data
logger, writing raw campaigns in the docs/contract.md §2 formats (``fmtvproc synth``). Only tests read
``truth.toml``."""
