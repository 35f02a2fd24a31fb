"""``fmtvproc decode``: a campaign's raw recordings (or single CAN logs) into decoded tables and coast-down runs."""

from __future__ import annotations

import glob
import re
from datetime import UTC
from pathlib import Path
from typing import Annotated

import typer

from fmtvproc import artifacts, j1939
from fmtvproc.atomic import atomic_write
from fmtvproc.cli.output import OPTIONS, emit, progress, warn
from fmtvproc.config import load_engine, load_track, load_vehicle
from fmtvproc.config.channels import DEFAULT_CHANNEL_MAP, load_channel_map
from fmtvproc.decode.channel_map import plan as channel_plan
from fmtvproc.decode.lapdaq import read_lapdaq
from fmtvproc.decode.manifest import load_manifest
from fmtvproc.decode.runs import split_runs
from fmtvproc.decode.stage import add_weather, table_from_decoded
from fmtvproc.decode.weather import read_weather, test_window
from fmtvproc.errors import InputDataError, UsageError
from fmtvproc.paths import campaign_paths
from fmtvproc.progress import counted


def _expand(inputs: list[str]) -> list[Path]:
    paths = []
    for item in inputs:
        matches = sorted(glob.glob(item))
        if not matches:
            raise UsageError(f"no file matches '{item}'", hint="check the path or the glob")
        paths.extend(Path(m) for m in matches)
    return paths


def _runs_of(folder: Path, test_id: str) -> list[Path]:
    """The coast-down run files of one test (``<id>_runNN.parquet``/``.csv``), matched by name, never by a glob
    built from the id."""
    if not folder.is_dir():
        return []
    pattern = re.compile(re.escape(test_id) + r"_run\d+\.(parquet|csv)")
    return sorted(p for p in folder.iterdir() if pattern.fullmatch(p.name))


def _write_csv(table, path: Path) -> None:
    text = table.to_csv(index=False, lineterminator="\n", float_format="%.6g")
    atomic_write(path, lambda fh: fh.write(text.encode()), make_parents=True)


def _report_reading(path: Path, report, standard_frames: int = 0) -> None:
    """Warn about what the reader skipped or found out of order (docs/contract.md §5: never silently), and of the
    11-bit frames the J1939 decode does not read (``standard_frames``)."""
    for note in report.notes:
        warn(f"{path.name}: {note}")
    skipped = ", ".join(f"{n} {kind}" for n, kind in ((report.remote_frames, "remote"), (report.error_frames,
                        "error"), (report.fd_frames, "CAN FD")) if n)
    if skipped:
        warn(f"{path.name}: skipped {skipped} frame(s): the decode reads classic data frames only")
    if standard_frames:
        warn(f"{path.name}: {standard_frames} 11-bit frame(s) not decoded: J1939 is 29-bit (decode --all-signals "
             "exports a DBC's 11-bit messages)")
    if report.bad_lines_skipped:
        warn(f"{path.name}: skipped {report.bad_lines_skipped} bad line(s)/record(s), first at {report.first_bad}: "
             f"{report.first_bad_reason}")
    if report.backwards_timestamps:
        warn(f"{path.name}: {report.backwards_timestamps} timestamp(s) go backwards, first at "
             f"{report.first_backwards}, by up to {report.largest_backwards_s:.6f} s")


