"""``fmtvproc decode``: a campaign's raw recordings (or single CAN logs) into decoded tables and coast-down runs;
the work is ``fmtvproc.stages.decode``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fmtvproc.cli.output import OPTIONS, emit, progress, warn


def decode(
    inputs: Annotated[list[str] | None, typer.Argument(help="manifest.toml / campaign folder, or CAN log files")]
    = None,
    dbc: Annotated[str | None, typer.Option("--dbc", help="DBC name under configs/dbc or a .dbc path")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="build folder (default build/<campaign>)")] = None,
    csv: Annotated[bool, typer.Option("--csv", help="also write the coast-down runs as CSV")] = False,
    skip_bad: Annotated[bool, typer.Option("--skip-bad", help="skip garbled lines/records and count them")] = False,
    tests: Annotated[list[str] | None, typer.Option("--tests", help="only these test ids (repeatable)")] = None,
    period_s: Annotated[float, typer.Option("--period-s", help="time base period [s]")] = 0.1,
    untimed_period_s: Annotated[float | None, typer.Option(
        "--untimed-period-s", help="CAN log files: number the frames of candump output recorded without "
        "timestamps with this period [s]")] = None,
    all_signals: Annotated[bool, typer.Option("--all-signals", help="CAN log files: every message of the DBC to "
                                              "its own table, <out>/signals/<file>/<message>.parquet")] = False,
    channels: Annotated[str | None, typer.Option(
        "--channels", help="CAN log files: the channel map (configs/channels name or .toml path) that says which "
        "DBC signal gives each canonical channel (default: fmtv_m1078, the study truck's)")] = None,
    bus: Annotated[str | None, typer.Option(
        "--bus", help="CAN log files: the bus to decode, as the log labels it (candump: can0; ASC, BLF, TRC, MF4: "
        "1, 2 ...); default: the one bus that carries the DBC's messages")] = None,
    engine_name: Annotated[str | None, typer.Option(
        "--engine", help="CAN log files: the engine config (configs/engines) whose reference torque and friction "
        "give N·m where the log has no EC1 / EEC3 (default: the study's cat_c7, with a warning)")] = None,
):
    """Decode J1939 CAN logs, LapDAQ channels and weather into the decoded tables of docs/contract.md §4, 10 Hz by
    default, and split coast-down recordings into runs (build/<campaign>/decoded/, runs/)."""
    from fmtvproc.stages import decode as S

    done = S.run(OPTIONS.campaign, inputs, dbc=dbc, out=out, csv=csv, skip_bad=skip_bad, tests=tests,
                 period_s=period_s, untimed_period_s=untimed_period_s, all_signals=all_signals, channels=channels,
                 bus=bus, engine_name=engine_name, warn=warn, progress=progress)
    if "exported" in done:
        emit(done, [f"{r['file']}: {r['frames']} frames, {len(r['messages'])} of {r['messages_in_dbc']} messages -> "
                    f"{r['folder']}" for r in done["exported"]])
        return
    results = done["decoded"]
    lines = []
    for r in results:
        what = r.get("test", r.get("file"))
        extra = f", clock offset {r['clock_offset_s']:+.3f} s, {r['runs']} runs" if "runs" in r else ""
        lines.append(f"{what}: {r['frames']} frames -> {r['samples']} samples{extra} ({r['decoded']})")
    emit({"decoded": results}, lines)
