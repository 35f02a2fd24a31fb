"""The gap stage (study §6.4, docs/gap.md): every drive-cycle test simulated at its own conditions, where the model
and the truck disagree, the missing effects that explain it, the model with them. Moved out of ``fmtvproc gap``
(issue 20): the command resolves the campaign's folders and model and prints what :func:`run_gap` returns."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pandas as pd

from fmtvproc import artifacts, plots, toml_out
from fmtvproc import gap as G
from fmtvproc.atomic import atomic_write
from fmtvproc.config import load_cycle, load_track
from fmtvproc.errors import FmtvprocError, InputDataError, NoResultError, UsageError
from fmtvproc.paths import campaign_paths
from fmtvproc.progress import Progress
from fmtvproc.sim import effects as E
from fmtvproc.sim.model import load_sim_model
from fmtvproc.stages.common import (
    FileErrors,
    Warn,
    analysis_model,
    changed_options,
    fitted_inputs,
    ignore,
    one_campaign,
    stage_inputs,
)


def _sig(x: float, digits: int) -> float:
    return float(f"{x:.{digits}g}")


def _effect_table(a: G.Accepted, track_path: Path | None, model_p) -> dict:
    """The ``[effects.<name>]`` table of an accepted effect, with where it comes from."""
    p = a.params
    out: dict = {"source": f"fmtvproc gap: accepted in round {a.round}, win rate {a.win_rate:.2f}, its measure "
                           f"shrinks {a.shrink_pct:.0f} %"}
    if a.name == "grade":  # the track beside this file; the gap sets each test's own start on the lap
        out |= {"track": track_path.name, "start_lap_distance_m": 0.0}
    elif a.name == "head_wind":
        out["speed_kph"] = _sig(p["speed_kph"], 4)
    elif a.name == "accessory":
        out["power_kw"] = _sig(p["power_kw"], 4)
    elif a.name == "payload":
        out["mass_kg"] = _sig(p["mass_kg"], 5)
    elif a.name == "rr_warmup":
        out |= {"amplitude": _sig(p["amplitude"], 4), "distance_constant_m": _sig(p["distance_constant_m"], 5)}
    elif a.name == "speed_limiter":
        out["limit_kph"] = _sig(p["limit_kph"], 4)
    elif a.name == "fuel_meter_lag":
        out["time_constant_s"] = _sig(p["time_constant_s"], 4)
    elif a.name == "overrun_fuel_cutoff":
        if math.isfinite(p["min_rpm"]):
            out |= {"enabled": True, "min_rpm": _sig(p["min_rpm"], 5), "delay_s": _sig(p["delay_s"], 3)}
        else:
            out["enabled"] = False
        out["overrun_kgph"] = _sig(p["overrun_kgph"], 4)
    elif a.name == "tc_lockup":  # 0: always locked, -1: never
        speeds = E.lockup_at(model_p, p["lockup_kph"]).lockup_kph
        out["lockup_kph"] = [_sig(v, 4) if math.isfinite(v) else -1.0 for v in speeds]
    elif a.name == "shift_inertia":  # the kinematic solver's share; the dynamic solver keeps 1
        out["share"] = _sig(1.0 - p["dissipated"], 4)
    return out


def _write_model(model, accepted: list, track, folder: Path, model_p) -> Path:
    """A new model config: the analysis model's with the accepted effects added, an effect it already sets
    replaced by what the gap found (never an edit of it); with an accepted grade, a track config beside it with
    the climb the gap found. Both are the originals' TOML, parsed and written again (their values keep their
    sources; the comments of the original files are not carried)."""
    name = f"{model.name}_gap"
    data = tomllib.loads(model.path.read_text(encoding="utf-8"))
    data["name"] = name
    track_path = None
    grade = next((a for a in accepted if a.name == "grade"), None)
    if grade is not None:
        track_path = folder / f"{track.name}_gap.toml"
        tdata = tomllib.loads(track.path.read_text(encoding="utf-8"))
        tdata["name"] = f"{track.name}_gap"
        tdata.setdefault("layout", {})["curve_slope_run_per_rise"] = round(1.0 / grade.params["curve_grade"], 1)
        ttext = toml_out.dumps(tdata, f"{track.path.name} with the climb of its curves that fmtvproc gap found "
                                      f"(accepted in round {grade.round})", inline_key="value")
        atomic_write(track_path, lambda fh: fh.write(ttext.encode()), make_parents=True)
    effects = data.setdefault("effects", {})
    for a in accepted:
        effects.pop(a.name, None)
        effects[a.name] = _effect_table(a, track_path, model_p)
    text = toml_out.dumps(data, f"{model.path.name} with the effects fmtvproc gap accepted (on the campaign's "
                                f"fitted parameters)", inline_key="value")
    path = folder / f"{name}.toml"
    atomic_write(path, lambda fh: fh.write(text.encode()), make_parents=True)
    return path


def read_tests(files: list[Path], cycle: str | None, warn: Warn = ignore
               ) -> tuple[list, list[Path], list[str], list[dict]]:
    """The drive-cycle tests among decoded tables, each aligned on the cycle its decoded table names (the one its
    manifest gave at decode; ``cycle`` for tables decoded from bare CAN logs): the measured tests, their files,
    the alignment notes and the tables' configs. Unreadable tables are warned about and skipped."""
    tests, used, notes, configs, skipped = [], [], [], [], FileErrors(warn)
    for f in files:
        try:
            art = artifacts.read_table(f, schema="decoded", required=["time_s", "vehicle_speed_kph"])
            if art.config.get("kind", "drive_cycle") != "drive_cycle":
                continue
            test_id = art.config.get("test", f.stem)
            cname = art.config.get("cycle") or cycle
            if cname is None:
                raise InputDataError(f"the decoded table names no cycle for test {test_id}", path=f,
                                     hint="give --cycle (tables decoded from bare CAN logs name none)")
            m, n = G.from_decoded(art.table, test_id, load_cycle(cname))
        except FmtvprocError as exc:
            skipped.add(exc, f)
            continue
        tests.append(m)
        notes += n
        used.append(f)
        configs.append(art.config)
    skipped.report(used)
    if not tests:
        raise NoResultError("no usable drive-cycle test", hint="give decoded drive-cycle tables")
    return tests, used, notes, configs


