"""``fmtvproc gap``: where the model and the truck disagree, the missing effect that explains it, and the gap
before and after adding it (study §6.4); the work is ``fmtvproc.stages.gap``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fmtvproc.cli.inputs import FittedOption, ParamsOption, WorkersOption
from fmtvproc.cli.output import OPTIONS, emit, progress, warn


def gap(
    inputs: Annotated[list[str] | None, typer.Argument(help="decoded drive-cycle tables (default "
                                                       "build/<campaign>/decoded)")] = None,
    model: Annotated[str | None, typer.Option("--model", help="the analysis model (configs/models; default: the "
                                              "manifest's, or the one model of the campaign's vehicle)")] = None,
    cycle: Annotated[str | None, typer.Option("--cycle", help="the cycle of tests whose decoded table names "
                                              "none (decoded from CAN log files)")] = None,
    fitted: FittedOption = True,
    params: ParamsOption = None,
    track: Annotated[str | None, typer.Option("--track", help="track config for the grade candidate (default: "
                                              "the decoded tables' own)")] = None,
    workers: WorkersOption = 2,
    out: Annotated[Path | None, typer.Option("--out", help="output folder (default build/<campaign>/gap)")] = None,
):
    """Simulate every drive-cycle test at its own conditions, localize where the model and the truck disagree,
    name the missing effect (screened, confirmed by re-simulation, accepted only if significant under
    autocorrelation, better on held-out blocks and winning a block bootstrap), add it, repeat."""
    from fmtvproc.stages import gap as S

    summary = S.run(OPTIONS.campaign, inputs, out=out, model=model, cycle=cycle, fitted=fitted, params=params,
                    track=track, workers=workers, warn=warn, progress=progress)
    emit(summary, _lines(summary, fitted))


def _lines(summary: dict, fitted: bool) -> list[str]:
    """What ``fmtvproc gap`` prints of the stage's summary."""
    box, converter, primary = summary["transmission"], summary["converter"], summary["primary_cycle"]
    before, after, wins, accepted = summary["gap_before"], summary["gap_after"], summary["windows"], \
        summary["accepted"]
    model_path, folder = summary["model_config"], summary["folder"]
    lines = [f"converter: the converter stage's curve on {box}" if converter == "fitted" else
             f"converter: the configs' curve on {box}" + (" (no converter stage result for it)" if fitted else
                                                          " (--no-fitted)")]
    for c, b in before.items():
        a = after[c]
        lines.append(f"{c} ({b['tests']} tests): measured {b['fuel_measured_g']:.1f} g, model {b['fuel_model_g']:.1f}"
                     f" g ({b['fuel_gap_pct']:+.2f} %) -> {a['fuel_model_g']:.1f} g ({a['fuel_gap_pct']:+.2f} %); "
                     f"torque RMSE {b['torque_rmse_nm']:.1f} -> {a['torque_rmse_nm']:.1f} N·m, fuel rate RMSE "
                     f"{b['fuel_rate_rmse_kgph']:.2f} -> {a['fuel_rate_rmse_kgph']:.2f} kg/h")
    for w in wins:
        lines.append(f"  window {w['start_s']:.0f}-{w['end_s']:.0f} s: fuel residual "
                     f"{w['fuel_residual_kgph']:+.2f} kg/h ({w['fuel_gap_g']:+.1f} g), torque "
                     f"{w['torque_residual_nm']:+.1f} N·m, mean speed {w['mean_speed_kph']:.0f} km/h, "
                     f"gear {w['main_gear']}")
    if accepted:
        for a in accepted:
            iv = "; ".join(f"{k} {lo:.4g}..{hi:.4g}" for k, (lo, hi) in a["interval"].items())
            lines.append(f"accepted {a['effect']} ({', '.join(f'{k}={v:.4g}' for k, v in a['params'].items())}; "
                         f"95 % {iv}; win rate {a['win_rate']:.2f}; its measure {a['measure']} shrinks "
                         f"{a['shrink_pct']:.0f} %)")
        lines.append(f"model with the accepted effects: {model_path}")
    else:
        lines.append("no missing effect found")
    for a in summary["anomalies"]:
        lines.append(f"test {a['test']}: a load of its own, {a['size_n']:+.0f} N at the wheels against the other tests "
                     "(a dragging brake, a load switched on): left out of the search, its gap shown with the others")
    level = summary["road_load_level"]
    if level:
        lines.append(f"rolling resistance at the tests' conditions, after the effects: {level['level_pct']:+.2f} % "
                     f"(95 % {level['interval_pct'][0]:+.2f}..{level['interval_pct'][1]:+.2f}; z {level['z']:.1f}): "
                     + ("taken into the comparison after" if level["applied"] else
                        f"not taken in ({level['not_applied_why']})"))
    left = summary["unexplained"]
    if left.get("unexplained"):
        shape = left["shapes"].get(left["signature"], {})
        size = f", size {shape['size']:+.3g}" if shape else ""
        lines.append(f"unexplained: {left['fuel_gap_g']:+.1f} g ({left['fuel_gap_pct']:+.2f} %, model − measured) "
                     f"of {primary} fuel is left after the accepted effects; its torque signature is "
                     f"{left['signature']}{size} ({left['signature_meaning']})")
    lines.append(f"artifacts: {folder}")
    return lines
