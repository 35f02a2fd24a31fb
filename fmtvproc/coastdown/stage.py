"""The coast-down stage (study §4.5, §6.1): calibrate the anemometer, prepare every run, fit per run, per day
and over the campaign, check the fit against the runs, and lay the results out as the artifacts' tables."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.special import stdtrit

from fmtvproc.coastdown import CAMPAIGN
from fmtvproc.coastdown import check as C
from fmtvproc.coastdown.anemometer import CalibrationResult, calibrate
from fmtvproc.coastdown.fit import DayConditions, Fit, VehicleMass, aero_density_kg_m3, day_conditions, fit
from fmtvproc.coastdown.run import Calibration, PreparedRun, RunInput, check_channels, prepare
from fmtvproc.config.coastdown import CoastdownSettings
from fmtvproc.config.track import Track
from fmtvproc.constants import KPH_PER_MPS
from fmtvproc.errors import FmtvprocError, NoResultError

#: speed of the per-run still-air standard road-load force whose spread across runs is the precision statistic
#: (half-width of its 95 % confidence interval of the mean, in %)
PRECISION_SPEED_KPH = 50.0


@dataclass
class CoastdownResult:
    settings: CoastdownSettings
    vehicle: VehicleMass
    calibration: CalibrationResult | None
    prepared: list[PreparedRun]
    run_fits: dict  # run name -> Fit
    scope_fits: dict  # day or "campaign" -> Fit
    conditions: dict  # day -> DayConditions
    rejected: dict  # run name -> reason
    selected: str
    directions: dict = field(default_factory=dict)  # run name -> "A-B", "C-D" or a heading
    check: pd.DataFrame = field(default_factory=pd.DataFrame)
    notes: list = field(default_factory=list)

    @property
    def road_load(self) -> dict:
        """The still-air standard road load of the selected scope (f0 [N], f1 [N/(km/h)], f2 [N/(km/h)²])."""
        return self.scope_fits[self.selected].road_load(self.settings, self.vehicle.frontal_area_m2)


def _direction(run: PreparedRun, track: Track | None) -> str:
    if track is None or run.lap_distance_m is None:
        return ""
    lap = run.lap_distance_m[np.isfinite(run.lap_distance_m)]
    if lap.size == 0:
        return ""
    h = float(np.degrees(np.angle(np.mean(np.exp(1j * np.radians(track.heading_deg(lap)))))) % 360.0)
    if min(h, 360.0 - h) <= 20.0:
        return "A-B"
    if abs(h - 180.0) <= 20.0:
        return "C-D"
    return f"{h:.0f} deg"


def analyse(runs: list[RunInput], *, vehicle: VehicleMass, track: Track | None, settings: CoastdownSettings,
            select: str = CAMPAIGN, unreadable: dict | None = None,
            sessions: list[RunInput] | None = None) -> CoastdownResult:
    """Everything of the stage on runs already read.

    ``sessions`` are the whole decoded coast-down tests: the anemometer calibration's data when given (the runs
    otherwise). ``unreadable`` maps file names that could not be read to the reason (reported with the rejected
    runs). ``select`` names the scope whose still-air road load is the result: a day, "campaign" (all accepted
    runs pooled) or "calmest" (the day with the least relative-wind difference, the study's choice of
    02-17-09)."""
    rejected = dict(unreadable or {})
    notes = []
    usable = []
    for r in runs:
        try:
            check_channels(r.table, r.name)
            usable.append(r)
        except FmtvprocError as exc:
            rejected[r.name] = exc.what + (f" ({exc.hint})" if exc.hint else "")
    if not usable:
        raise NoResultError("no coast-down run can be analysed: " + "; ".join(f"{k}: {v}" for k, v in rejected.items()),
                            hint="see the reasons per file")
    cal = None
    calibration = Calibration()
    if settings.calibrate:
        if track is None:
            raise NoResultError("the anemometer calibration needs the track (heading from lap distance)",
                                hint="give --track, or set calibrate = false")
        cal = calibrate(usable, track, settings, sessions)
        calibration = cal.calibration
        notes.extend(cal.notes)
    else:
        notes.append("anemometer calibration skipped (settings anemometer.calibrate = false): indicated wind used")
    prepared = []
    for r in usable:
        try:
            prepared.append(prepare(r, settings, calibration))
        except FmtvprocError as exc:
            rejected[r.name] = exc.what
    by_day: dict[str, list[PreparedRun]] = {}
    for p in prepared:
        by_day.setdefault(p.source.day, []).append(p)
    conds = {d: day_conditions(d, ps, settings) for d, ps in by_day.items()}
    run_fits = {}
    accepted: dict[str, list[PreparedRun]] = {}
    for p in prepared:
        f = fit(p.source.name, [p], conds, vehicle, settings, pooled=False)
        run_fits[p.source.name] = f
        if f.refused:
            kept = ", ".join(f"{k} {v}" for k, v in p.counts.items())
            rejected[p.source.name] = f"{f.refused}; points left per step: {kept}"
        else:
            accepted.setdefault(p.source.day, []).append(p)
    if not accepted:
        raise NoResultError("no coast-down run has enough valid points: "
                            + "; ".join(f"{k}: {v}" for k, v in rejected.items()),
                            hint="check the filter thresholds in the coast-down settings")
    scope_fits = {d: fit(d, ps, conds, vehicle, settings, pooled=True) for d, ps in sorted(accepted.items())}
    all_runs = [p for d in sorted(accepted) for p in accepted[d]]
    scope_fits[CAMPAIGN] = fit(CAMPAIGN, all_runs, conds, vehicle, settings, pooled=True)
    if select == "calmest":
        select = min(accepted, key=lambda d: np.mean([np.nanmean(np.abs(p.rel_wind_kph - p.speed_kph))
                                                      for p in accepted[d]]))
    if select not in scope_fits:
        raise NoResultError(f"no fit for '{select}'", hint=f"use one of: {', '.join(scope_fits)}, or calmest")
    if scope_fits[select].refused:
        raise NoResultError(f"the {select} road-load fit is not identifiable: {scope_fits[select].refused}")
    res = CoastdownResult(settings=settings, vehicle=vehicle, calibration=cal, prepared=prepared, run_fits=run_fits,
                          scope_fits=scope_fits, conditions=conds, rejected=rejected, selected=select, notes=notes,
                          directions={p.source.name: _direction(p, track) for p in prepared})
    res.check = analytical_check(res, accepted)
    return res


def analytical_check(res: CoastdownResult, accepted: dict) -> pd.DataFrame:
    """Study Figures 24/25: experimental vs analytical time over the window, per accepted run."""
    hi, lo = res.settings.check_window_kph
    runs = [p for d in sorted(accepted) for p in accepted[d]]
    cover = [C.covered_window(p) for p in runs]
    inside = [c[0] >= hi and c[1] <= lo for c in cover]
    if not any(inside):  # widest window every accepted run covers
        hi = min(min(c[0] for c in cover), hi)
        lo = max(max(c[1] for c in cover), lo)
        res.notes.append(f"no run covers {res.settings.check_window_kph[0]:g}->{res.settings.check_window_kph[1]:g} "
                         f"km/h: the check uses {hi:.0f}->{lo:.0f} km/h, which every accepted run covers")
        inside = [True] * len(runs)
    rl = res.road_load
    fit_sel = res.scope_fits[res.selected]
    rows = []
    for p, ok, c in zip(runs, inside, cover, strict=True):
        if not ok:
            res.notes.append(f"{p.source.name}: covers {c[0]:.0f}->{c[1]:.0f} km/h only, shorter than the "
                             f"{hi:g}->{lo:g} km/h window: left out of the analytical check")
            continue
        cond = res.conditions[p.source.day]
        rho = aero_density_kg_m3(cond, res.settings)
        exp = C.window_time_s(p.time_s, p.speed_raw_kph, hi, lo)
        ts, vs = C.simulate_run(p, fit_sel, cond, res.vehicle, rho)
        ana = C.window_time_s(ts, vs, hi, lo)
        t_std, v_std = C.simulate_still_air(rl["f0_n"], rl["f1_n_per_kph"], rl["f2_n_per_kph2"],
                                            res.vehicle.effective_mass_kg, float(vs[0]), float(p.duration_s) + 60.0)
        std = C.window_time_s(t_std, v_std, hi, lo)
        rows.append({"test": p.source.test, "run": p.source.run, "file": p.source.name, "day": p.source.day,
                     "window_hi_kph": hi, "window_lo_kph": lo, "experimental_s": exp, "analytical_s": ana,
                     "delta_s": ana - exp, "delta_pct": 100.0 * (ana - exp) / ana,
                     "analytical_std_s": std, "delta_std_s": std - exp, "delta_std_pct": 100.0 * (std - exp) / std})
    return pd.DataFrame(rows)


def check_traces(res: CoastdownResult, day: str) -> list[dict]:
    """Per run of ``day`` with a row in the analytical check: its measured (raw) speed against time and the two
    simulations the check times (study Figures 26/27): at the run's own conditions with the selected fit, and the
    still-air coast at standard conditions from the same start; with the check's window."""
    fit_sel = res.scope_fits[res.selected]
    rl = res.road_load
    checked = set(res.check["file"]) if len(res.check) else set()
    out = []
    for p in res.prepared:
        if p.source.day != day or p.source.name not in checked:
            continue
        cond = res.conditions[day]
        ts, vs = C.simulate_run(p, fit_sel, cond, res.vehicle, aero_density_kg_m3(cond, res.settings))
        t_std, v_std = C.simulate_still_air(rl["f0_n"], rl["f1_n_per_kph"], rl["f2_n_per_kph2"],
                                            res.vehicle.effective_mass_kg, float(vs[0]), float(p.duration_s))
        row = res.check[res.check["file"] == p.source.name].iloc[0]
        out.append({"run": p.source.run, "time_s": p.time_s, "speed_kph": p.speed_raw_kph, "analytical_time_s": ts,
                    "analytical_kph": vs, "still_air_time_s": t_std, "still_air_kph": v_std,
                    "window_kph": (float(row.window_hi_kph), float(row.window_lo_kph)),
                    "experimental_s": float(row.experimental_s), "analytical_s": float(row.analytical_s)})
    return out


