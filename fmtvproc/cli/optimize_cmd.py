"""``fmtvproc optimize-shifts``: the fuel-optimal speed-based schedule of one model over one cycle (study §7.1)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fmtvproc import artifacts, plots
from fmtvproc.atomic import atomic_write
from fmtvproc.cli.inputs import FittedOption, ParamsOption, WorkersOption, fitted_inputs
from fmtvproc.cli.output import OPTIONS, emit, progress
from fmtvproc.config import load_cycle, load_shift_schedule
from fmtvproc.errors import FmtvprocError, UsageError
from fmtvproc.optimize import CycleFuel, OptimizerSettings, interpolated_schedule, optimize
from fmtvproc.paths import campaign_paths
from fmtvproc.sim.model import load_sim_model
from fmtvproc.sim.schedule import Schedule


def output_stem(model: str, cycle: str, axle_ratio_overall: float | None) -> str:
    """The optimizer's file names: model and cycle, and the axle ratio when ``--axle`` replaced the model's (a model
    named for its final drive, ``…_base_fd``, optimized on another axle must not be filed under its name alone)."""
    if axle_ratio_overall is None:
        return f"{model}_{cycle}"
    return f"{model}_axle_{axle_ratio_overall:g}".replace(".", "p") + f"_{cycle}"


def schedule_toml(name: str, transmission: str, axle_ratio_overall: float, table, source: str) -> str:
    """A shift-schedule config (configs/shift_schedules format) for a schedule the optimizer found."""
    lines = [f"# Written by fmtvproc optimize-shifts: {source}.", f'name = "{name}"',
             f'transmission = "{transmission}"', f'description = "{source}"', "", "[axle]",
             f'ratio_overall = {{ value = {axle_ratio_overall!r}, source = "the optimized model\'s overall axle '
             'ratio" }']
    for direction in ("up", "down"):
        lines += ["", f"[{direction}_kph]", f'source = "{source}"']
        for r in table[table.direction == direction].itertuples():
            lines.append(f'"{r.from_gear}-{r.to_gear}" = {round(float(r.speed_kph), 4)!r}')
    return "\n".join(lines) + "\n"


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
    if workers < 1:
        raise UsageError(f"--workers must be at least 1, got {workers}", hint="give 1 or 2")
    paths = campaign_paths(OPTIONS.campaign)
    sim_model = load_sim_model(model)
    drive_cycle = load_cycle(cycle)
    settings = OptimizerSettings(step_kph=step, min_downshift_rpm=min_downshift_rpm)
    campaign, measured, sources = fitted_inputs(params or paths.stage_dir("params"), fitted)
    p = sim_model.params(axle_ratio_overall=axle)
    p = campaign.apply(p, transmission=sim_model.parts.transmission.name) if campaign else p
    box = sim_model.parts.transmission
    if start == "measured":
        if box.name not in measured:
            raise UsageError(f"no measured schedule for {box.name} in {params or paths.stage_dir('params')}",
                             hint="run fmtvproc shifts on this campaign, or use --start model")
        start_sched, start_text = measured[box.name], "the measured schedule"
    elif start == "model":
        start_sched, start_text = Schedule.of(p), f"the model's schedule {sim_model.parts.schedule.name}"
    elif start == "interpolated":
        src_model = load_sim_model(start_from)
        src_box = src_model.parts.transmission.name
        if src_box not in measured:
            raise UsageError(f"no measured schedule for {src_box} (the gearbox of {src_model.name}) to interpolate "
                             "from", hint="run fmtvproc shifts on this campaign, or give --start-from a model "
                                          "with the measured gearbox")
        src_p = src_model.params()
        start_sched = interpolated_schedule(src_p, measured[src_box], p,
                                            gears or (int(p.launch_gear), int(p.top_gear)), settings)
        start_text = f"interpolated from the measured {src_box} schedule"
    else:
        sched_cfg = load_shift_schedule(start)
        start_sched = Schedule.from_pairs(p.gear_ratio.size, dict(sched_cfg.up_kph), dict(sched_cfg.down_kph))
        start_text = f"the schedule config {sched_cfg.name}"
        sources.append(sched_cfg.path)
    evaluator = CycleFuel(p, drive_cycle, sim_model.driver, sim_model.time_step_s, workers=workers)
    progress(f"{sim_model.name}: {len(start_sched.points())} shift points over {drive_cycle.name} from {start_text}")
    result = optimize(evaluator, start_sched, settings, progress=progress)
    folder = out or paths.stage_dir("sim")
    stem = output_stem(sim_model.name, drive_cycle.name, axle)
    sources = artifacts.source_entries([sim_model.path, drive_cycle.path, *sources])
    axle_used = axle or sim_model.axle_ratio_overall or sim_model.parts.vehicle.axle_ratio_overall
    config = {"model": sim_model.name, "cycle": drive_cycle.name, "start": start, "fitted": fitted,
              "axle_ratio_overall": axle_used, "settings": settings.__dict__}
    table = result.schedule.table(result.schedule.apply(p))
    written = [
        artifacts.write_table(table, folder / f"{stem}_optimized_schedule.parquet", schema="optimized_schedule/1",
                              sources=sources, config=config,
                              meta={**result.summary(), "iterations": result.iterations.to_dict(orient="records")}),
        artifacts.write_table(result.points, folder / f"{stem}_optimizer.parquet", schema="optimizer_points/1",
                              sources=sources, config=config),
        artifacts.write_table(result.curves, folder / f"{stem}_optimizer_curves.parquet",
                              schema="optimizer_curves/1", sources=sources, config=config),
    ]
    text = schedule_toml(f"{stem}_optimized", box.name, float(axle_used), table,
                         f"optimized over {drive_cycle.name} from {start_text} ({result.n_iterations} iterations, "
                         f"{result.fuel_g:.1f} g)")
    toml_path = folder / f"{stem}_optimized.toml"
    atomic_write(toml_path, lambda fh: fh.write(text.encode()), make_parents=True)
    try:
        load_shift_schedule(toml_path)  # what we write must load, order check included
    except FmtvprocError as exc:
        raise UsageError(f"the written schedule does not load: {exc.message()}", path=toml_path,
                         hint="report this as a bug") from exc
    figure = plots.optimizer_curves(result.points, result.curves,
                                    f"{sim_model.name} over {drive_cycle.name}: last sweep per shift point",
                                    folder / f"{stem}_optimizer.png")
    summary = {**result.summary(), "model": sim_model.name, "cycle": drive_cycle.name, "start": start_text,
               "schedule": table.to_dict(orient="records"),
               "flat_points": [r.event for r in result.points.groupby("event", sort=False).tail(1).itertuples()
                               if r.flat],
               "artifacts": [str(w) for w in (*written, toml_path, figure)]}
    lines = [f"{sim_model.name} over {drive_cycle.name} from {start_text}: {result.fuel_start_g:.1f} g -> "
             f"{result.fuel_g:.1f} g ({summary['saving_pct']:.2f} % less), {result.n_iterations} iterations "
             f"({'converged' if result.converged else 'NOT converged'}), {result.runs} runs"]
    lines += [f"  {r.event:7s} {r.speed_kph:8.3f} km/h  {r.engine_speed_from_rpm:7.1f} rpm" for r in table.itertuples()]
    if summary["flat_points"]:
        lines.append(f"flat (within {settings.flat_tol_g:g} g over half their range or more): "
                     f"{', '.join(summary['flat_points'])}")
    lines.append(f"schedule: {written[0]} and {toml_path}; figure: {figure}")
    emit(summary, lines)
