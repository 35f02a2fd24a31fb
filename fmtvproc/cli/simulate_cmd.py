"""``fmtvproc simulate``: run a vehicle model over a drive cycle, write the trace, print fuel and following."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fmtvproc import artifacts
from fmtvproc.cli.output import OPTIONS, emit
from fmtvproc.config import load_cycle
from fmtvproc.config.registry import available, resolve
from fmtvproc.errors import UsageError
from fmtvproc.paths import campaign_paths
from fmtvproc.pipeline import SIMULATE_CYCLE
from fmtvproc.sim.model import load_sim_model
from fmtvproc.sim.simulate import simulate_cycle
from fmtvproc.sim.summary import summarize


def pipeline_trace(model_path: Path, cycle: str, cycle_path: Path, method: str) -> str | None:
    """The file name make all gives this run's trace (``fmtvproc.pipeline``: every model config over its cycle,
    dynamic, named by the config's file), or None when make all does not run it."""
    if method != "dynamic" or cycle != SIMULATE_CYCLE or resolve("cycles", cycle).resolve() != cycle_path.resolve():
        return None
    stem = model_path.stem
    if stem not in available("models") or resolve("models", stem).resolve() != model_path.resolve():
        return None
    return f"{stem}_{SIMULATE_CYCLE}.parquet"


def simulate(
    model: Annotated[str, typer.Option("--model", help="model config name (configs/models) or .toml path")]
    = "fmtv_allison_baseline",
    cycle: Annotated[str, typer.Option("--cycle", help="drive cycle name (configs/cycles) or .csv path")] = "ftp72",
    method: Annotated[str, typer.Option("--method", help="dynamic (driver PID) or kinematic (trace imposed)")]
    = "dynamic",
    out: Annotated[Path | None, typer.Option("--out", help="trace file (default: build/<campaign>/sim/ for what "
                                             "make all runs, a model config over FTP-72, dynamic; else build/files/"
                                             "sim/)")] = None,
):
    """Simulate a model over a drive cycle (study §5): writes the 10 Hz trace and prints fuel, distance, mi/gal
    and how well the trace was followed (EPA ±2 mph within ±1 s, power-limited samples apart)."""
    if method not in ("dynamic", "kinematic"):
        raise UsageError(f"unknown method '{method}'", hint="use --method dynamic or --method kinematic")
    sim_model = load_sim_model(model)
    drive_cycle = load_cycle(cycle)
    params = sim_model.params()
    result = simulate_cycle(params, drive_cycle, driver=sim_model.driver, dt_s=sim_model.time_step_s,
                            method=method)
    table = result.table
    summary = summarize(table, sim_model.fuel)
    balance = result.energy_balance()
    summary["energy_balance_mj"] = {k: round(v / 1e6, 6) for k, v in balance.items()}
    suffix = "" if method == "dynamic" else "_kinematic"
    aside = ""
    if out is None:
        made = pipeline_trace(sim_model.path, drive_cycle.name, drive_cycle.path, method)
        if made is not None:  # the file make all writes, under the name it expects
            out = campaign_paths(OPTIONS.campaign).stage_dir("sim") / made
        else:  # a run the campaign's pipeline does not make stays out of its folder (and its report)
            out = Path("build") / "files" / "sim" / f"{sim_model.name}_{drive_cycle.name}{suffix}.parquet"
            aside = " (not a step of make all, so beside the campaign's folder, not in it)"
    sources = artifacts.source_entries([sim_model.path, drive_cycle.path])
    artifacts.write_table(table, out, schema="sim_trace/1", sources=sources,
                          config={"model": sim_model.name, "cycle": drive_cycle.name, "method": method,
                                  "time_step_s": sim_model.time_step_s, "effects": list(params.effects)},
                          meta={"summary": summary})
    summary.update({"model": sim_model.name, "cycle": drive_cycle.name, "method": method, "trace": str(out)})
    lines = [
        f"{sim_model.name} over {drive_cycle.name} ({method}): fuel {summary['fuel_g']:.1f} g, distance "
        f"{summary['distance_km']:.3f} km, {summary['fuel_economy_mpg']:.2f} mi/gal",
        f"trace following: rms {summary['rms_error_kph']:.2f} km/h, max {summary['max_abs_error_kph']:.2f} km/h; "
        f"{summary['outside_tolerance_not_power_limited']} of {summary['samples']} samples outside ±2 mph/±1 s "
        f"where not power-limited ({summary['power_limited_s']:.1f} s at full pedal)" if method == "dynamic" else
        f"kinematic: the speed is the trace's, imposed; for {summary['power_limited_s']:.1f} s the trace asks more "
        "than the engine's full load, and the model's engine gives it anyway (the dynamic run shows what the truck "
        "can do there)",
        f"energy: engine {balance['engine'] / 1e6:.2f} MJ = road load {balance['road_load'] / 1e6:.2f} + brakes "
        f"{balance['brake'] / 1e6:.2f} + driveline {(balance['gearbox_loss'] + balance['axle_loss']) / 1e6:.2f} + "
        f"converter/clutch {(balance['converter_loss'] + balance['clutch_loss']) / 1e6:.2f} + other "
        f"{(balance['accessory'] + balance['grade'] + balance['sync_loss'] + balance['kinetic_change']) / 1e6:.2f}"
        f" MJ (residual {balance['residual'] / 1e3:.1f} kJ)",
        f"trace: {out}{aside}",
    ]
    emit(summary, lines)
