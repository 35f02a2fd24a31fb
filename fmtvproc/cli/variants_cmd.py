"""``fmtvproc variants``: the transmission-variant study (study §7, Figures 42-52) with uncertainty bands and the
readings of the study's own tables; the work is ``fmtvproc.stages.variants``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fmtvproc.cli.inputs import CorrelatedOption, FittedOption, ParamsOption, WorkersOption
from fmtvproc.cli.output import OPTIONS, emit, progress, warn


def variants(
    study: Annotated[str, typer.Option("--study", help="variant study config (configs/variants) or .toml path")]
    = "study_s7",
    cycles: Annotated[list[str] | None, typer.Option("--cycle", help="cycles to compare on (repeatable; default "
                                                     "the study's)")] = None,
    draws: Annotated[int | None, typer.Option("--draws", help="parameter draws for the uncertainty band (0: none; "
                                              "default the study's)")] = None,
    fitted: FittedOption = True,
    params: ParamsOption = None,
    correlated: CorrelatedOption = True,
    gap: Annotated[Path | None, typer.Option("--gap", help="the gap stage's folder (default: gap/ beside the "
                                             "parameters' folder, build/<campaign>/gap)")] = None,
    workers: WorkersOption = 2,
    out: Annotated[Path | None, typer.Option("--out", help="output folder (default build/<campaign>/sim)")] = None,
):
    """Run the study's transmission variants (study §7): optimize the schedules the study optimizes, then compare
    every variant on every cycle against the baseline (fuel, Δ, fuel-mass reduction, mi/gal gain) with a paired
    uncertainty band from the fitted parameters, and run the readings of the study's printed tables."""
    from fmtvproc.stages.variants import run

    summary = run(OPTIONS.campaign, out=out, study=study, cycles=cycles, draws=draws, fitted=fitted, params=params,
                  correlated=correlated, gap=gap, workers=workers, warn=warn, progress=progress)
    emit(summary, _lines(summary))


def _lines(summary: dict) -> list[str]:
    """What ``fmtvproc variants`` prints of the stage's summary."""
    import pandas as pd

    table, sensitivity = pd.DataFrame(summary["table"]), pd.DataFrame(summary["sensitivity"])
    readings, baseline, folder = pd.DataFrame(summary["readings"]), summary["baseline"], summary["folder"]
    lines = [f"model: {summary['model']}"]
    for cname, t in table.groupby("cycle", sort=False):
        lines.append(f"{cname}: against {baseline} ({t[t.variant == baseline].fuel_g.iloc[0]:.1f} g)")
        lines.append(f"  {'variant':12s} {'fuel g':>8s} {'Δ g':>8s} {'reduction %':>12s} {'band %':>15s} "
                     f"{'mi/gal':>7s} {'gain %':>7s} {'study %':>8s}")
        for r in t.itertuples():
            band = (f"{r.reduction_lo_pct:6.2f}..{r.reduction_hi_pct:6.2f}" if r.reduction_lo_pct == r.reduction_lo_pct
                    else "")
            study_pct = f"{r.study_reduction_pct:8.2f}" if r.study_reduction_pct == r.study_reduction_pct else ""
            lines.append(f"  {r.variant:12s} {r.fuel_g:8.1f} {r.delta_g:8.1f} {r.reduction_pct:12.2f} {band:>15s} "
                         f"{r.fuel_economy_mpg:7.2f} {r.mpg_gain_pct:7.2f} {study_pct}")
    for vname, t in sensitivity.groupby("variant", sort=False) if len(sensitivity) else ():
        lines.append(f"assumptions alone, {vname} on {summary['optimize_cycle']} (reduction at the 2.5 / 97.5 % value; "
                     "σ of it alone to reach the study's figure):")
        for r in t.itertuples():
            lines.append(f"  {r.label:62s} {r.reduction_at_low_pct:6.2f} / {r.reduction_at_high_pct:6.2f} %  "
                         f"swing {r.swing_pct:5.2f}  {r.sigmas_to_study:+6.1f} σ")
    for r in readings.itertuples():
        lines.append(f"reading {r.reading} {r.schedule} at {r.value}: printed rpm max error "
                     f"{r.printed_rpm_max_error_pct:.3f} %, fuel {r.fuel_g:.1f} g ({r.reduction_pct:.2f} %, study "
                     f"{r.study_reduction_pct:.2f} %), distance {r.distance_vs_baseline_pct:+.1f} % of the baseline's")
    lines.append(f"artifacts: {folder}")
    return lines
