"""The shift-schedule optimizer as a stage (study §7.1): the fuel-optimal speed-based schedule of one model over one
cycle, written as a table, a shift-schedule config and a figure. Moved out of ``fmtvproc optimize-shifts``
(issue 20): the command resolves the folders and prints what :func:`run_optimize` returns."""

from __future__ import annotations

from pathlib import Path

from fmtvproc import artifacts, plots
from fmtvproc.atomic import atomic_write
from fmtvproc.config import load_cycle, load_shift_schedule
from fmtvproc.errors import FmtvprocError, UsageError
from fmtvproc.optimize import CycleFuel, OptimizerSettings, interpolated_schedule, optimize
from fmtvproc.progress import Progress
from fmtvproc.sim.model import load_sim_model
from fmtvproc.sim.schedule import Schedule
from fmtvproc.stages.common import Warn, fitted_inputs, ignore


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


def run_optimize(*, folder: Path, params_dir: Path, model: str = "fmtv_allison_baseline", cycle: str = "ftp72",
                 start: str = "measured", gears: tuple[int, int] | None = None,
                 start_from: str = "fmtv_allison_baseline", axle: float | None = None, fitted: bool = True,
                 step: float = 0.25, min_downshift_rpm: float = 750.0, workers: int = 2, warn: Warn = ignore,
                 progress: Progress | None = None) -> dict:
    """The fuel-optimal schedule of ``model`` over ``cycle`` from the ``start`` schedule ('measured', 'model',
    'interpolated' from the measured schedule of ``start_from``'s gearbox, or a shift-schedule config), on the
    campaign's fitted parameters in ``params_dir`` (when ``fitted``); its files in ``folder``. Returns the summary
    the command prints."""
    progress = progress or ignore
    sim_model = load_sim_model(model)
    drive_cycle = load_cycle(cycle)
    settings = OptimizerSettings(step_kph=step, min_downshift_rpm=min_downshift_rpm)
    campaign, measured, sources = fitted_inputs(params_dir, fitted, warn)
    p = sim_model.params(axle_ratio_overall=axle)
    p = campaign.apply(p, transmission=sim_model.parts.transmission.name) if campaign else p
    box = sim_model.parts.transmission
    if start == "measured":
        if box.name not in measured:
            raise UsageError(f"no measured schedule for {box.name} in {params_dir}",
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
               "artifacts": [str(w) for w in (*written, toml_path, figure)],
               "flat_tol_g": settings.flat_tol_g, "schedule_table": str(written[0]), "schedule_config": str(toml_path),
               "figure": str(figure)}
    return summary