def run_gap(files: list[Path], *, folder: Path, model: str, track: str, params_dir: Path, cycle: str | None = None,
            fitted: bool = True, workers: int = 2, warn: Warn = ignore, progress: Progress | None = None,
            read: tuple | None = None) -> dict:
    """The gap of the decoded drive-cycle tables ``files`` against the analysis model ``model`` (a configs/models
    name or path) on the campaign's fitted parameters in ``params_dir`` (when ``fitted``), with the grade
    candidate on ``track``; its artifacts, figures and model config in ``folder``. ``read``: what
    :func:`read_tests` gave for ``files``, if the caller read them already. Returns the summary the command
    prints."""
    progress = progress or ignore
    tests, used, notes, _ = read if read is not None else read_tests(files, cycle, warn)
    sim_model = load_sim_model(model)
    trk = load_track(track)
    # the converter stage's curve where it ran on this gearbox, else the configs' (docs/converter.md)
    campaign, measured_sched, sources = fitted_inputs(params_dir, fitted, warn)
    p = sim_model.params()
    box = sim_model.parts.transmission.name
    conv = campaign.converter if campaign else None
    converter = "fitted" if conv is not None and conv.transmission == box else "configs"
    p = campaign.apply(p, transmission=box) if campaign else p
    if box in measured_sched:
        p = measured_sched[box].apply(p)
    else:
        warn(f"no measured schedule for {box}: the model's own schedule is used")
    for n in notes:
        warn(n)
    progress(f"{len(tests)} tests; screening {len(G.library(trk))} candidate effects")
    rep = G.analyse(p, tests, sim_model.driver, sim_model.time_step_s, sim_model.fuel.density_kg_per_l, trk,
                    progress=progress, workers=workers)
    src = artifacts.source_entries([*used, *sources, sim_model.path])
    config = {"model": sim_model.name, "fitted": fitted, "converter": converter,
              "primary_cycle": rep.primary_cycle,
              "settings": G.GapSettings().__dict__}
    accepted = [a.as_dict() for a in rep.search.accepted]
    cand = rep.search.candidates.copy()
    if not cand.empty:
        cand["params"] = cand["params"].map(lambda d: ", ".join(f"{k}={v:.4g}" for k, v in d.items()))
    acc_table = pd.DataFrame([{"effect": a["effect"], "measure": a["measure"], "round": a["round"],
                               "win_rate": a["win_rate"], "shrink_pct": a["shrink_pct"],
                               "params": ", ".join(f"{k}={v:.4g}" for k, v in a["params"].items()),
                               "interval": ", ".join(f"{k}=[{lo:.4g}, {hi:.4g}]" for k, (lo, hi)
                                                     in a["interval"].items())} for a in accepted],
                             columns=["effect", "measure", "round", "win_rate", "shrink_pct", "params", "interval"])
    per_test = pd.concat([rep.before.assign(model="before"), rep.after.assign(model="after")], ignore_index=True)
    regions = pd.concat([rep.regions_before.assign(model="before"), rep.regions_after.assign(model="after")],
                        ignore_index=True)
    # the figure and the model config before the tables: make's targets are the tables, so a step stopped in
    # between is redone
    primary = [m for m in tests if m.cycle.name == rep.primary_cycle]
    figure = plots.gap_cumulative_fuel(primary, rep.traces_before, rep.traces_after,
                                       rep.windows[rep.windows.cycle == rep.primary_cycle],
                                       f"{sim_model.name} against {len(primary)} tests over {rep.primary_cycle}",
                                       folder / "cumulative_fuel.png")
    cycle_fuel_g = float(rep.before.loc[rep.before.cycle == rep.primary_cycle, "fuel_measured_g"].sum())
    plots.gap_regions(regions, rep.primary_cycle, cycle_fuel_g, f"{sim_model.name} over {rep.primary_cycle}: where "
                      f"the fuel gap lies ({len(primary)} tests, {cycle_fuel_g:.0f} g measured)",
                      folder / "regions.png")
    plots.cycle_alignment(primary, f"{rep.primary_cycle}: the cycle and each test's speed from the start found in "
                          "its data (cross-correlation)", folder / "cycle_alignment.png")
    first = primary[0]
    plots.gap_engine_traces(first, rep.traces_after[first.test], rep.traces_after[(first.test, "dynamic")],
                            f"{first.test} over {rep.primary_cycle}: engine speed and torque, the truck against "
                            f"{sim_model.name} with the accepted effects", folder / "engine_traces.png")
    model_path = _write_model(sim_model, rep.search.accepted, trk, folder, p) if rep.search.accepted else None
    written = [
        artifacts.write_table(cand, folder / "candidates.parquet", schema="gap_candidates/1", sources=src,
                              config=config),
        artifacts.write_table(acc_table, folder / "accepted.parquet", schema="gap_accepted/1", sources=src,
                              config=config, meta={"accepted": accepted, "unexplained": rep.unexplained,
                                                   "anomalies": rep.anomalies,
                                                   "road_load_level": rep.road_load_level}),
        artifacts.write_table(per_test, folder / "gap_per_test.parquet", schema="gap_per_test/1", sources=src,
                              config=config),
        artifacts.write_table(regions, folder / "regions.parquet", schema="gap_regions/1", sources=src,
                              config=config),
        artifacts.write_table(rep.windows, folder / "windows.parquet", schema="gap_windows/1", sources=src,
                              config=config),
    ]
    before, after = rep.summary(rep.before), rep.summary(rep.after)
    wins = rep.windows[rep.windows.significant].to_dict(orient="records")
    summary = {"accepted": accepted, "gap_before": before, "gap_after": after, "windows": wins,
               "unexplained": rep.unexplained, "anomalies": rep.anomalies, "road_load_level": rep.road_load_level,
               "model_config": str(model_path) if model_path else None,
               "artifacts": [str(w) for w in written], "figure": str(figure)}
    summary.update(converter=converter, transmission=box, primary_cycle=rep.primary_cycle, folder=str(folder))
    if any(math.isnan(v) for c in before.values() for v in c.values() if isinstance(v, float)):
        warn("some gap figures are missing (a channel the measure needs is absent)")
    return summary


