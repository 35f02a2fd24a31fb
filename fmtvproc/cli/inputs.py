"""Options several commands share (the work they name is in ``fmtvproc.stages``: the decoded tables found by
glob, the output folder, the campaign's fitted parameters and the gap stage's correlation)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

FittedOption = Annotated[bool, typer.Option("--fitted/--no-fitted", help="use the campaign's fitted road load, "
                                            "fuel map and measured schedule (params/) instead of the configs'")]
ParamsOption = Annotated[Path | None, typer.Option("--params", help="the parameter stages' folder (default "
                                                   "build/<campaign>/params)")]
WorkersOption = Annotated[int, typer.Option("--workers", help="threads for the independent runs")]
CorrelatedOption = Annotated[bool, typer.Option("--correlated/--no-correlated", help="add the truck's own effects "
                                                "the gap stage accepted (accessory, payload, speed limiter, fuel "
                                                "cut-off, lock-up; gap/accepted.parquet) to the fitted model")]
