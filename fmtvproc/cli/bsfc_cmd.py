"""``fmtvproc bsfc``: the engine fuel-rate / BSFC map from the drive-cycle tests (study §4.4, Appendix 1)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fmtvproc import artifacts, plots
from fmtvproc import bsfc as B
from fmtvproc.cli.inputs import changed_options, stage_inputs
from fmtvproc.cli.output import OPTIONS, FileErrors, emit, warn
from fmtvproc.errors import FmtvprocError
from fmtvproc.paths import campaign_paths


def bsfc(
    inputs: Annotated[list[str] | None, typer.Argument(help="decoded tables (default build/<campaign>/decoded)")]
    = None,
    torque_rate_max: Annotated[float, typer.Option("--torque-rate-max", help="keep |d(%TQ)/dt| <= this [%/s]")]
    = B.TORQUE_RATE_MAX_PCT_PER_S,
    min_torque: Annotated[float, typer.Option("--min-torque", help="drop actual % torque below this [%]")]
    = B.MIN_TORQUE_PCT,
    max_speed: Annotated[float, typer.Option("--max-speed", help="drop vehicle speed at/above this [km/h]")]
    = B.MAX_SPEED_KPH,
    meter_lag: Annotated[float | None, typer.Option(
        "--meter-lag", help="fuel meter time constant (s) to compensate; default: estimated from the meter and "
                            "the ECU fuel rate; 0: fit the meter as logged (the study)")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="params folder (default build/<campaign>/params)")]
    = None,
):
    """Steady-state filter (d(%TQ)/dt, % torque, speed), 9-term OLS of the lag-compensated fuel-meter rate on
    speed and brake torque, the fuel/BSFC grid with extrapolation, idle and overrun rules, residual and contour
    figures (study §4.4, Appendix 1; docs/bsfc.md)."""
    paths = campaign_paths(OPTIONS.campaign)
    given = stage_inputs(inputs, paths)
    folder = given.output(out, "params", option=changed_options(
        ("--torque-rate-max", torque_rate_max != B.TORQUE_RATE_MAX_PCT_PER_S),
        ("--min-torque", min_torque != B.MIN_TORQUE_PCT), ("--max-speed", max_speed != B.MAX_SPEED_KPH),
        ("--meter-lag", meter_lag is not None)))
    tables, used, configs, skipped = [], [], [], FileErrors()
    for f in given.files:
        try:
            art = artifacts.read_table(f, schema="decoded")
            if art.config.get("kind", "drive_cycle") != "drive_cycle":
                continue
            B.combine_tests([(art.config.get("test", f.stem), art.table)])  # checks the channels, names the file
        except FmtvprocError as exc:  # one bad file does not stop the others
            skipped.add(exc, f)
            continue
        tables.append((art.config.get("test", f.stem), art.table))
        used.append(f)
        configs.append(art.config)
    skipped.report(used)
    campaign = given.campaign(configs, used, folder)
    filt, fit, table = B.analyse(tables, meter_lag_s=meter_lag, torque_rate_max_pct_per_s=torque_rate_max,
                                 min_torque_pct=min_torque, max_speed_kph=max_speed)
    for w in fit.warnings:
        warn(w)
    idle = B.standing_idle(tables)
    lag = filt.meter_lag
    config = {"torque_rate_max_pct_per_s": torque_rate_max, "min_torque_pct": min_torque,
              "max_speed_kph": max_speed, "derivative_decimals": B.DERIVATIVE_DECIMALS,
              "meter_lag_s": meter_lag if meter_lag is not None else "estimated"}
    steps = filt.steps.to_dict(orient="records")
    sources = artifacts.source_entries(used)
    # the figures before the tables: make's targets are the tables, so a step stopped in between is redone
    residuals = plots.bsfc_residuals(fit, folder / "bsfc_residuals.png")
    contour = plots.bsfc_map(table, folder / "bsfc_map.png", points=filt.filtered)
    fit_path = artifacts.write_table(fit.coefficients, folder / "bsfc_fit.parquet", schema="bsfc_fit/1",
                                     sources=sources, config=config,
                                     meta={**fit.summary(), "steps": steps, "meter_lag": lag.summary(),
                                           "covariance_scaled_hac": fit.covariance_scaled_hac.tolist(),
                                           "hac_maxlags": B.HAC_MAXLAGS},
                                     keys={"campaign": campaign})
    map_path = artifacts.write_table(
        table, folder / "bsfc_map.parquet", schema="bsfc_map/1", sources=sources, config=config,
        meta={"steps": steps, "cells": B.CELL_FLAGS, "meter_lag": lag.summary(),
              "overrun": {"rule": "brake torque < 0 above idle + band: fuel 0 kg/h where actual % torque (SPN 513) "
                                  f"< {B.CUTOFF_INDICATED_PCT:g} % (cut off), else the T = 0 value; at and below "
                                  "idle + band the T = 0 value (fmtvproc.bsfc.trace_fuel_kgph)",
                          "idle_speed_rpm": B.IDLE_SPEED_RPM, "band_rpm": B.OVERRUN_BAND_RPM,
                          "cutoff_indicated_pct": B.CUTOFF_INDICATED_PCT},
              "idle": idle.as_dict() if idle else None}, keys={"campaign": campaign})
    lines = [f"fuel meter lag: tau = {lag.time_constant_s:.3f} s ({lag.source})"]
    if lag.per_test_s:
        lines.append(f"  per test {min(lag.per_test_s.values()):.3f}-{max(lag.per_test_s.values()):.3f} s, "
                     f"meter/ECU gain {min(lag.gain.values()):.4f}-{max(lag.gain.values()):.4f} kg/L")
    lines.append(f"idle: {idle.speed_rpm:.0f} rpm standing (median of {idle.samples} samples, quartiles "
                 f"{idle.iqr_rpm:.0f} rpm apart); the simulator idles at it" if idle else
                 "idle: too few standing samples to read it; models keep their engine's")
    lines += [f"{r['step']:32s} {r['rows']:8d} rows ({r['kept_pct']:.1f} %)" for r in steps]
    lines.append(f"fuel rate fit: S = {fit.s_kgph:.3f} kg/h, R² = {100 * fit.r_squared:.2f} %, "
                 f"adj. {100 * fit.r_squared_adj:.2f} % (n = {fit.n_obs})")
    for r in fit.coefficients.itertuples():
        lines.append(f"  {r.term:8s} {r.coef:14.6g} (se {r.std_err:.3g}, t {r.t:7.2f}, p {r.p:.3g})")
    lines += [f"map: {map_path}", f"fit: {fit_path}", f"figures: {residuals}, {contour}"]
    emit({"steps": steps, **fit.summary(), "meter_lag": lag.summary(), "idle": idle.as_dict() if idle else None,
          "coefficients": fit.coefficients.to_dict(orient="records"),
          "artifacts": [str(map_path), str(fit_path)]}, lines)