def _precision_pct(values: list[float]) -> float:
    """Half-width of the 95 % confidence interval of the mean, in % of the mean (t statistic, n − 1)."""
    v = np.asarray([x for x in values if np.isfinite(x)])
    if v.size < 2 or v.mean() == 0:
        return float("nan")
    return float(stdtrit(v.size - 1, 0.975) * v.std(ddof=1) / np.sqrt(v.size) / abs(v.mean()) * 100.0)


def _run_force_n(f: Fit, cond: DayConditions, vehicle: VehicleMass, rho: float, v_kph: float) -> float:
    """The run's still-air road-load force at test conditions [N] (what every run identifies)."""
    if f.refused:
        return float("nan")
    mech, aero, _ = C.drag_n(f, cond, vehicle, rho, v_kph / KPH_PER_MPS, v_kph / KPH_PER_MPS, 0.0, 0.0)
    return float(mech + aero)


COEFFS = (("A", "mech_a_n", 1.0), ("B", "mech_b_n_per_kph", 1 / KPH_PER_MPS),
          ("C", "mech_c_n_per_kph2", 1 / KPH_PER_MPS**2),
          ("a0", "a0", 1.0), ("a1", "a1", 1.0), ("a2", "a2", 1.0), ("a3", "a3", 1.0), ("a4", "a4", 1.0))


