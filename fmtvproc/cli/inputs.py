"""What several commands read the same way: decoded tables by glob, a campaign's fitted parameters and the
gap stage's correlation."""

from __future__ import annotations

import glob
from pathlib import Path
from typing import Annotated

import typer

from fmtvproc import artifacts
from fmtvproc.cli.output import warn
from fmtvproc.config import load_transmission
from fmtvproc.errors import UsageError
from fmtvproc.paths import CampaignPaths
from fmtvproc.sim.fitted import CampaignParams, read_campaign_params, read_correlation, schedule_from_artifact

FittedOption = Annotated[bool, typer.Option("--fitted/--no-fitted", help="use the campaign's fitted road load, "
                                            "fuel map and measured schedule (params/) instead of the configs'")]
ParamsOption = Annotated[Path | None, typer.Option("--params", help="the parameter stages' folder (default "
                                                   "build/<campaign>/params)")]
WorkersOption = Annotated[int, typer.Option("--workers", help="threads for the independent runs")]
CorrelatedOption = Annotated[bool, typer.Option("--correlated/--no-correlated", help="add the truck's own effects "
                                                "the gap stage accepted (accessory, payload, speed limiter, fuel "
                                                "cut-off, lock-up; gap/accepted.parquet) to the fitted model")]


def decoded_files(inputs: list[str] | None, paths: CampaignPaths) -> list[Path]:
    """The files the patterns name (default: the campaign's decoded tables); none is a usage error."""
    files = [Path(f) for item in (inputs or [str(paths.stage_dir("decoded") / "*.parquet")])
             for f in sorted(glob.glob(item))]
    if not files:
        raise UsageError("no decoded table found", hint="run fmtvproc decode first, or give the tables")
    return files


def fitted_inputs(params_dir: Path, fitted: bool) -> tuple[CampaignParams | None, dict, list[Path]]:
    """The campaign's fitted road load and fuel map (when ``fitted``) and its measured schedules by
    transmission name, with the files read. A missing measured schedule is a warning, not an error."""
    campaign = read_campaign_params(params_dir) if fitted else None
    sources = list(campaign.sources) if campaign else []
    measured = {}
    path = params_dir / "shift_schedule.parquet"
    if path.is_file():
        art = artifacts.read_table(path, schema="shift_schedule",
                                   required=("direction", "from_gear", "to_gear", "speed_kph"))
        name = art.config.get("transmission")
        if name:
            measured[name] = schedule_from_artifact(art, load_transmission(name).n_gears, name)
            sources.append(path)
    else:
        warn(f"{path}: no measured shift schedule (run fmtvproc shifts); models keep their own schedules")
    return campaign, measured, sources


def correlated_inputs(campaign: CampaignParams | None, gap_dir: Path, correlated: bool) -> CampaignParams | None:
    """The fitted parameters with the gap stage's accepted vehicle effects when ``correlated`` (a missing gap
    result is a warning: the fitted model runs uncorrelated)."""
    if not correlated or campaign is None:
        return campaign
    path = gap_dir / "accepted.parquet"
    if not path.is_file():
        warn(f"{path}: no gap result (run fmtvproc gap): the fitted model runs without the truck's own effects")
        return campaign
    return campaign.correlated_by(read_correlation(path), path)
