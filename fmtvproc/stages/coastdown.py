"""The coast-down stage (SAE J2263, study §4.2, §4.5, §6.1): the road load from a campaign's coast-down runs, with
the anemometer calibration and the analytical check. Moved out of ``fmtvproc coastdown`` (issue 20): the command
finds the files and the folder and prints what :func:`run_coastdown` returns."""

from __future__ import annotations

import glob
import re
from pathlib import Path

import numpy as np

from fmtvproc import artifacts
from fmtvproc.coastdown import stage as S
from fmtvproc.coastdown.fit import VehicleMass
from fmtvproc.coastdown.run import RunInput
from fmtvproc.config import load_coastdown_settings, load_track, load_vehicle
from fmtvproc.errors import FmtvprocError, UsageError
from fmtvproc.paths import campaign_paths
from fmtvproc.stages.common import Warn, changed_options, ignore, inputs_of

RUN_NAME = re.compile(r"^(?P<test>.+)_run(?P<run>\d+)$")
TEST_DATE = re.compile(r"^(?P<m>\d\d)(?P<d>\d\d)(?P<y>\d\d)_")  # MMDDYY_NNNN, as in the study


def _day(test: str, meta: dict) -> str:
    start = str(meta.get("start_utc") or "")
    if len(start) >= 10 and start[4] == "-":
        return start[:10]
    m = TEST_DATE.match(test)
    return f"20{m['y']}-{m['m']}-{m['d']}" if m else test


def read_run(path: Path) -> tuple[RunInput, dict]:
    """A run file (Parquet from decode, or CSV with the same header) and its config metadata."""
    art = artifacts.read_table(path, required=("time_s", "vehicle_speed_kph"))
    config = dict(art.config)
    if art.schema == "csv":  # a CSV run carries its campaign, test, vehicle and track as constant columns
        for key in ("campaign", "test", "vehicle", "track"):
            if key in art.table and art.table[key].nunique() == 1:
                config[key] = str(art.table[key].iloc[0])
    stem = path.name.split(".")[0]
    m = RUN_NAME.match(stem)
    test = str(config.get("test") or (m["test"] if m else stem))
    run = int(config.get("run") or (int(m["run"]) if m else 0))
    return RunInput(name=path.name, test=test, run=run, day=_day(test, dict(art.meta)), table=art.table), config


def _session_files(given: list[str] | None, run_files: list[Path], runs: list[RunInput]) -> list[Path]:
    """The whole decoded tests the calibration reads: the given globs, none for 'runs', or by default each run's
    test in the ``decoded`` folder beside its run folder, where it exists."""
    if given == ["runs"]:
        return []
    if given:
        found = [Path(f) for item in given for f in sorted(glob.glob(item))]
        if not found:
            raise UsageError(f"no decoded test matches --calibration-data {' '.join(given)}",
                             hint="give decoded/<test>.parquet files, or 'runs' to calibrate on the coasts only")
        return list(dict.fromkeys(found))
    out = []
    for f, r in zip(run_files, runs, strict=True):
        cand = f.parent.parent / "decoded" / f"{r.test}.parquet"
        if cand.is_file() and cand not in out:
            out.append(cand)
    return out


def read_runs(files: list[Path], warn: Warn = ignore) -> tuple[list[RunInput], list[Path], dict, list[dict]]:
    """The run files that read (one bad file does not stop the others: it is warned about and kept as
    unreadable, name -> why): (runs, their files, unreadable, their configs)."""
    runs, run_files, unreadable, configs = [], [], {}, []
    for f in files:
        try:
            run, cfg = read_run(f)
            runs.append(run)
            run_files.append(f)
            configs.append(cfg)
        except FmtvprocError as exc:  # one bad file does not stop the others
            warn(exc.message())
            unreadable[f.name] = exc.what
    return runs, run_files, unreadable, configs


