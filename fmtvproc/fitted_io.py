"""The fitted campaign read from its stage artifacts (``build/<campaign>/params/`` and ``gap/accepted.parquet``):
an edge, files in and the objects of ``fmtvproc.sim.fitted`` out, every bad or missing artifact one of our errors
naming the file. What each artifact holds and how the model takes it: ``fmtvproc.sim.fitted``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from fmtvproc import bsfc as B
from fmtvproc.artifacts import Artifact, read_table
from fmtvproc.config.fuel_map import ARTIFACT_COLUMNS as FUEL_MAP_COLUMNS
from fmtvproc.config.fuel_map import fuel_map_from_artifact
from fmtvproc.config.shift_schedule import order_problems
from fmtvproc.errors import InputDataError, NoResultError
from fmtvproc.sim import assumptions as A
from fmtvproc.sim.fitted import RL_TERMS, CampaignParams, FittedConverter, FittedMap, FittedShiftTiming, RoadLoad
from fmtvproc.sim.schedule import Schedule


def _carry_index(cells: np.ndarray) -> np.ndarray:
    """For each node of a (speeds, torques) grid of cell flags, the flat index of the fitted node whose change
    it takes: itself if fitted; the nearest fitted node of its row by torque for idle and extrapolated nodes;
    rows without a fitted node take the nearest row that has one; overrun nodes (T = 0) take none."""
    ns, nt = cells.shape
    carry = np.full(cells.shape, -1, dtype=np.int64)
    rows_with = [i for i in range(ns) if np.any(cells[i] == "fitted")]
    if not rows_with:
        return carry
    for i in range(ns):
        src = min(rows_with, key=lambda r: (abs(r - i), r))
        cols = np.flatnonzero(cells[src] == "fitted")
        for j in range(nt):
            if cells[i, j] == "overrun":
                continue
            k = cols[np.argmin(np.abs(cols - j))]
            carry[i, j] = src * nt + k
    return carry


def read_road_load(path: Path) -> RoadLoad:
    """The selected row of a coastdown stage's ``roadload.parquet``."""
    art = read_table(path, schema="roadload", required=("selected", "status", "f0_n", "f1_n_per_kph",
                                                         "f2_n_per_kph2", "mech_c_n_per_kph2", "a0", "correlation"))
    t = art.table
    chosen = t[t["selected"].astype(bool)]
    if chosen.empty:
        raise NoResultError("no road-load row is marked selected", path=path,
                            hint="rerun fmtvproc coastdown, or pick a scope with its --use option")
    row = chosen.iloc[0]
    if row["status"] != "fitted" or not np.isfinite([row["f0_n"], row["f1_n_per_kph"], row["f2_n_per_kph2"]]).all():
        raise NoResultError(f"the selected road load ({row.get('scope', '?')}) is {row['status']}: "
                            f"{row.get('reason', '') or 'A, B or C missing'}", path=path,
                            hint="select a scope whose fit identifies A, B and C")
    mean = np.array([row["mech_a_n"], row["mech_b_n_per_kph"], row["mech_c_n_per_kph2"], row["a0"]], float)
    se = np.array([row["mech_a_se_n"], row["mech_b_se_n_per_kph"], row["mech_c_se_n_per_kph2"], row["a0_se"]], float)
    if not (np.isfinite(mean).all() and np.isfinite(se).all()):
        raise NoResultError("the selected road load has no mechanical C or a0 with standard errors", path=path,
                            hint="select a scope whose pooled fit separates C and a0 (a day with wind, or the "
                                 "campaign)")
    try:
        corr_pairs = json.loads(row["correlation"] or "{}")
    except (TypeError, json.JSONDecodeError) as exc:
        raise InputDataError(f"unreadable correlation column ({exc})", path=path,
                             hint="rerun fmtvproc coastdown") from exc
    corr = np.eye(4)
    for i, a in enumerate(RL_TERMS):
        for j, b in enumerate(RL_TERMS):
            if i < j:
                r = corr_pairs.get(f"{a},{b}", corr_pairs.get(f"{b},{a}", 0.0))
                corr[i, j] = corr[j, i] = float(r)
    cov = corr * np.outer(se, se)
    aero = float(row["f2_n_per_kph2"] - row["mech_c_n_per_kph2"])
    return RoadLoad(f0_n=float(row["f0_n"]), f1_n_per_kph=float(row["f1_n_per_kph"]),
                    f2_mech_n_per_kph2=float(row["mech_c_n_per_kph2"]), f2_aero_n_per_kph2=aero, mean=mean, cov=cov)


