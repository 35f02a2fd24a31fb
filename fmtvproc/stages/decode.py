"""The decode stage (docs/contract.md §2, §4): a campaign's raw recordings, or single CAN logs, into decoded tables
and coast-down runs; or every signal of a DBC to a table per message. Moved out of ``fmtvproc decode`` (issue 20):
the command parses its options and prints what these return."""

from __future__ import annotations

import glob
import re
from collections.abc import Iterable
from datetime import UTC, datetime
from pathlib import Path

from fmtvproc import artifacts, j1939
from fmtvproc.atomic import atomic_write
from fmtvproc.config import load_engine, load_track, load_vehicle
from fmtvproc.config.channels import DEFAULT_CHANNEL_MAP, load_channel_map
from fmtvproc.decode.channel_map import plan as channel_plan
from fmtvproc.decode.lapdaq import read_lapdaq
from fmtvproc.decode.manifest import Manifest, load_manifest
from fmtvproc.decode.runs import split_runs
from fmtvproc.decode.stage import add_weather, table_from_decoded
from fmtvproc.decode.weather import read_weather, test_window
from fmtvproc.errors import InputDataError, UsageError
from fmtvproc.paths import campaign_paths
from fmtvproc.progress import Progress, counted
from fmtvproc.stages.common import Warn, ignore


def runs_of(folder: Path, test_id: str) -> list[Path]:
    """The coast-down run files of one test (``<id>_runNN.parquet``/``.csv``), matched by name, never by a glob
    built from the id."""
    if not folder.is_dir():
        return []
    pattern = re.compile(re.escape(test_id) + r"_run\d+\.(parquet|csv)")
    return sorted(p for p in folder.iterdir() if pattern.fullmatch(p.name))


def _write_csv(table, path: Path) -> None:
    text = table.to_csv(index=False, lineterminator="\n", float_format="%.6g")
    atomic_write(path, lambda fh: fh.write(text.encode()), make_parents=True)


def _report_reading(path: Path, report, warn: Warn, standard_frames: int = 0) -> None:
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


def export_log(path: Path, db, build: Path, *, skip_bad: bool = False, untimed_period_s: float | None = None,
               chunk_frames: int | None = None, bus: str | None = None, warn: Warn = ignore) -> dict:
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
        _report_reading(path, report, warn)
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


def _note_bus(meta: dict, counts, path: Path, warn: Warn) -> None:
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


def decode_campaign(manifest: str | Path | Manifest, *, out: str | Path | None = None, dbc: str | None = None,
                    tests: Iterable[str] | None = None, period_s: float = 0.1, skip_bad: bool = False,
                    csv: bool = False, warn: Warn = ignore, progress: Progress | None = None) -> list[dict]:
    """Decode a campaign's tests (all, or the ids in ``tests``) into ``out`` (default build/<campaign>):
    decoded/<id>.parquet and, for coast-downs, runs/<id>_runNN.parquet. Returns a summary row per test."""
    from fmtvproc.canlog.read import ReadReport
    from fmtvproc.decode.stream import StreamCounts, decoded_chunks

    manifest = manifest if isinstance(manifest, Manifest) else load_manifest(manifest)
    build = Path(out) if out is not None else campaign_paths(str(manifest.folder)).build_dir
    db = j1939.load_database(dbc or manifest.dbc)
    plan = channel_plan(db, load_channel_map(manifest.channels or DEFAULT_CHANNEL_MAP))
    vehicle = load_vehicle(manifest.vehicle)
    engine = load_engine(vehicle.engine)
    track = load_track(manifest.track)
    wanted = set(tests or ())
    selected = [t for t in manifest.tests if not wanted or t.id in wanted]
    if not selected:
        raise UsageError("no test of the manifest selected", hint="check the --tests ids")
    weather_cache = {}
    manifest_sha = artifacts.sha256_of(manifest.path)
    results = []
    for test in counted(selected, len(selected), "decode: tests", progress):
        counts = StreamCounts(ReadReport(path=str(test.can_log)))
        chunks = decoded_chunks(test.can_log, db, skip_bad=skip_bad, counts=counts, bus=test.bus, channels=plan)
        lap = read_lapdaq(test.lapdaq, track, vane_offset_deg=manifest.vane_offset_deg) if test.lapdaq else None
        start = lap.start_utc.timestamp() if lap and lap.start_utc else None
        if start is None and test.date is not None:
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
        _note_bus(res.meta, counts, test.can_log, warn)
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
        n_runs = _write_runs(res, build, test, vehicle.name, track.name, sources, config, keys, csv)
        artifacts.write_table(res.table, target, schema="decoded/1", sources=sources, config=config,
                              meta=res.meta, keys=keys)
        for w in res.warnings:
            warn(f"{test.can_log.name}: {w}")
        for w in lap.warnings if lap else ():
            warn(f"{test.lapdaq.name}: {w}")
        _report_reading(test.can_log, report, warn, counts.standard_frames)
        results.append({"test": test.id, "frames": n_frames, "samples": len(res.table),
                        "duration_s": float(res.table.time_s.iloc[-1]),
                        "clock_offset_s": res.meta["clock_offset_s"], "runs": n_runs,
                        "bad_lines_skipped": res.meta["read"].get("bad_lines_skipped", 0),
                        "decoded": str(target)})
    return results


