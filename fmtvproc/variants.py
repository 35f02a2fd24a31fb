"""The transmission-variant study (study §7, Figures 42-52) on our simulator, and beyond it.

For every variant of a ``VariantStudy`` config: its model's parameters (with the campaign's fitted road load and
fuel map when given), its axle ratio and gears, and its schedule (measured, the model's, or optimized by
``fmtvproc.optimize`` on the study's cycle); then every variant over every cycle of the study:

- the Figure 52 table: fuel [g], Δ against the baseline [g], fuel-mass reduction [%] (the study's basis:
  Δ / baseline fuel), fuel economy [mi/gal] and its gain [%];
- an uncertainty band (2.5-97.5 %) on each reduction and gain from joint draws of the fitted parameters
  (``fmtvproc.sim.fitted``); every variant runs with the same draw, so the differences are paired; schedules stay
  at their nominal optimum (the band is the parameters' uncertainty, not the optimizer's);
- the readings of the study's own tables: its printed schedules run under each alternative (axle ratio or ratio
  set), with the printed rpm column's error under that alternative;
- road load against the wheel power available in top gear for given axle ratios (Figures 45/46).

The FTP-72-optimized schedules are also run on the other cycles (one truck, one calibration): the study had a
single cycle. Runs are independent and go to a thread pool. Pure computation: no files, no printing.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import pandas as pd

from fmtvproc.config.cycle import DriveCycle
from fmtvproc.config.shift_schedule import ShiftSchedule, printed_rpm_errors
from fmtvproc.config.transmission import TransmissionConfig
from fmtvproc.config.variants import Variant, VariantStudy
from fmtvproc.constants import KPH_PER_MPS
from fmtvproc.errors import UsageError
from fmtvproc.fdr import nv_rpm_per_kph
from fmtvproc.optimize import (
    CycleFuel,
    OptimizationResult,
    OptimizerSettings,
    interpolated_schedule,
    optimize,
)
from fmtvproc.progress import Progress, counted
from fmtvproc.sim import assumptions as A
from fmtvproc.sim.fitted import CampaignParams
from fmtvproc.sim.model import SimModel
from fmtvproc.sim.params import SimParams
from fmtvproc.sim.schedule import Schedule
from fmtvproc.sim.simulate import simulate_cycle
from fmtvproc.sim.summary import summarize

BAND_PCT = (2.5, 97.5)


@dataclass(frozen=True, eq=False)
class Setup:
    """One variant ready to run: its model, parameters (the campaign's and the schedule applied), the model's own
    parameters (before the campaign's: draws start from them) and how the schedule was made."""

    variant: Variant
    model: SimModel
    params: SimParams
    schedule: Schedule
    schedule_source: str
    optimization: OptimizationResult | None
    model_params: SimParams

    @property
    def transmission(self) -> str:
        return self.model.parts.transmission.name


def _own_params(model: SimModel, variant: Variant, transmission: TransmissionConfig | None = None,
                axle: float | None = None) -> SimParams:
    return model.params(transmission=transmission, axle_ratio_overall=axle or variant.axle_ratio_overall)


def _base_params(model: SimModel, variant: Variant, campaign: CampaignParams | None,
                 transmission: TransmissionConfig | None = None, axle: float | None = None) -> SimParams:
    p = _own_params(model, variant, transmission, axle)
    return campaign.apply(p, transmission=(transmission or model.parts.transmission).name) if campaign is not None \
        else p


def _restricted(sched: Schedule, gears: tuple[int, int] | None) -> Schedule:
    if gears is None or (sched.launch_gear, sched.top_gear) == gears:
        return sched
    raise UsageError(f"the start schedule uses gears {sched.launch_gear}-{sched.top_gear}, the variant "
                     f"{gears[0]}-{gears[1]}", hint="start an optimization over other gears from 'interpolated'")


def prepare(study: VariantStudy, models: dict, optimize_cycle: DriveCycle, *, campaign: CampaignParams | None,
            measured: dict, settings: OptimizerSettings | None = None, workers: int = 2,
            progress: Progress | None = None) -> tuple[dict, list]:
    """Every variant's parameters and schedule, optimizing where the study says so. ``measured`` maps a
    transmission name to its measured ``Schedule`` (the shifts stage's); a variant without one falls back to its
    model's schedule, with a note."""
    settings = settings or OptimizerSettings()
    notes: list[str] = []
    own = {v.name: _own_params(models[v.model], v) for v in study.variants}
    box = {v.name: models[v.model].parts.transmission.name for v in study.variants}
    base = {n: campaign.apply(p, transmission=box[n]) if campaign is not None else p for n, p in own.items()}

    def measured_of(v: Variant) -> tuple[Schedule, str]:
        tr = models[v.model].parts.transmission.name
        if tr in measured:
            return measured[tr], "measured (shifts stage)"
        note = f"{v.name}: no measured schedule for {tr}; the model's own schedule stands in"
        if note not in notes:
            notes.append(note)
        return Schedule.of(base[v.name]), f"model ({models[v.model].parts.schedule.name})"

    setups = {}
    for v in study.variants:
        p = base[v.name]
        model = models[v.model]
        result = None
        if v.schedule == "measured":
            sched, source = measured_of(v)
        elif v.schedule == "model":
            sched, source = Schedule.of(p), f"model ({model.parts.schedule.name})"
        else:
            if v.start == "interpolated":
                origin = study.variant(v.start_from)
                src_sched, src_source = measured_of(origin)
                gears = v.gears or (int(p.launch_gear), int(p.top_gear))
                start = interpolated_schedule(base[origin.name], src_sched, p, gears, settings)
                start_source = f"interpolated from {origin.name}'s {src_source}"
            elif v.start == "measured":
                start, start_source = measured_of(v)
                start = _restricted(start, v.gears)
            else:
                start, start_source = _restricted(Schedule.of(p), v.gears), f"model ({model.parts.schedule.name})"
            if progress:
                progress(f"{v.name}: optimizing {len(start.points())} shift points on {optimize_cycle.name} "
                         f"from the {start_source} schedule")
            evaluator = CycleFuel(p, optimize_cycle, model.driver, model.time_step_s, workers=workers)
            result = optimize(evaluator, start, settings, progress=progress)
            sched, source = result.schedule, f"optimized on {optimize_cycle.name} from {start_source}"
            if not result.converged:
                notes.append(f"{v.name}: the optimizer stopped after {result.n_iterations} iterations without "
                             "converging")
        setups[v.name] = Setup(variant=v, model=model, params=sched.apply(p), schedule=sched,
                               schedule_source=source, optimization=result, model_params=own[v.name])
    return setups, notes


def _run(job) -> tuple[float, float]:
    p, cycle, model = job
    return CycleFuel(p, cycle, model.driver, model.time_step_s, workers=1).run(Schedule.of(p))


def _pool_map(fn, jobs: list, workers: int, label: str = "", progress: Progress | None = None) -> list:
    """``fn`` over ``jobs`` in order, on ``workers`` threads, counting the runs done to ``progress``."""
    if workers > 1 and len(jobs) > 1:
        with ThreadPoolExecutor(workers) as pool:
            return list(counted(pool.map(fn, jobs), len(jobs), label, progress))
    return list(counted(map(fn, jobs), len(jobs), label, progress))


def evaluate(study: VariantStudy, setups: dict, cycles: dict, *, campaign: CampaignParams | None,
             workers: int = 2, progress: Progress | None = None) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    """The Figure 52 table on every cycle, its uncertainty band, the draws and the nominal traces."""
    traces, nominal = {}, {}
    for name, s in setups.items():
        for cname, cycle in cycles.items():
            res = simulate_cycle(s.params, cycle, driver=s.model.driver, dt_s=s.model.time_step_s)
            traces[(name, cname)] = res.table
            nominal[(name, cname)] = summarize(res.table, s.model.fuel)
    draw_rows = []
    if campaign is not None and study.draws > 0:
        rng = np.random.default_rng(study.seed)
        transmissions = sorted({s.transmission for s in setups.values()})
        jobs, keys = [], []
        for k in range(study.draws):
            draw = campaign.draw(rng, transmissions)
            for name, s in setups.items():
                pk = s.schedule.apply(draw.apply(s.model_params, campaign, s.transmission))
                for cname, cycle in cycles.items():
                    jobs.append((pk, cycle, s.model))
                    keys.append((k, name, cname))
        runs = _pool_map(_run, jobs, workers, f"variants: {len(jobs)} runs of the draws", progress)
        for (k, name, cname), (fuel, dist) in zip(keys, runs, strict=True):
            s = setups[name]
            draw_rows.append({"draw": k, "variant": name, "cycle": cname, "fuel_g": fuel, "distance_km": dist / 1e3,
                              "fuel_economy_mpg": float(s.model.fuel.mpg(fuel, dist / 1e3))})
    draws = pd.DataFrame(draw_rows, columns=["draw", "variant", "cycle", "fuel_g", "distance_km", "fuel_economy_mpg"])
    base = study.baseline
    study_base = study.variant(base).study_fuel_g
    rows = []
    for cname in cycles:
        b = nominal[(base, cname)]
        for name, s in setups.items():
            n = nominal[(name, cname)]
            delta = b["fuel_g"] - n["fuel_g"]
            row = {"cycle": cname, "variant": name, "label": s.variant.label, "model": s.model.name,
                   "transmission": s.transmission, "axle_ratio_overall": s.params.axle_ratio_total / (
                       s.model.parts.vehicle.transfer_case_ratio * s.model.parts.vehicle.rear_transfer_case_ratio),
                   "gears": f"{s.schedule.launch_gear}-{s.schedule.top_gear}", "schedule": s.schedule_source,
                   "fuel_g": n["fuel_g"], "delta_g": delta, "reduction_pct": 100.0 * delta / b["fuel_g"],
                   "distance_km": n["distance_km"],
                   "distance_vs_baseline_pct": 100.0 * (n["distance_km"] / b["distance_km"] - 1.0),
                   "fuel_economy_mpg": n["fuel_economy_mpg"],
                   "mpg_gain_pct": 100.0 * (n["fuel_economy_mpg"] / b["fuel_economy_mpg"] - 1.0),
                   "rms_error_kph": n["rms_error_kph"], "power_limited_s": n["power_limited_s"]}
            if not draws.empty:
                mine = draws[(draws.variant == name) & (draws.cycle == cname)].set_index("draw")
                ref = draws[(draws.variant == base) & (draws.cycle == cname)].set_index("draw")
                red = 100.0 * (ref.fuel_g - mine.fuel_g) / ref.fuel_g
                gain = 100.0 * (mine.fuel_economy_mpg / ref.fuel_economy_mpg - 1.0)
                row.update({"reduction_lo_pct": float(np.percentile(red, BAND_PCT[0])),
                            "reduction_hi_pct": float(np.percentile(red, BAND_PCT[1])),
                            "mpg_gain_lo_pct": float(np.percentile(gain, BAND_PCT[0])),
                            "mpg_gain_hi_pct": float(np.percentile(gain, BAND_PCT[1]))})
            else:
                row.update({k: math.nan for k in ("reduction_lo_pct", "reduction_hi_pct", "mpg_gain_lo_pct",
                                                  "mpg_gain_hi_pct")})
            sf = s.variant.study_fuel_g if cname == study.optimize_cycle else None
            row["study_fuel_g"] = sf if sf is not None else math.nan
            row["study_reduction_pct"] = (100.0 * (study_base - sf) / study_base
                                          if sf is not None and study_base else math.nan)
            # whether the band holds the study's figure (None where the study has none, or there is no band)
            lo, hi, sp = row["reduction_lo_pct"], row["reduction_hi_pct"], row["study_reduction_pct"]
            row["study_in_band"] = bool(lo <= sp <= hi) if math.isfinite(sp) and math.isfinite(lo) else None
            rows.append(row)
    out = pd.DataFrame(rows)
    out["study_in_band"] = out["study_in_band"].astype("boolean")  # null where there is nothing to place
    return out, draws, traces


#: [σ] the sensitivity table moves each assumption to its 2.5 and 97.5 % values
SENSITIVITY_Z = 1.959964


def sensitivity(study: VariantStudy, setups: dict, cycle: DriveCycle, spreads: A.Spreads, table: pd.DataFrame,
                *, workers: int = 2, progress: Progress | None = None) -> pd.DataFrame:
    """Each assumption (``fmtvproc.sim.assumptions``) of each gearbox alone at its 2.5 and 97.5 % values, the
    rest nominal, as the band draws them (per gearbox: the Allison's efficiencies 2σ up and an AMT's 2σ down is
    one of the band's draws, and it does not cancel as the two moved together would): every variant's fuel,
    fuel-mass reduction and mi/gal gain on ``cycle`` against the baseline (run the same way where the gearbox is
    the baseline's), the reduction's swing, and how many σ of that assumption alone would reach the study's
    figure (linear between the two ends; ``table``: ``evaluate``'s, for the nominal runs). Sorted per variant,
    the widest swing first; an assumption of a gearbox neither the variant's nor the baseline's is left out."""
    boxes = {s.transmission: s.params for s in setups.values()}
    moves = [(name, t) for name in A.NAMES for t in sorted(boxes) if A.concerns(name, boxes[t])]
    jobs, keys = [], []
    for name, t in moves:
        for side, z in (("low", -SENSITIVITY_Z), ("high", SENSITIVITY_Z)):
            for vname, s in setups.items():
                if s.transmission == t:
                    jobs.append((A.changed(s.params, name, z * spreads.sd(name, t)), cycle, s.model))
                    keys.append((name, t, side, vname))
    runs = dict(zip(keys, _pool_map(_run, jobs, workers, "assumptions one at a time", progress), strict=True))
    nominal = table[table.cycle == cycle.name].set_index("variant")
    base = study.baseline

    def run_of(key) -> tuple[float, float]:  # (fuel g, mi/gal), nominal where the move is not of its gearbox
        vname = key[-1]
        if key not in runs:
            return float(nominal.loc[vname, "fuel_g"]), float(nominal.loc[vname, "fuel_economy_mpg"])
        fuel, dist = runs[key]
        return fuel, float(setups[vname].model.fuel.mpg(fuel, dist / 1e3))

    rows = []
    for name, t in moves:
        for vname, s in setups.items():
            if vname == base or t not in (s.transmission, setups[base].transmission):
                continue
            row = {"assumption": name, "transmission": t, "label": f"{A.LABELS[name]}, {t}", "unit": A.UNITS[name],
                   "variant": vname, "cycle": cycle.name, "sd": spreads.sd(name, t), "source": spreads.source(name, t),
                   "reduction_nominal_pct": float(nominal.loc[vname, "reduction_pct"])}
            for side in ("low", "high"):
                (fuel, mpg), (ref, ref_mpg) = run_of((name, t, side, vname)), run_of((name, t, side, base))
                row[f"fuel_at_{side}_g"] = fuel
                row[f"reduction_at_{side}_pct"] = 100.0 * (ref - fuel) / ref
                row[f"mpg_gain_at_{side}_pct"] = 100.0 * (mpg / ref_mpg - 1.0)
            row["swing_pct"] = abs(row["reduction_at_high_pct"] - row["reduction_at_low_pct"])
            per_sd = (row["reduction_at_high_pct"] - row["reduction_at_low_pct"]) / (2.0 * SENSITIVITY_Z)
            study_pct = float(nominal.loc[vname, "study_reduction_pct"])
            row["sigmas_to_study"] = ((study_pct - row["reduction_nominal_pct"]) / per_sd
                                      if per_sd != 0 and math.isfinite(study_pct) else math.nan)
            rows.append(row)
    out = pd.DataFrame(rows)
    return out.sort_values(["variant", "swing_pct"], ascending=[True, False], ignore_index=True) if len(out) else out


def schedule_from_config(schedule: ShiftSchedule, n_gears: int) -> Schedule:
    return Schedule.from_pairs(n_gears, dict(schedule.up_kph), dict(schedule.down_kph))


def readings(study: VariantStudy, setups: dict, models: dict, cycle: DriveCycle, baseline_fuel_g: float,
             baseline_distance_km: float, *,
             campaign: CampaignParams | None, schedules: dict, transmissions: dict, workers: int = 2,
             progress: Progress | None = None) -> pd.DataFrame:
    """Each reading's printed schedules under each alternative: fuel on ``cycle``, reduction against the
    baseline's ``baseline_fuel_g``, the study's reduction, and the printed rpm column's error."""
    jobs, rows = [], []
    study_base = study.variant(study.baseline).study_fuel_g
    for rd in study.readings:
        for vname, sname in zip(rd.variants, rd.schedules, strict=True):
            v = study.variant(vname)
            model = models[v.model]
            printed = schedules[sname]
            alternatives = ([("axle_ratio_overall", a) for a in rd.axle_ratio_overall]
                            or [("transmission", t) for t in rd.transmissions])
            for kind, alt in alternatives:
                tr = transmissions[alt] if kind == "transmission" else model.parts.transmission
                axle = alt if kind == "axle_ratio_overall" else (v.axle_ratio_overall or printed.axle_ratio_overall)
                p = _base_params(model, v, campaign, transmission=tr, axle=axle)
                sched = schedule_from_config(printed, p.gear_ratio.size)
                rpm_axle = alt if kind == "axle_ratio_overall" else (printed.rpm_column_axle_ratio_overall
                                                                     or printed.axle_ratio_overall)
                errs = printed_rpm_errors(printed, tr, model.parts.vehicle, rpm_axle)
                worst = max((abs(e["error_pct"]) for e in errs), default=math.nan)
                rows.append({"reading": rd.name, "variant": vname, "schedule": sname, "alternative": kind,
                             "value": str(alt), "transmission": tr.name, "axle_ratio_overall": axle,
                             "rpm_axle_ratio_overall": rpm_axle, "printed_rpm_rows": len(errs),
                             "printed_rpm_max_error_pct": worst,
                             "study_fuel_g": v.study_fuel_g if v.study_fuel_g else math.nan,
                             "study_reduction_pct": (100.0 * (study_base - v.study_fuel_g) / study_base
                                                     if v.study_fuel_g and study_base else math.nan)})
                jobs.append((sched.apply(p), cycle, model))
    results = _pool_map(_run, jobs, workers, "readings of the printed schedules", progress)
    base_distance_km = baseline_distance_km
    for row, (fuel, dist) in zip(rows, results, strict=True):
        row["fuel_g"] = fuel
        row["distance_km"] = dist / 1e3
        row["distance_vs_baseline_pct"] = 100.0 * (dist / 1e3 / base_distance_km - 1.0)
        # per km driven: the printed schedules can leave the truck behind the trace (docs/variants.md)
        row["reduction_per_km_pct"] = 100.0 * (1.0 - fuel / dist * 1e3 * base_distance_km / baseline_fuel_g)
        row["reduction_pct"] = 100.0 * (baseline_fuel_g - fuel) / baseline_fuel_g
        row["reproduces_rpm"] = bool(row["printed_rpm_max_error_pct"] < 0.1)
    return pd.DataFrame(rows)


def schedules_table(setups: dict) -> pd.DataFrame:
    parts = []
    for name, s in setups.items():
        t = s.schedule.table(s.params)
        t.insert(0, "variant", name)
        t["schedule"] = s.schedule_source
        parts.append(t)
    return pd.concat(parts, ignore_index=True)


def optimizer_tables(setups: dict) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    pts, its, curves = [], [], []
    for name, s in setups.items():
        r = s.optimization
        if r is None:
            continue
        for frame, out in ((r.points, pts), (r.iterations, its), (r.curves, curves)):
            f = frame.copy()
            f.insert(0, "variant", name)
            out.append(f)

    def cat(frames):
        return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame({"variant": []})
    return cat(pts), cat(its), cat(curves)


def wheel_power(p: SimParams, wot_speed_rpm, wot_torque_nm, transfer_ratio: float, axle_ratios: dict,
                speed_kph: np.ndarray) -> pd.DataFrame:
    """Road-load power and the wheel power available in top gear [kW] against speed [km/h] for each overall
    axle ratio (study Figures 45/46): P_road = (f0 + f1 V + f2 V²)·V; P_wheel = P_wot(N) × top-gear, transfer case
    and axle efficiencies at N = V × N/V(top gear), zero outside the full-load curve. ``transfer_ratio`` is
    transfer case × rear transfer case (1.2 × 0.84 on the FMTV)."""
    v = np.asarray(speed_kph, float)
    f2 = p.road_load_f2_mech_n_per_kph2 + p.road_load_f2_aero_n_per_kph2
    force = p.road_load_f0_n + p.road_load_f1_n_per_kph * v + f2 * v * v
    out = pd.DataFrame({"vehicle_speed_kph": v, "road_load_power_kw": force * v / KPH_PER_MPS / 1000.0})
    top = int(p.top_gear)
    eta = p.gear_efficiency[top - 1] * p.axle_efficiency * p.transfer_case_efficiency
    for label, axle in axle_ratios.items():
        rpm = v * nv_rpm_per_kph(p.gear_ratio[top - 1] * transfer_ratio * axle, p.rolling_radius_m)
        torque = np.interp(rpm, wot_speed_rpm, wot_torque_nm, left=0.0, right=0.0)
        out[f"wheel_power_{label}_kw"] = torque * rpm * math.pi / 30.0 / 1000.0 * eta
    return out


#: [%] a variant whose distance over a cycle differs from the baseline's by more than this gets a note: its
#: fuel-mass reduction (the study's basis) then mixes fuel and distance; the mi/gal gain does not
FOLLOW_NOTE_PCT = 1.0


def model_words(fitted: bool, effects: list, converter: str | None = None) -> str:
    """Which model the variants ran on, in words (the CLI's and the report's line); ``effects``: the records
    of ``CampaignParams.correlated``; ``converter``: the gearbox the fitted converter curve is for (None: every
    converter is the configs')."""
    if not fitted:
        return "each variant's model config (--no-fitted)"
    words = "each variant's model config with the campaign's fitted road load and fuel map"
    words += (f", the converter stage's curve on {converter}" if converter else
              ", the configs' converter curves (no converter stage result)")
    if not effects:
        return words + " (not correlated: no gap effect carried)"
    return words + ", correlated by the gap stage: " + "; ".join(
        f"{e['effect']} " + ", ".join(f"{k}={v:.4g}" for k, v in e["params"].items()) for e in effects)


def following_notes(table: pd.DataFrame) -> list[str]:
    """Notes on variants that do not drive the baseline's distance (``FOLLOW_NOTE_PCT``)."""
    notes = []
    for r in table.itertuples():
        if abs(r.distance_vs_baseline_pct) > FOLLOW_NOTE_PCT:
            notes.append(f"{r.variant} over {r.cycle} drives {r.distance_vs_baseline_pct:+.1f} % of the baseline's "
                         f"distance ({r.distance_km:.2f} km; power-limited {r.power_limited_s:.0f} s): its fuel-mass "
                         "reduction mixes fuel and distance, its mi/gal gain does not")
    return notes


def with_draws(study: VariantStudy, draws: int) -> VariantStudy:
    """The study with another number of uncertainty draws."""
    from dataclasses import replace

    return replace(study, draws=int(draws))


def power_figures(study: VariantStudy, setups: dict, speed_kph: np.ndarray) -> dict:
    """Road load and top-gear wheel power (Figures 45/46) for each variant whose axle ratio the study changes,
    at that ratio and at every alternative ratio its readings run."""
    out = {}
    for name, s in setups.items():
        axles = [s.variant.axle_ratio_overall] if s.variant.axle_ratio_overall else []
        for rd in study.readings:
            if name in rd.variants:
                axles += list(rd.axle_ratio_overall)
        if not axles:
            continue
        veh = s.model.parts.vehicle
        transfer = veh.transfer_case_ratio * veh.rear_transfer_case_ratio
        out[name] = wheel_power(s.params, s.params.wot_speed_rpm, s.params.wot_torque_nm, transfer,
                                {f"axle {a:g}": a for a in dict.fromkeys(axles)}, speed_kph)
    return out
