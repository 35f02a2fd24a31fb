"""``fmtvproc shifts``: the shift schedule from the drive-cycle tests' requested shifts (study §4.4); the work is
``fmtvproc.stages.shifts``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fmtvproc.cli.output import OPTIONS, emit, warn


def shifts(
    inputs: Annotated[list[str] | None, typer.Argument(help="decoded tables (default build/<campaign>/decoded)")]
    = None,
    test: Annotated[list[str] | None, typer.Option("--test", help="only these test ids (repeatable)")] = None,
    transmission: Annotated[str | None, typer.Option("--transmission", help="gearbox config (default: the "
                                                     "vehicle's)")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="params folder (default build/<campaign>/params)")]
    = None,
    model: Annotated[str | None, typer.Option("--model", help="model for the gear comparison (Figure 29; default: "
                                              "the manifest's, or the one model of the campaign's vehicle)")] = None,
):
    """Extract the shift schedule (study §4.4): requested shifts per gear pair, the mean speed after removing the
    request latency, skipped pairs, the order check, and whether the schedule depends on load."""
    from fmtvproc.stages import shifts as S

    stage = S.run(OPTIONS.campaign, inputs, out=out, tests=test, transmission=transmission, model=model, warn=warn)
    emit(S.summary(stage), _lines(stage))


def _lines(stage) -> list[str]:
    """What ``fmtvproc shifts`` prints of the stage's result."""
    result = stage.result
    lines = [f"{len(result.events)} requested shifts in {len(stage.tests.used)} tests; request latency "
             f"{result.latency_s:.3f} s (estimated)", "shift event  speed [km/h]  median  std   n"]
    for r in result.table.itertuples():
        lines.append(f"{r.direction:>4} {r.from_gear}-{r.to_gear}     {r.speed_kph:8.2f}  {r.median_kph:6.2f} "
                     f"{r.std_kph:5.2f} {r.count:4d}")
    lines.append("skipped: " + (", ".join(result.skipped) or "none"))
    lines.append("order check: " + ("; ".join(result.order_problems) or "ordered"))
    lines.append("schedule is " + ("speed-based (no load slope matters)" if result.speed_based
                                   else "LOAD-DEPENDENT: shift speed rises with torque/pedal (see slopes)"))
    tm = result.timing
    lines.append(f"shift timing: the gearbox shifts {tm.delay_s:.2f} s after passing its speed (request latency less "
                 f"a decode lag of {tm.decode_lag_s:.3f} s, {tm.onset_events} upshifts), a shift takes "
                 f"{tm.duration_s:.2f} s ({tm.completion_events} shifts); the simulator takes both" if tm else
                 "shift timing: too few upshifts in lock-up to read it; models keep their own")
    lines.append(f"simulated gear with this schedule agrees with the measured one on {100 * stage.gear_agreement:.1f} "
                 f"% of the moving samples of {stage.compared_test}")
    lines.append(f"schedule: {stage.written['shift_schedule']}")
    return lines
