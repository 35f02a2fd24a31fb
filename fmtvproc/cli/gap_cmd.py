"""``fmtvproc gap``: where the model and the truck disagree, the missing effect that explains it, and the gap
before and after adding it (study §6.4)."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Annotated

import pandas as pd
import typer

from fmtvproc import artifacts, plots
from fmtvproc import gap as G
from fmtvproc.atomic import atomic_write
from fmtvproc.cli.inputs import (
    FittedOption,
    ParamsOption,
    WorkersOption,
    analysis_model,
    changed_options,
    fitted_inputs,
    one_campaign,
    stage_inputs,
)
from fmtvproc.cli.output import OPTIONS, FileErrors, emit, progress, warn
from fmtvproc.config import load_cycle, load_track
from fmtvproc.errors import FmtvprocError, InputDataError, NoResultError, UsageError
from fmtvproc.paths import campaign_paths
from fmtvproc.sim import effects as E
from fmtvproc.sim.model import load_sim_model


def _effect_toml(a: G.Accepted, track_path: Path | None, model_p) -> list[str]:
    p = a.params
    lines = ["", f"[effects.{a.name}]", f'source = "fmtvproc gap: accepted in round {a.round}, win rate '
             f'{a.win_rate:.2f}, its measure shrinks {a.shrink_pct:.0f} %"']
    if a.name == "grade":
        lines += [f'track = "{track_path.name}"  # beside this file',
                  "start_lap_distance_m = 0.0  # gap sets each test's own"]
    elif a.name == "head_wind":
        lines.append(f"speed_kph = {p['speed_kph']:.4g}")
    elif a.name == "accessory":
        lines.append(f"power_kw = {p['power_kw']:.4g}")
    elif a.name == "payload":
        lines.append(f"mass_kg = {p['mass_kg']:.5g}")
    elif a.name == "rr_warmup":
        lines += [f"amplitude = {p['amplitude']:.4g}", f"distance_constant_m = {p['distance_constant_m']:.5g}"]
    elif a.name == "speed_limiter":
        lines.append(f"limit_kph = {p['limit_kph']:.4g}")
    elif a.name == "fuel_meter_lag":
        lines.append(f"time_constant_s = {p['time_constant_s']:.4g}")
    elif a.name == "overrun_fuel_cutoff":
        if math.isfinite(p["min_rpm"]):
            lines += ["enabled = true", f"min_rpm = {p['min_rpm']:.5g}", f"delay_s = {p['delay_s']:.3g}"]
        else:
            lines.append("enabled = false")
        lines.append(f"overrun_kgph = {p['overrun_kgph']:.4g}")
    elif a.name == "tc_lockup":
        speeds = E.lockup_at(model_p, p["lockup_kph"]).lockup_kph  # 0: always locked, negative: never
        lines.append("lockup_kph = [" + ", ".join(f"{v:.4g}" if math.isfinite(v) else "-1" for v in speeds) + "]")
    elif a.name == "shift_inertia":
        lines.append(f"share = {1.0 - p['dissipated']:.4g}  # the kinematic solver's; the dynamic solver keeps 1")
    return lines


def _write_model(model, accepted: list, track, folder: Path, model_p) -> Path:
    """A new model config: the analysis model's text with the accepted effects added (never an edit of it)."""
    text = model.path.read_text()
    name = f"{model.name}_gap"
    text = text.replace(f'name = "{model.name}"', f'name = "{name}"', 1)
    track_path = None
    grade = next((a for a in accepted if a.name == "grade"), None)
    if grade is not None:
        track_path = folder / f"{track.name}_gap.toml"
        ttext = track.path.read_text()
        run = 1.0 / grade.params["curve_grade"]
        ttext = re.sub(r"^curve_slope_run_per_rise\s*=.*$", f"curve_slope_run_per_rise = {run:.1f}", ttext,
                       count=1, flags=re.M)
        ttext = ttext.replace(f'name = "{track.name}"', f'name = "{track.name}_gap"', 1)
        atomic_write(track_path, lambda fh: fh.write(ttext.encode()), make_parents=True)
    for a in accepted:  # an effect the model already sets is replaced by what the gap found
        text = re.sub(rf"^\[effects\.{a.name}\]\n(?:(?!\[).*\n?)*", "", text, flags=re.M)
    lines = [text.rstrip("\n"), "", "# --- effects accepted by fmtvproc gap (on the campaign's fitted parameters) ---"]
    for a in accepted:
        lines += _effect_toml(a, track_path, model_p)
    path = folder / f"{name}.toml"
    atomic_write(path, lambda fh: fh.write(("\n".join(lines) + "\n").encode()), make_parents=True)
    return path


def read_tests(files: list[Path], cycle: str | None) -> tuple[list, list[Path], list[str], list[dict]]:
    """The drive-cycle tests among decoded tables, each aligned on the cycle its decoded table names (the one its
    manifest gave at decode; ``cycle`` for tables decoded from bare CAN logs): the measured tests, their files,
    the alignment notes and the tables' configs. Unreadable tables are warned about and skipped."""
    tests, used, notes, configs, skipped = [], [], [], [], FileErrors()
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
    if workers < 1:
        raise UsageError(f"--workers must be at least 1, got {workers}", hint="give 1 or 2")
    paths = campaign_paths(OPTIONS.campaign)
    given = stage_inputs(inputs, paths)
    tests, used, notes, configs = read_tests(given.files, cycle)
    identity = one_campaign(configs, used)
    model, other_model = analysis_model(model, identity)
    folder = given.output(out, "gap", option=changed_options(
        ("--no-fitted", not fitted), ("--model", other_model), ("--track", track is not None),
        ("--params", params is not None)))
    sim_model = load_sim_model(model)
    if track is None and "track" not in identity:
        raise UsageError("the decoded tables name no track", hint="give --track (a config under configs/tracks)")
    trk = load_track(track or identity["track"])
    params_dir = params or (given.build / "params" if given.build else None)
    if params_dir is None:
        raise UsageError("the tables are not in a build folder's decoded/, so its params/ is unknown",
                         hint="give --params DIR (the fitted parameters' folder)")
    # the converter stage's curve where it ran on this gearbox, else the configs' (docs/converter.md)
    campaign, measured_sched, sources = fitted_inputs(params_dir, fitted)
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
                                                   "anomalies": rep.anomalies}),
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
               "unexplained": rep.unexplained, "anomalies": rep.anomalies,
               "model_config": str(model_path) if model_path else None,
               "artifacts": [str(w) for w in written], "figure": str(figure)}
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
    for a in rep.anomalies:
        lines.append(f"test {a['test']}: a load of its own, {a['size_n']:+.0f} N at the wheels against the other tests "
                     "(a dragging brake, a load switched on): left out of the search, its gap shown with the others")
    left = rep.unexplained
    if left.get("unexplained"):
        shape = left["shapes"].get(left["signature"], {})
        size = f", size {shape['size']:+.3g}" if shape else ""
        lines.append(f"unexplained: {left['fuel_gap_g']:+.1f} g ({left['fuel_gap_pct']:+.2f} %, model − measured) "
                     f"of {rep.primary_cycle} fuel is left after the accepted effects; its torque signature is "
                     f"{left['signature']}{size} ({left['signature_meaning']})")
    lines.append(f"artifacts: {folder}")
    if any(math.isnan(v) for c in before.values() for v in c.values() if isinstance(v, float)):
        warn("some gap figures are missing (a channel the measure needs is absent)")
    emit(summary, lines)
