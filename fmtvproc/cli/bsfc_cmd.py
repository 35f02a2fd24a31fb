"""``fmtvproc bsfc``: the engine fuel-rate / BSFC map from the drive-cycle tests (study §4.4, Appendix 1); the work
is ``fmtvproc.stages.bsfc``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fmtvproc import bsfc as B
from fmtvproc.cli.output import OPTIONS, emit, warn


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
    from fmtvproc.stages import bsfc as S

    res = S.run(OPTIONS.campaign, inputs, out=out, meter_lag_s=meter_lag, torque_rate_max_pct_per_s=torque_rate_max,
                min_torque_pct=min_torque, max_speed_kph=max_speed, warn=warn)
    emit(S.summary(res), _lines(res))


def _lines(res) -> list[str]:
    """What ``fmtvproc bsfc`` prints of the stage's result."""
    lag, idle, fit = res.filtered.meter_lag, res.idle, res.fit
    lines = [f"fuel meter lag: tau = {lag.time_constant_s:.3f} s ({lag.source})"]
    if lag.per_test_s:
        lines.append(f"  per test {min(lag.per_test_s.values()):.3f}-{max(lag.per_test_s.values()):.3f} s, "
                     f"meter/ECU gain {min(lag.gain.values()):.4f}-{max(lag.gain.values()):.4f} kg/L")
    lines.append(f"idle: {idle.speed_rpm:.0f} rpm standing (median of {idle.samples} samples, quartiles "
                 f"{idle.iqr_rpm:.0f} rpm apart); the simulator idles at it" if idle else
                 "idle: too few standing samples to read it; models keep their engine's")
    lines += [f"{r['step']:32s} {r['rows']:8d} rows ({r['kept_pct']:.1f} %)"
              for r in res.filtered.steps.to_dict(orient="records")]
    lines.append(f"fuel rate fit: S = {fit.s_kgph:.3f} kg/h, R² = {100 * fit.r_squared:.2f} %, "
                 f"adj. {100 * fit.r_squared_adj:.2f} % (n = {fit.n_obs})")
    for r in fit.coefficients.itertuples():
        lines.append(f"  {r.term:8s} {r.coef:14.6g} (se {r.std_err:.3g}, t {r.t:7.2f}, p {r.p:.3g})")
    w = res.written
    lines += [f"map: {w['bsfc_map']}", f"fit: {w['bsfc_fit']}", f"figures: {w['bsfc_residuals']}, {w['bsfc_contour']}"]
    return lines