def run(campaign: str | None = None, inputs: list[str] | None = None, *, out: Path | None = None,
        model: str | None = None, cycle: str | None = None, fitted: bool = True, params: Path | None = None,
        track: str | None = None, workers: int = 2, warn: Warn = ignore, progress: Progress | None = None) -> dict:
    """``fmtvproc gap``: the tables the ``inputs`` patterns name (default: the ``campaign``'s decoded tables)
    against ``model`` (default: the campaign's analysis model), on the fitted parameters in ``params`` (default:
    the tables' build folder's params/), into ``out`` (default: their build folder's gap/, refused for some of its
    tables or other settings than the pipeline's). Returns the summary the command prints."""
    if workers < 1:
        raise UsageError(f"--workers must be at least 1, got {workers}", hint="give 1 or 2")
    given = stage_inputs(inputs, campaign_paths(campaign))
    read = read_tests(given.files, cycle, warn)
    identity = one_campaign(read[3], read[1])
    model, other_model = analysis_model(model, identity)
    folder = given.output(out, "gap", option=changed_options(
        ("--no-fitted", not fitted), ("--model", other_model), ("--track", track is not None),
        ("--params", params is not None)))
    if track is None and "track" not in identity:
        raise UsageError("the decoded tables name no track", hint="give --track (a config under configs/tracks)")
    params_dir = params or (given.build / "params" if given.build else None)
    if params_dir is None:
        raise UsageError("the tables are not in a build folder's decoded/, so its params/ is unknown",
                         hint="give --params DIR (the fitted parameters' folder)")
    return run_gap(given.files, folder=folder, model=model, track=track or identity["track"], params_dir=params_dir,
                   cycle=cycle, fitted=fitted, workers=workers, warn=warn, progress=progress, read=read)