def runs_table(res: CoastdownResult) -> pd.DataFrame:
    """The study's per-run table (file, duration, points analysed, A_m, B_m, C_m, a0…a4) plus what each run
    identifies, why the rest is missing, and the filter counts."""
    rows = []
    for p in res.prepared:
        f = res.run_fits[p.source.name]
        cond = res.conditions[p.source.day]
        rho = aero_density_kg_m3(cond, res.settings)
        row = {"file": p.source.name, "test": p.source.test, "run": p.source.run, "day": p.source.day,
               "direction": res.directions[p.source.name], "duration_s": p.duration_s,
               "points_analysed": int(p.valid.sum()), "samples": p.counts["samples"]}
        for (term, name, k) in COEFFS:
            row[name] = f.params.get(term, np.nan) * k if not f.refused else np.nan
        row["f2_test_n_per_kph2"] = f.params.get("f2_test", np.nan) / KPH_PER_MPS**2 if not f.refused else np.nan
        row["force_50kph_test_n"] = _run_force_n(f, cond, res.vehicle, rho, PRECISION_SPEED_KPH)
        row["condition"] = f.condition
        row["yaw_abs_max_deg"] = float(np.nanmax(np.abs(p.yaw_deg[p.valid]))) if p.valid.any() else np.nan
        row["outliers"] = int(p.outlier.sum())
        row["dropped_yaw"] = p.counts["after filter edges"] - p.counts["after yaw"]
        row["dropped_rel_wind"] = p.counts["after yaw"] - p.counts["after relative wind"]
        row["dropped_outside_window"] = p.counts["after relative wind"] - p.counts["after speed window"]
        row["status"] = "rejected" if p.source.name in res.rejected else ("partial" if f.missing.keys() - {"a1", "a3"}
                                                                          else "fitted")
        reasons = dict(f.missing)
        row["missing"] = "; ".join(f"{k}: {v}" for k, v in reasons.items())
        row["reason"] = res.rejected.get(p.source.name, "; ".join(p.notes))
        rows.append(row)
    for name, why in res.rejected.items():
        if name not in res.run_fits:
            rows.append({"file": name, "status": "rejected", "reason": why})
    return pd.DataFrame(rows)


