"""``fmtvproc simulate``: a model over a drive cycle (study §5); the work is ``fmtvproc.stages.simulate``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fmtvproc.cli.output import OPTIONS, emit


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
    from fmtvproc.stages import simulate as S

    run = S.run(OPTIONS.campaign, model=model, cycle=cycle, method=method, out=out)
    summary, balance = run.summary, run.balance_j
    aside = " (not a step of make all, so beside the campaign's folder, not in it)" if run.aside else ""
    lines = [
        f"{summary['model']} over {summary['cycle']} ({method}): fuel {summary['fuel_g']:.1f} g, distance "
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
        f"trace: {run.trace}{aside}",
    ]
    emit(summary, lines)
