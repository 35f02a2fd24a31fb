"""``fmtvproc decode``: a campaign's raw recordings (or single CAN logs) into decoded tables and coast-down runs;
the work is ``fmtvproc.stages.decode``."""

from __future__ import annotations

import glob
from pathlib import Path
from typing import Annotated

import typer

from fmtvproc.cli.output import OPTIONS, emit, progress, warn
from fmtvproc.errors import UsageError
from fmtvproc.paths import campaign_paths


def _expand(inputs: list[str]) -> list[Path]:
    paths = []
    for item in inputs:
        matches = sorted(glob.glob(item))
        if not matches:
            raise UsageError(f"no file matches '{item}'", hint="check the path or the glob")
        paths.extend(Path(m) for m in matches)
    return paths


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

    if not 0.001 <= period_s <= 10.0:
        raise UsageError(f"--period-s {period_s} is out of range", hint="use a period between 0.001 and 10 s")
    if untimed_period_s is not None and not 1e-6 <= untimed_period_s <= 10.0:
        raise UsageError(f"--untimed-period-s {untimed_period_s} is out of range",
                         hint="give the frames' period in seconds, between 1e-6 and 10")
    paths = _expand(inputs) if inputs else [campaign_paths(OPTIONS.campaign).manifest]
    manifest_paths = [p for p in paths if p.is_dir() or p.suffix == ".toml"]
    if manifest_paths and len(paths) > 1:
        raise UsageError("give one manifest, or CAN log files, not both")
    if manifest_paths:
        for option, value, hint in (
                ("--engine", engine_name, "a campaign's engine is its vehicle config's"),
                ("--channels", channels, "a campaign names its channel map in the manifest: channels = \"NAME\" in "
                                         "[campaign]"),
                ("--bus", bus, "a campaign names its tests' bus in the manifest: bus = \"LABEL\" in [campaign] or "
                               "in a [[test]] table")):
            if value is not None:
                raise UsageError(f"{option} is for CAN log files", hint=hint)
        results = S.decode_campaign(manifest_paths[0], out=out, dbc=dbc, tests=tests, period_s=period_s,
                                    skip_bad=skip_bad, csv=csv, warn=warn, progress=progress)
    elif dbc is None:
        raise UsageError("CAN log files need --dbc", hint="e.g. --dbc fmtv_j1939, or give a manifest.toml")
    elif all_signals:
        results = S.export_logs(paths, dbc=dbc, out=out, skip_bad=skip_bad, untimed_period_s=untimed_period_s,
                                bus=bus, warn=warn, progress=progress)
        emit({"exported": results}, [f"{r['file']}: {r['frames']} frames, {len(r['messages'])} of "
                                     f"{r['messages_in_dbc']} messages -> {r['folder']}" for r in results])
        return
    else:
        results = S.decode_logs(paths, dbc=dbc, out=out, period_s=period_s, skip_bad=skip_bad,
                                untimed_period_s=untimed_period_s, bus=bus, channels=channels,
                                engine_name=engine_name, warn=warn, progress=progress)
    lines = []
    for r in results:
        what = r.get("test", r.get("file"))
        extra = f", clock offset {r['clock_offset_s']:+.3f} s, {r['runs']} runs" if "runs" in r else ""
        lines.append(f"{what}: {r['frames']} frames -> {r['samples']} samples{extra} ({r['decoded']})")
    emit({"decoded": results}, lines)
