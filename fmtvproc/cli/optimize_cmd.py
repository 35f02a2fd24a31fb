"""``fmtvproc optimize-shifts``: the fuel-optimal speed-based schedule of one model over one cycle (study §7.1); the
work is ``fmtvproc.stages.optimize``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fmtvproc.cli.inputs import FittedOption, ParamsOption, WorkersOption
from fmtvproc.cli.output import OPTIONS, emit, progress, warn
from fmtvproc.errors import UsageError
from fmtvproc.paths import campaign_paths


def optimize_shifts(
    model: Annotated[str, typer.Option("--model", help="model config name (configs/models) or .toml path")]
    = "fmtv_allison_baseline",
    cycle: Annotated[str, typer.Option("--cycle", help="drive cycle name (configs/cycles) or .csv path")] = "ftp72",
    start: Annotated[str, typer.Option("--start", help="start schedule: 'measured' (the campaign's shifts stage), "
                                       "'model' (the model's own), 'interpolated' (from the measured schedule of "
                                       "another gearbox, study §7.1) or a shift-schedule config name")]
    = "measured",
    gears: Annotated[tuple[int, int] | None, typer.Option("--gears", help="lowest and highest gear to use "
                                                          "(with --start interpolated)")] = None,
    start_from: Annotated[str, typer.Option("--start-from", help="with --start interpolated: the model whose "
                                            "gearbox the measured schedule belongs to")] = "fmtv_allison_baseline",
    axle: Annotated[float | None, typer.Option("--axle", help="overall axle ratio replacing the model's "
                                               "(study §7.3 final drive)")] = None,
    fitted: FittedOption = True,
    params: ParamsOption = None,
    step: Annotated[float, typer.Option("--step", help="finest speed step [km/h]")] = 0.25,
    min_downshift_rpm: Annotated[float, typer.Option("--min-downshift-rpm", help="lowest engine speed in the gear "
                                                     "a downshift leaves [rpm] (study §7.3: 750)")] = 750.0,
    workers: WorkersOption = 2,
    out: Annotated[Path | None, typer.Option("--out", help="output folder (default build/<campaign>/sim)")] = None,
):
    """Find the fuel-optimal speed-based shift schedule (study §7.1): each shift point swept over the speeds its
    neighbours and the engine-speed limits allow, all replaced at once after a pass, until no point saves 1 g.
    Writes the schedule (table and shift-schedule config), every sweep and a figure of the last sweep."""
    from fmtvproc.stages.optimize import run_optimize

    if workers < 1:
        raise UsageError(f"--workers must be at least 1, got {workers}", hint="give 1 or 2")
    paths = campaign_paths(OPTIONS.campaign)
    s = run_optimize(folder=out or paths.stage_dir("sim"), params_dir=params or paths.stage_dir("params"),
                     model=model, cycle=cycle, start=start, gears=gears, start_from=start_from, axle=axle,
                     fitted=fitted, step=step, min_downshift_rpm=min_downshift_rpm, workers=workers, warn=warn,
                     progress=progress)
    lines = [f"{s['model']} over {s['cycle']} from {s['start']}: {s['fuel_start_g']:.1f} g -> {s['fuel_g']:.1f} g "
             f"({s['saving_pct']:.2f} % less), {s['iterations']} iterations "
             f"({'converged' if s['converged'] else 'NOT converged'}), {s['runs']} runs"]
    lines += [f"  {r['event']:7s} {r['speed_kph']:8.3f} km/h  {r['engine_speed_from_rpm']:7.1f} rpm"
              for r in s["schedule"]]
    if s["flat_points"]:
        lines.append(f"flat (within {s['flat_tol_g']:g} g over half their range or more): "
                     f"{', '.join(s['flat_points'])}")
    lines.append(f"schedule: {s['schedule_table']} and {s['schedule_config']}; figure: {s['figure']}")
    emit(s, lines)