def run_coastdown(files: list[Path], *, folder: Path, campaign: str | None, vehicle: str | None = None,
                  track: str | None = None, settings: str = "j2263", use: str = S.CAMPAIGN, figures: bool = True,
                  calibration_data: list[str] | None = None, warn: Warn = ignore,
                  read: tuple | None = None) -> tuple[S.CoastdownResult, dict]:
    """Road load by SAE J2263 from the run files ``files`` into ``folder`` (the params folder), for the
    campaign named ``campaign`` (the tables' key column); the vehicle and track the runs name unless given.
    ``read``: what :func:`read_runs` gave for ``files``, if the caller read them already. Returns the result
    and the artifacts written (name -> path)."""
    runs, run_files, unreadable, configs = read if read is not None else read_runs(files, warn)
    cfg = next((c for c in configs if c.get("vehicle")), {})
    vehicle_ref = vehicle or cfg.get("vehicle")
    track_ref = track or cfg.get("track")
    if vehicle_ref is None or track_ref is None:
        raise UsageError("the runs do not name their vehicle and track", hint="give --vehicle and --track")
    veh = load_vehicle(vehicle_ref)
    trk = load_track(track_ref)
    cfg_settings = load_coastdown_settings(settings)
    mass = VehicleMass(mass_kg=veh.test_mass_kg, effective_mass_kg=veh.effective_mass_kg,
                       frontal_area_m2=veh.frontal_area_m2)
    session_files = _session_files(calibration_data, run_files, runs)
    sessions = []
    for f in session_files:
        try:
            sessions.append(read_run(f)[0])
        except FmtvprocError as exc:
            warn(exc.message() + " (the anemometer calibration goes on without it)")
    res = S.analyse(runs, vehicle=mass, track=trk, settings=cfg_settings, select=use, unreadable=unreadable,
                    sessions=sessions or None)
    used = [f for f in files if f.name not in res.rejected]
    if sessions and res.calibration is not None and res.calibration.data == "sessions":
        used += [f for f in session_files if f not in used]
    sources = artifacts.source_entries(used)
    config = {"vehicle": veh.name, "track": trk.name, "settings": cfg_settings.name, "aero": cfg_settings.aero,
              "use": res.selected}
    tables = {"roadload_runs": (S.runs_table(res), "roadload_runs/1"),
              "roadload": (S.roadload_table(res), "roadload/1"),
              "anemometer": (S.anemometer_table(res), "anemometer/1"),
              "coastdown_check": (res.check, "coastdown_check/1")}
    # the figures before the tables: make's targets are the tables, so a step stopped in between is redone
    if figures:
        from fmtvproc import plots

        fig_dir = folder / "coastdown"
        drawn = set()
        for day in res.conditions:
            drawn.add(plots.coastdown_runs(res, day, fig_dir / f"runs_{day}.png").name)
            drawn.add(plots.coastdown_day(res, day, fig_dir / f"drag_{day}.png").name)
            traces = S.check_traces(res, day)
            if traces:
                drawn.add(plots.coastdown_check(traces, day, fig_dir / f"check_{day}.png").name)
        for old in fig_dir.glob("*.png"):  # the stage's own figures of another run set are stale
            if old.name not in drawn and re.fullmatch(r"(runs_|drag_|check_).*\.png|.*_run\d+\.png", old.name):
                old.unlink()
    written = {}
    for name, (table, schema) in tables.items():
        written[name] = artifacts.write_table(table, folder / f"{name}.parquet", schema=schema, sources=sources,
                                              config=config, meta={"notes": res.notes},
                                              keys={"campaign": campaign})
    for n in res.notes:
        warn(n)
    for p in res.prepared:
        for n in p.notes:
            warn(f"{p.source.name}: {n}")
    for name, why in res.rejected.items():
        warn(f"{name}: rejected: {why}")
    return res, written


def summary(res: S.CoastdownResult, written: dict) -> dict:
    rl = res.road_load
    cal = res.calibration
    chk = res.check
    return {"selected": res.selected, "road_load": rl,
            "anemometer": None if cal is None else {
                "speed_factor": cal.calibration.speed_factor, "speed_factor_se": cal.speed_factor_se,
                "angle_factor": cal.calibration.angle_factor, "angle_factor_se": cal.angle_factor_se,
                "angle_offset_deg": cal.calibration.angle_offset_deg, "data": cal.data, "points": cal.n_points},
            "runs_accepted": len(res.prepared) - sum(1 for p in res.prepared if p.source.name in res.rejected),
            "rejected": res.rejected,
            "check_mean_abs_delta_pct": float(np.nanmean(np.abs(chk["delta_pct"]))) if len(chk) else None,
            "artifacts": {k: str(v) for k, v in written.items()}}


def run(campaign: str | None = None, inputs: list[str] | None = None, *, out: Path | None = None,
        vehicle: str | None = None, track: str | None = None, settings: str = "j2263", use: str = S.CAMPAIGN,
        figures: bool = True, calibration_data: list[str] | None = None,
        warn: Warn = ignore) -> tuple[S.CoastdownResult, dict]:
    """``fmtvproc coastdown``: the run files the ``inputs`` patterns name (default: the ``campaign``'s runs/) into
    ``out`` (default: their build folder's params/, refused for some of its runs or other settings than the
    pipeline's). Returns the result and the artifacts written (name -> path)."""
    items = inputs or [str(campaign_paths(campaign).stage_dir("runs") / "*.parquet")]
    files = []
    for item in items:
        found = sorted(glob.glob(item))
        if not found and Path(item).is_file():
            found = [item]
        files.extend(Path(f) for f in found)
    if not files:
        raise UsageError("no coast-down run file found", hint="run fmtvproc decode on the campaign, or give run files")
    given = inputs_of(files, "runs")
    folder = given.output(out, "params", option=changed_options(
        ("--vehicle", vehicle is not None), ("--track", track is not None), ("--settings", settings != "j2263"),
        ("--use", use != S.CAMPAIGN), ("--calibration-data", calibration_data is not None)))
    read = read_runs(files, warn)
    return run_coastdown(files, folder=folder, campaign=given.campaign(read[3], read[1], folder), vehicle=vehicle,
                         track=track, settings=settings, use=use, figures=figures, calibration_data=calibration_data,
                         warn=warn, read=read)