def read_fitted_map(map_path: Path, fit_path: Path) -> FittedMap:
    """The bsfc stage's map and, from its fit, the scaled coefficients and their Newey-West covariance."""
    cells_art = read_table(map_path, schema="bsfc_map", required=(*FUEL_MAP_COLUMNS, "cell"))
    fuel_map = fuel_map_from_artifact(cells_art)
    fit = read_table(fit_path, schema="bsfc_fit", required=("term", "coef_scaled"))
    cov = fit.meta.get("covariance_scaled_hac")
    coef = fit.table["coef_scaled"].to_numpy(float)
    if cov is None or np.shape(cov) != (coef.size, coef.size):
        raise InputDataError("the fit carries no coefficient covariance (covariance_scaled_hac)", path=fit_path,
                             hint="rerun fmtvproc bsfc with this version")
    ct = cells_art.table.sort_values(["engine_speed_rpm", "engine_torque_nm"])
    cells = ct["cell"].to_numpy(str).reshape(fuel_map.speed_rpm.size, fuel_map.torque_nm.size)
    ns, nt = np.meshgrid(fuel_map.speed_rpm, fuel_map.torque_nm, indexing="ij")
    idle = cells_art.meta.get("idle")
    idle_rpm, idle_nm = (idle.get(k) for k in ("speed_rpm", "torque_nm")) if isinstance(idle, dict) else (None, None)
    if idle is not None and not (isinstance(idle_rpm, (int, float)) and 300.0 < idle_rpm < 1500.0
                                 and isinstance(idle_nm, (int, float)) and math.isfinite(idle_nm)):
        raise InputDataError(f"the standing idle {idle!r} is not an engine speed [rpm] with a torque [N·m]",
                             path=map_path, hint="rerun fmtvproc bsfc")
    return FittedMap(fuel_map=fuel_map, coef_scaled=coef, cov_scaled=np.asarray(cov, float),
                     design=B.design_scaled(ns, nt), carry=_carry_index(cells),
                     idle_speed_rpm=float(idle_rpm) if idle is not None else math.nan,
                     idle_torque_nm=float(idle_nm) if idle is not None else math.nan)


def read_converter(path: Path) -> FittedConverter:
    """The converter stage's curve; a curve that the simulator cannot take (speed ratios not rising from 0, a
    capacity factor not positive, a torque ratio below 1) is refused with the file named."""
    art = read_table(path, schema="converter", required=("sr", "tr", "k_factor_rpm_per_sqrt_nm", "covered"))
    t = art.table
    sr, tr = t["sr"].to_numpy(float), t["tr"].to_numpy(float)
    k = t["k_factor_rpm_per_sqrt_nm"].to_numpy(float)
    problem = ("speed ratios do not rise from 0" if sr.size < 2 or sr[0] != 0.0 or np.any(np.diff(sr) <= 0) else
               "a capacity factor is not a positive number" if not np.all(np.isfinite(k) & (k > 0)) else
               "a torque ratio is below 1 or missing" if not np.all(np.isfinite(tr) & (tr >= 1.0)) else None)
    if problem:
        raise InputDataError(f"the converter curve cannot be simulated: {problem}", path=path,
                             hint="rerun fmtvproc converter")
    name = art.config.get("transmission")
    if not name:
        raise InputDataError("the converter curve names no transmission (fmtvproc.config)", path=path,
                             hint="rerun fmtvproc converter")
    covered = t["covered"].to_numpy(bool)
    # the multiplication's relative error where it is at least 0.1 (near the coupling point TR - 1 goes to 0)
    sd = [A.relative_sd(v, t[c].to_numpy(float), t[cov].to_numpy(bool) if cov in t else covered, floor)
          if c in t else math.nan
          for v, c, cov, floor in ((k, "k_factor_se_rpm_per_sqrt_nm", "covered_k", 0.0),
                                   (tr - 1.0, "tr_se", "covered_tr", 0.1))]
    return FittedConverter(transmission=str(name), sr=sr, torque_ratio=tr, k_factor_rpm_per_sqrt_nm=k,
                           covered=covered, k_rel_sd=sd[0], multiplication_rel_sd=sd[1])