def roadload_table(res: CoastdownResult) -> pd.DataFrame:
    """One row per scope (each day, the campaign): still-air standard road load with standard errors, the
    equation-of-motion coefficients, fit diagnostics and the validity of the scope's runs."""
    rows = []
    for scope, f in res.scope_fits.items():
        days = list(res.conditions) if scope == CAMPAIGN else [scope]
        runs = [p for p in res.prepared if p.source.day in days]
        acc = [p for p in runs if p.source.name not in res.rejected]
        row = {"scope": scope, "selected": scope == res.selected, "status": "refused" if f.refused else "fitted",
               "reason": f.refused or "", **f.road_load(res.settings, res.vehicle.frontal_area_m2)}
        for (term, name, k) in COEFFS:
            row[name] = f.params.get(term, np.nan) * k
            row[name.replace("_n", "_se_n") if name.startswith("mech") else f"{name}_se"] = f.se.get(term, np.nan) * k
        row["missing"] = "; ".join(f"{k}: {v}" for k, v in f.missing.items())
        row["condition"] = f.condition
        row["correlation"] = json.dumps({k: round(v, 4) for k, v in f.correlation.items()}, sort_keys=True)
        row["residual_sd_n"] = f.residual_sd_n
        row["points"] = f.n_points
        row["runs_accepted"] = len(acc)
        row["runs_rejected"] = len(runs) - len(acc)
        dirs: dict[str, int] = {}
        for p in acc:
            d = res.directions.get(p.source.name, "") or "unknown"
            dirs[d] = dirs.get(d, 0) + 1
        row["runs_per_direction"] = json.dumps(dirs, sort_keys=True)
        forces = []
        for p in acc:  # each run's still-air force at standard conditions, where the run separates C and a0
            rl = res.run_fits[p.source.name].road_load(res.settings, res.vehicle.frontal_area_m2)
            v = PRECISION_SPEED_KPH
            forces.append(rl["f0_n"] + rl["f1_n_per_kph"] * v + rl["f2_n_per_kph2"] * v * v)
        row["precision_pct"] = _precision_pct(forces)
        row["precision_runs"] = int(np.isfinite(forces).sum())
        if scope != CAMPAIGN:
            c = res.conditions[scope]
            row.update({"ambient_temp_c": c.temp_c, "baro_kpa": c.baro_kpa, "k_m": c.k_m, "k_a": c.k_a})
        row["effective_mass_kg"] = res.vehicle.effective_mass_kg
        rows.append(row)
    return pd.DataFrame(rows)


def anemometer_table(res: CoastdownResult) -> pd.DataFrame:
    """The calibration: factors with standard errors, and each day's wind (fitted and station)."""
    cal = res.calibration
    if cal is None:
        return pd.DataFrame([{"day": "", "rel_wind_factor": 1.0, "angle_factor": 1.0, "angle_offset_deg": 0.0,
                              "calibrated": False}])
    rows = []
    for d in cal.days:
        rows.append({"day": d.day, "rel_wind_factor": cal.calibration.speed_factor,
                     "rel_wind_factor_se": cal.speed_factor_se, "angle_factor": cal.calibration.angle_factor,
                     "angle_factor_se": cal.angle_factor_se, "angle_offset_deg": cal.calibration.angle_offset_deg,
                     "angle_offset_se_deg": cal.angle_offset_se_deg, "calibrated": True,
                     "angle_calibrated": cal.angle_calibrated, "wind_speed_mps": d.wind_speed_mps,
                     "wind_from_deg": d.wind_from_deg, "station_wind_speed_mps": d.station_wind_speed_mps,
                     "station_wind_from_deg": d.station_wind_from_deg, "points": d.n_points,
                     "points_per_heading": json.dumps(d.points_per_heading, sort_keys=True),
                     "sweep_points": d.sweep_points, "data": cal.data, "blocks": cal.n_blocks})
    return pd.DataFrame(rows)