def _export_all(path: Path, db, build: Path, skip_bad: bool, untimed_period_s: float | None,
                chunk_frames: int | None = None, bus: str | None = None) -> dict:
    """Every message of the DBC found in one log to its own table (``fmtvproc.decode.export``), in memory bounded
    by the reader's chunk: each chunk's rows go to a spool file per message, then each table is written from its
    spool a row group at a time. The folder's tables of messages this log no longer has are removed, so none is
    stale; the spools are removed whatever happens. Each bus is decoded on its own (its rows carry its label in
    the ``bus`` column), or only ``bus``."""
    import shutil
    import tempfile

    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    from fmtvproc.canlog.read import CHUNK_FRAMES, ReadReport, iter_log
    from fmtvproc.decode import export as X

    specs = X.message_specs(db.db)
    report = ReadReport(path=str(path))
    folder = build / "signals" / path.name.split(".")[0]
    folder.parent.mkdir(parents=True, exist_ok=True)
    spool = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".spool", dir=folder.parent))
    spools: dict[str, tuple[pq.ParquetWriter, Path]] = {}  # message -> its spool's writer and file
    frames, epoch = 0, False
    try:
        for chunk in iter_log(path, skip_bad=skip_bad, report=report, untimed_period_s=untimed_period_s,
                              chunk_frames=chunk_frames or CHUNK_FRAMES):
            epoch = epoch or bool(chunk.epoch)
            for label in ([bus] if bus is not None else list(chunk.bus_counts())):
                on_bus = chunk.on_bus(label)
                frames += len(on_bus)
                for name, cols in X.decode_all(on_bus, specs).items():
                    n = len(cols[X.TIME])
                    part = pa.table({**cols, X.BUS: pa.DictionaryArray.from_arrays(np.zeros(n, np.int8), [label])})
                    if name not in spools:
                        file = spool / f"{len(spools)}.parquet"
                        spools[name] = (pq.ParquetWriter(file, part.schema, compression="none"), file)
                    spools[name][0].write_table(part)
        for writer, _ in spools.values():
            writer.close()
        if bus is not None and bus not in report.buses:
            raise InputDataError(f"no frames on bus {bus!r}; the log's buses are "
                                 f"{', '.join(repr(b) for b in report.buses)}", path=path,
                                 hint="name one of the log's buses (decode --bus LABEL)")
        _report_reading(path, report)
        sources = artifacts.source_entries([path, db.path])
        written = set()
        for spec in specs:
            if spec.name not in spools:
                continue
            spooled = pq.ParquetFile(spools[spec.name][1])
            target = artifacts.write_table_parts(
                (spooled.read_row_group(k) for k in range(spooled.num_row_groups)),
                folder / f"{spec.name}.parquet", schema="signals/1", sources=sources,
                units={**spec.units, X.TIME: "s", X.SOURCE: "", X.BUS: ""},
                config={"dbc": Path(db.path).stem, "message": spec.name},
                meta={"frame_id": spec.frame_id, "extended": spec.extended, "pgn": spec.pgn, "j1939": spec.j1939,
                      "choices": {k: {str(v): n for v, n in c.items()} for k, c in spec.choices.items()},
                      "epoch": epoch, "read": {**report.as_dict(), "path": path.name}})
            written.add(target.name)
    finally:  # a writer left open by an error is closed before its file goes (closing twice is a no-op)
        for writer, _ in spools.values():
            writer.close()
        shutil.rmtree(spool, ignore_errors=True)
    if folder.is_dir():
        for old in folder.glob("*.parquet"):
            if old.name not in written:
                old.unlink()
    return {"file": path.name, "frames": frames, "messages": sorted(spools), "messages_in_dbc": len(specs),
            "folder": str(folder)}


def _note_bus(meta: dict, counts, path: Path) -> None:
    """The decoded bus into the table's meta where the log has more than one (a one-bus log's table stays as it
    was), and a warning for the database's messages seen on other buses and not decoded."""
    if len(counts.report.buses) > 1:
        meta["bus"] = counts.bus
    others = counts.other_bus_frames
    if others:
        listed = ", ".join(f"bus {b!r}: {n:,}" for b, n in others.items())
        warn(f"{path.name}: decoded bus {counts.bus!r} only; frames of the DBC's messages on other buses were not "
             f"decoded ({listed}): name the bus with --bus (or bus = in the manifest) if that was not the one")
    elif len(counts.report.buses) > 1:
        listed = ", ".join(f"{b!r} {n:,} frames" for b, n in counts.report.buses.items())
        warn(f"{path.name}: decoded bus {counts.bus!r} of the log's buses ({listed}): the others carry none of the "
             "DBC's messages (decode --all-signals with their DBC exports them)")


#: the engine whose reference torque and friction a bare CAN log's N·m take where the log does not carry them
DEFAULT_ENGINE = "cat_c7"