def read_shift_timing(path: Path) -> FittedShiftTiming | None:
    """The shift timing in a shifts stage's ``shift_schedule.parquet`` (None where it could not be read from the
    data); a timing that is not two non-negative times is refused with the file named."""
    art = read_table(path, schema="shift_schedule")
    timing, name = art.meta.get("timing"), art.config.get("transmission")
    if timing is None or not name:
        return None
    delay, duration = (timing.get(k) if isinstance(timing, dict) else None for k in ("delay_s", "duration_s"))
    if not all(isinstance(x, (int, float)) and 0.0 <= x < 5.0 for x in (delay, duration)) or duration <= 0.0:
        raise InputDataError(f"the shift timing {timing!r} is not a delay and a duration in seconds", path=path,
                             hint="rerun fmtvproc shifts")
    return FittedShiftTiming(transmission=str(name), delay_s=float(delay), duration_s=float(duration))


def read_campaign_params(params_dir: Path) -> CampaignParams:
    """Road load and fuel map of a campaign's ``params/`` folder, its shift timing where the shifts stage read
    one, and its converter curve where the converter stage ran (else the configs' curve stays); a missing file
    says which stage writes it."""
    need = {"roadload.parquet": "fmtvproc coastdown", "bsfc_map.parquet": "fmtvproc bsfc",
            "bsfc_fit.parquet": "fmtvproc bsfc"}
    for name, stage in need.items():
        if not (params_dir / name).is_file():
            raise InputDataError(f"no {name} in {params_dir}", path=params_dir / name,
                                 hint=f"run {stage} first, or use the configs' parameters (--no-fitted)")
    road_load = read_road_load(params_dir / "roadload.parquet")
    fitted_map = read_fitted_map(params_dir / "bsfc_map.parquet", params_dir / "bsfc_fit.parquet")
    sources = tuple(params_dir / n for n in need)
    curve = None
    if (params_dir / "converter.parquet").is_file():
        curve = read_converter(params_dir / "converter.parquet")
        sources = (*sources, params_dir / "converter.parquet")
    timing = None
    if (params_dir / "shift_schedule.parquet").is_file():
        timing = read_shift_timing(params_dir / "shift_schedule.parquet")
        if timing is not None:
            sources = (*sources, params_dir / "shift_schedule.parquet")
    return CampaignParams(road_load=road_load, fitted_map=fitted_map, sources=sources, converter=curve,
                          shift_timing=timing)


def read_correlation(path: Path) -> list[dict]:
    """The gap stage's accepted effects (``accepted.parquet``'s records, in the order accepted); a gap run on the
    configs' parameters (``--no-fitted``) is refused: its effects are not the fitted model's."""
    art = read_table(path, schema="gap_accepted", required=("effect",))
    if art.config.get("fitted") is False:
        raise InputDataError("the gap stage ran on the configs' parameters (--no-fitted): its effects do not "
                             "correlate the fitted model", path=path,
                             hint="rerun fmtvproc gap with the fitted parameters, or give --no-correlated")
    accepted = art.meta.get("accepted")
    if not isinstance(accepted, list) or any(not isinstance(a, dict) or "effect" not in a or "params" not in a
                                             for a in accepted):
        raise InputDataError("no accepted effects in the metadata (fmtvproc.meta 'accepted')", path=path,
                             hint="rerun fmtvproc gap")
    return accepted


def read_measured_schedule(path: Path, n_gears: int, transmission: str) -> Schedule:
    """The shifts stage's schedule (``shift_schedule.parquet``) for a gearbox, order-checked (study §4.4)."""
    art = read_table(path, schema="shift_schedule", required=("direction", "from_gear", "to_gear", "speed_kph"))
    return schedule_from_artifact(art, n_gears, transmission)


def schedule_from_artifact(art: Artifact, n_gears: int, transmission: str) -> Schedule:
    """``read_measured_schedule`` on an artifact already read."""
    path = art.path
    made_for = art.config.get("transmission")
    if made_for and made_for != transmission:
        raise InputDataError(f"the measured schedule is for {made_for}, the model has {transmission}", path=path,
                             hint="start from the model's own schedule (--start model) or give its measured one")
    up, down = {}, {}
    for r in art.table.itertuples():
        if not np.isfinite(r.speed_kph):
            raise InputDataError(f"{r.direction} {r.from_gear}-{r.to_gear} has no speed", path=path,
                                 hint="rerun fmtvproc shifts with more drive-cycle tests")
        (up if r.direction == "up" else down)[(int(r.from_gear), int(r.to_gear))] = float(r.speed_kph)
    problems = order_problems(up, down)
    if problems:
        raise InputDataError(f"the measured schedule fails the order check: {'; '.join(problems)}", path=path,
                             hint="correct the schedule, or start from a config schedule (--start NAME)")
    return Schedule.from_pairs(n_gears, up, down)