def _write_runs(res, build: Path, test, vehicle: str, track: str, sources, config: dict, keys: dict,
                csv: bool) -> int:
    """A coast-down test's runs, written before its decoded table, so that a decoded table newer than its
    recordings (what make looks at) means its runs are complete; runs of an earlier decode of the test go first.
    Returns the number of runs."""
    for stale in runs_of(build / "runs", test.id):
        stale.unlink()
    n_runs = 0
    if test.kind == "coastdown":
        for k, run in enumerate(split_runs(res.table), start=1):
            run_path = build / "runs" / f"{test.id}_run{k:02d}.parquet"
            artifacts.write_table(run, run_path, schema="decoded_run/1", sources=sources,
                                  config={**config, "run": k}, meta={"start_utc": res.meta["start_utc"]}, keys=keys)
            if csv:
                _write_csv(run.assign(**keys, vehicle=vehicle, track=track), run_path.with_suffix(".csv"))
            n_runs = k
    return n_runs


def decode_logs(paths: Iterable[str | Path], *, dbc: str, out: str | Path | None = None, period_s: float = 0.1,
                skip_bad: bool = False, untimed_period_s: float | None = None, bus: str | None = None,
                channels: str | None = None, engine_name: str | None = None, warn: Warn = ignore,
                progress: Progress | None = None) -> list[dict]:
    """Decode bare CAN logs into ``out`` (default build/files)/decoded/<log>.parquet, with the channel map
    ``channels`` (default the study truck's) and the engine ``engine_name`` for N·m where the log has no EC1 or
    EEC3 (default cat_c7, with a warning). Returns a summary row per log."""
    from fmtvproc.canlog.read import ReadReport
    from fmtvproc.decode.stream import StreamCounts, decoded_chunks

    paths = [Path(p) for p in paths]
    db = j1939.load_database(dbc)
    build = Path(out) if out is not None else Path("build") / "files"
    engine = load_engine(engine_name or DEFAULT_ENGINE)
    plan = channel_plan(db, load_channel_map(channels or DEFAULT_CHANNEL_MAP))
    results = []
    for path in counted(paths, len(paths), "decode: files", progress):
        counts = StreamCounts(ReadReport(path=str(path)))
        res = table_from_decoded(decoded_chunks(path, db, skip_bad=skip_bad, counts=counts,
                                                untimed_period_s=untimed_period_s, bus=bus, channels=plan),
                                 start_epoch_s=None, lapdaq=None, engine=engine, lap_length_m=1.0,
                                 period_s=period_s, can_path=path, describe=plan.describe)
        report, n_frames = counts.report, counts.frames
        res.meta["read"] = {**report.as_dict(), "path": Path(report.path).name}  # the same bytes however given
        _note_bus(res.meta, counts, path, warn)
        for w in res.warnings:
            warn(f"{path.name}: {w}")
        if engine_name is None:
            for w in _assumed_engine(res.meta, engine.name):
                warn(f"{path.name}: {w}")
        _report_reading(path, report, warn, counts.standard_frames)
        target = build / "decoded" / f"{path.name.split('.')[0]}.parquet"
        artifacts.write_table(res.table, target, schema="decoded/1", sources=artifacts.source_entries([path, db.path]),
                              config={"dbc": Path(db.path).stem}, meta=res.meta)
        results.append({"file": path.name, "frames": n_frames, "samples": len(res.table), "decoded": str(target)})
    return results