def _assumed_engine(meta: dict, engine: str) -> list[str]:
    """Warnings for a bare log's brake torque taken from the default engine config, not from the log."""
    src = (meta.get("sources") or {}).get("engine_torque_nm") or {}
    what = [w for w, key in (("reference torque", "reference_from"), ("friction", "friction_from"))
            if "assumed" in str(src.get(key, ""))]
    if not what:
        return []
    return [f"engine_torque_nm takes {' and '.join(what)} from the engine config {engine} (the log carries no "
            f"{'EC1' if 'reference torque' in what else 'EEC3'}): give --engine NAME for your truck's engine"]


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
    from fmtvproc.canlog.read import ReadReport
    from fmtvproc.decode.stream import StreamCounts, decoded_chunks

    if not 0.001 <= period_s <= 10.0:
        raise UsageError(f"--period-s {period_s} is out of range", hint="use a period between 0.001 and 10 s")
    if untimed_period_s is not None and not 1e-6 <= untimed_period_s <= 10.0:
        raise UsageError(f"--untimed-period-s {untimed_period_s} is out of range",
                         hint="give the frames' period in seconds, between 1e-6 and 10")
    paths = _expand(inputs) if inputs else [campaign_paths(OPTIONS.campaign).manifest]
    manifest_paths = [p for p in paths if p.is_dir() or p.suffix == ".toml"]
    if manifest_paths and len(paths) > 1:
        raise UsageError("give one manifest, or CAN log files, not both")
    results = []
    if manifest_paths:
        if engine_name is not None:
            raise UsageError("--engine is for CAN log files", hint="a campaign's engine is its vehicle config's")
        if channels is not None:
            raise UsageError("--channels is for CAN log files", hint="a campaign names its channel map in the "
                             "manifest: channels = \"NAME\" in [campaign]")
        if bus is not None:
            raise UsageError("--bus is for CAN log files", hint="a campaign names its tests' bus in the manifest: "
                             "bus = \"LABEL\" in [campaign] or in a [[test]] table")
        manifest = load_manifest(manifest_paths[0])
        build = out or campaign_paths(str(manifest.folder)).build_dir
        db = j1939.load_database(dbc or manifest.dbc)
        plan = channel_plan(db, load_channel_map(manifest.channels or DEFAULT_CHANNEL_MAP))
        vehicle = load_vehicle(manifest.vehicle)
        engine = load_engine(vehicle.engine)
        track = load_track(manifest.track)
        selected = [t for t in manifest.tests if not tests or t.id in tests]
        if not selected:
            raise UsageError("no test of the manifest selected", hint="check the --tests ids")
        weather_cache = {}
        manifest_sha = artifacts.sha256_of(manifest.path)
        for test in counted(selected, len(selected), "decode: tests", progress):
            counts = StreamCounts(ReadReport(path=str(test.can_log)))
            chunks = decoded_chunks(test.can_log, db, skip_bad=skip_bad, counts=counts, bus=test.bus, channels=plan)
            lap = read_lapdaq(test.lapdaq, track, vane_offset_deg=manifest.vane_offset_deg) if test.lapdaq else None
            start = lap.start_utc.timestamp() if lap and lap.start_utc else None
            if start is None and test.date is not None:
                from datetime import datetime

                start = datetime(test.date.year, test.date.month, test.date.day, tzinfo=UTC).timestamp()
            res = table_from_decoded(chunks, start_epoch_s=start, lapdaq=lap, engine=engine,
                                     lap_length_m=track.lap_length_m, period_s=period_s, can_path=test.can_log,
                                     describe=plan.describe)
            start = res.meta["start_epoch_s"]  # the test's start: the LapDAQ's, or the log's first frame
            if test.weather is not None and start is not None:
                if test.weather not in weather_cache:
                    weather_cache[test.weather] = read_weather(test.weather)
                window = test_window(weather_cache[test.weather], start, start + float(res.table.time_s.iloc[-1]),
                                     path=test.weather)
                res.meta["weather_means"] = add_weather(res.table, window, start)
            report, n_frames = counts.report, counts.frames
            res.meta["read"] = {**report.as_dict(), "path": Path(report.path).name}  # the same bytes however given
            _note_bus(res.meta, counts, test.can_log)
            inputs_used = [p for p in (test.can_log, test.lapdaq, test.weather, db.path, manifest.path) if p]
            sources = artifacts.source_entries(inputs_used)
            # what every later stage needs of the manifest travels with the table, so that no stage reads
            # a campaign's manifest (or another campaign's) to learn a test's cycle, vehicle or track
            config = {"campaign": manifest.name, "vehicle": vehicle.name,
                      "dbc": Path(db.path).stem if db.path else None, "track": track.name, "test": test.id,
                      "kind": test.kind, "cycle": test.cycle,
                      "date": None if test.date is None else test.date.isoformat(),
                      "manifest_sha256": manifest_sha, **({"model": manifest.model} if manifest.model else {})}
            keys = {"campaign": manifest.name, "test": test.id}
            target = build / "decoded" / f"{test.id}.parquet"
            # the runs first and the decoded table last, so that a decoded table newer than its recordings
            # (what make looks at) means its runs are complete; runs of an earlier decode of the test go first
            for stale in _runs_of(build / "runs", test.id):
                stale.unlink()
            n_runs = 0
            if test.kind == "coastdown":
                for k, run in enumerate(split_runs(res.table), start=1):
                    run_path = build / "runs" / f"{test.id}_run{k:02d}.parquet"
                    artifacts.write_table(run, run_path, schema="decoded_run/1", sources=sources,
                                          config={**config, "run": k}, meta={"start_utc": res.meta["start_utc"]},
                                          keys=keys)
                    if csv:
                        _write_csv(run.assign(**keys, vehicle=vehicle.name, track=track.name),
                                   run_path.with_suffix(".csv"))
                    n_runs = k
            artifacts.write_table(res.table, target, schema="decoded/1", sources=sources, config=config,
                                  meta=res.meta, keys=keys)
            for w in res.warnings:
                warn(f"{test.can_log.name}: {w}")
            for w in lap.warnings if lap else ():
                warn(f"{test.lapdaq.name}: {w}")
            _report_reading(test.can_log, report, counts.standard_frames)
            results.append({"test": test.id, "frames": n_frames, "samples": len(res.table),
                            "duration_s": float(res.table.time_s.iloc[-1]),
                            "clock_offset_s": res.meta["clock_offset_s"], "runs": n_runs,
                            "bad_lines_skipped": res.meta["read"].get("bad_lines_skipped", 0),
                            "decoded": str(target)})
    else:
        if dbc is None:
            raise UsageError("CAN log files need --dbc", hint="e.g. --dbc fmtv_j1939, or give a manifest.toml")
        db = j1939.load_database(dbc)
        build = out or Path("build") / "files"
        if all_signals:
            results = [_export_all(path, db, build, skip_bad, untimed_period_s, bus=bus)
                       for path in counted(paths, len(paths), "decode: files", progress)]
            emit({"exported": results}, [f"{r['file']}: {r['frames']} frames, {len(r['messages'])} of "
                                         f"{r['messages_in_dbc']} messages -> {r['folder']}" for r in results])
            return
        engine = load_engine(engine_name or DEFAULT_ENGINE)
        plan = channel_plan(db, load_channel_map(channels or DEFAULT_CHANNEL_MAP))
        for path in counted(paths, len(paths), "decode: files", progress):
            counts = StreamCounts(ReadReport(path=str(path)))
            res = table_from_decoded(decoded_chunks(path, db, skip_bad=skip_bad, counts=counts,
                                                    untimed_period_s=untimed_period_s, bus=bus, channels=plan),
                                     start_epoch_s=None, lapdaq=None, engine=engine, lap_length_m=1.0,
                                     period_s=period_s, can_path=path, describe=plan.describe)
            report, n_frames = counts.report, counts.frames
            res.meta["read"] = {**report.as_dict(), "path": Path(report.path).name}  # the same bytes however given
            _note_bus(res.meta, counts, path)
            for w in res.warnings:
                warn(f"{path.name}: {w}")
            if engine_name is None:
                for w in _assumed_engine(res.meta, engine.name):
                    warn(f"{path.name}: {w}")
            _report_reading(path, report, counts.standard_frames)
            target = build / "decoded" / f"{path.name.split('.')[0]}.parquet"
            artifacts.write_table(res.table, target, schema="decoded/1",
                                  sources=artifacts.source_entries([path, db.path]),
                                  config={"dbc": Path(db.path).stem}, meta=res.meta)
            results.append({"file": path.name, "frames": n_frames, "samples": len(res.table),
                            "decoded": str(target)})
    lines = []
    for r in results:
        what = r.get("test", r.get("file"))
        extra = f", clock offset {r['clock_offset_s']:+.3f} s, {r['runs']} runs" if "runs" in r else ""
        lines.append(f"{what}: {r['frames']} frames -> {r['samples']} samples{extra} ({r['decoded']})")
    emit({"decoded": results}, lines)
