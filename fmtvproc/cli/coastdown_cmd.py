"""``fmtvproc coastdown``: SAE J2263 road load from coast-down runs (study §4.2, §4.5, §6.1); the work is
``fmtvproc.stages.coastdown``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from fmtvproc.cli.output import OPTIONS, emit, warn
from fmtvproc.coastdown import CAMPAIGN


def coastdown(
    inputs: Annotated[list[str] | None,
                      typer.Argument(help="run files, Parquet or CSV (default build/<campaign>/runs)")] = None,
    vehicle: Annotated[str | None, typer.Option("--vehicle", help="vehicle config (default: the runs' own)")] = None,
    track: Annotated[str | None, typer.Option("--track", help="track config (default: the runs' own)")] = None,
    settings: Annotated[str, typer.Option("--settings", help="coast-down settings config")] = "j2263",
    use: Annotated[str, typer.Option("--use", help="road load to report: campaign, calmest or a day (YYYY-MM-DD)")]
    = CAMPAIGN,
    out: Annotated[Path | None, typer.Option("--out", help="params folder (default build/<campaign>/params)")]
    = None,
    figures: Annotated[bool, typer.Option("--figures/--no-figures",
                                          help="write the per-day PNGs (the runs, and the drag against speed)")]
    = True,
    calibration_data: Annotated[list[str] | None, typer.Option(
        "--calibration-data", help="whole decoded coast-down tests for the anemometer calibration (default: "
        "decoded/<test>.parquet beside each run folder; 'runs' to calibrate on the coasts only)")] = None,
):
    """Road load by SAE J2263: anemometer calibration, the study's filter chain per run, least-squares fits per
    run, per day and pooled, the still-air A, B, C at standard conditions, and the analytical coast-down check."""
    from fmtvproc.stages import coastdown as C

    res, written = C.run(OPTIONS.campaign, inputs, out=out, vehicle=vehicle, track=track, settings=settings,
                         use=use, figures=figures, calibration_data=calibration_data, warn=warn)
    emit(C.summary(res, written), _lines(res, written))


def _lines(res, written: dict) -> list[str]:
    rl = res.road_load
    lines = []
    cal = res.calibration
    if cal is not None:
        c = cal.calibration
        lines.append(f"anemometer: speed factor {c.speed_factor:.4f} ± {cal.speed_factor_se:.4f}, angle factor "
                     f"{c.angle_factor:.3f} ± {cal.angle_factor_se:.3f}, offset {c.angle_offset_deg:+.2f} deg "
                     f"({cal.n_points} points of the {cal.data} in {cal.n_blocks} blocks)")
    for scope, f in res.scope_fits.items():
        if f.refused:
            lines.append(f"{scope}: refused: {f.refused}")
            continue
        r = f.road_load(res.settings, res.vehicle.frontal_area_m2)
        lines.append(f"{scope}: F = {r['f0_n']:.1f} + {r['f1_n_per_kph']:.3f} V + {r['f2_n_per_kph2']:.5f} V² "
                     f"[N, km/h] (± {r['f0_se_n']:.1f}, {r['f1_se_n_per_kph']:.3f}, {r['f2_se_n_per_kph2']:.5f}); "
                     f"{f.n_runs} runs, {f.n_points} points, condition {f.condition:.0f}"
                     + ("  <- selected" if scope == res.selected else ""))
    chk = res.check
    if len(chk):
        lines.append(f"analytical check {chk.window_hi_kph.iloc[0]:g}->{chk.window_lo_kph.iloc[0]:g} km/h: mean "
                     f"|delta| {np.nanmean(np.abs(chk.delta_pct)):.2f} % at the runs' conditions, "
                     f"{np.nanmean(chk.delta_std_pct):+.2f} % mean for still air at standard conditions")
    lines.append(f"road load ({res.selected}): f0 {rl['f0_n']:.2f} N, f1 {rl['f1_n_per_kph']:.4f} N/(km/h), "
                 f"f2 {rl['f2_n_per_kph2']:.5f} N/(km/h)²")
    lines.extend(f"{k}: {v}" for k, v in written.items())
    return lines