def export_logs(paths: Iterable[str | Path], *, dbc: str, out: str | Path | None = None, skip_bad: bool = False,
                untimed_period_s: float | None = None, bus: str | None = None, warn: Warn = ignore,
                progress: Progress | None = None) -> list[dict]:
    """Every message of the DBC in each log to its own table, ``out`` (default build/files)/signals/<log>/
    <message>.parquet (``export_log``). Returns a summary row per log."""
    paths = [Path(p) for p in paths]
    db = j1939.load_database(dbc)
    build = Path(out) if out is not None else Path("build") / "files"
    return [export_log(path, db, build, skip_bad=skip_bad, untimed_period_s=untimed_period_s, bus=bus, warn=warn)
            for path in counted(paths, len(paths), "decode: files", progress)]


def _expand(inputs: list[str]) -> list[Path]:
    paths = []
    for item in inputs:
        matches = sorted(glob.glob(item))
        if not matches:
            raise UsageError(f"no file matches '{item}'", hint="check the path or the glob")
        paths.extend(Path(m) for m in matches)
    return paths


def run(campaign: str | None = None, inputs: list[str] | None = None, *, dbc: str | None = None,
        out: str | Path | None = None, csv: bool = False, skip_bad: bool = False, tests: list[str] | None = None,
        period_s: float = 0.1, untimed_period_s: float | None = None, all_signals: bool = False,
        channels: str | None = None, bus: str | None = None, engine_name: str | None = None, warn: Warn = ignore,
        progress: Progress | None = None) -> dict:
    """``fmtvproc decode``: a campaign (``inputs`` a manifest or its folder, default the ``campaign``'s manifest,
    :func:`decode_campaign`) or CAN log files with ``dbc`` (:func:`decode_logs`; every message to its own table
    with ``all_signals``, :func:`export_logs`). Returns ``{"decoded": [...]}`` or ``{"exported": [...]}``."""
    if not 0.001 <= period_s <= 10.0:
        raise UsageError(f"--period-s {period_s} is out of range", hint="use a period between 0.001 and 10 s")
    if untimed_period_s is not None and not 1e-6 <= untimed_period_s <= 10.0:
        raise UsageError(f"--untimed-period-s {untimed_period_s} is out of range",
                         hint="give the frames' period in seconds, between 1e-6 and 10")
    paths = _expand(inputs) if inputs else [campaign_paths(campaign).manifest]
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
        return {"decoded": decode_campaign(manifest_paths[0], out=out, dbc=dbc, tests=tests, period_s=period_s,
                                           skip_bad=skip_bad, csv=csv, warn=warn, progress=progress)}
    if dbc is None:
        raise UsageError("CAN log files need --dbc", hint="e.g. --dbc fmtv_j1939, or give a manifest.toml")
    if all_signals:
        return {"exported": export_logs(paths, dbc=dbc, out=out, skip_bad=skip_bad, untimed_period_s=untimed_period_s,
                                        bus=bus, warn=warn, progress=progress)}
    return {"decoded": decode_logs(paths, dbc=dbc, out=out, period_s=period_s, skip_bad=skip_bad,
                                   untimed_period_s=untimed_period_s, bus=bus, channels=channels,
                                   engine_name=engine_name, warn=warn, progress=progress)}
