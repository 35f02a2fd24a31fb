"""The analysis model from a campaign's fitted parameters, and draws of their uncertainty.

The parameter stages write (DESIGN.md §1, ``build/<campaign>/params/``): the still-air road load at standard
conditions (``roadload.parquet``, coastdown stage, the row marked ``selected``), the fuel map (``bsfc_map.parquet``
with its regression in ``bsfc_fit.parquet``, bsfc stage) and the measured shift schedule
(``shift_schedule.parquet``, shifts stage), and the torque converter's curve (``converter.parquet``, converter
stage, where it ran). ``CampaignParams.apply`` puts the road load, the map with the engine's standing idle speed
(bsfc stage) and, on the gearbox they were measured on, the converter and the shift timing (delay and duration,
shifts stage) into a model's parameter set in place of the configs' values; ``measured_schedule`` gives the
schedule. A campaign correlated by
the gap stage (``build/<campaign>/gap/accepted.parquet``) also carries the truck's own effects the gap accepted
(accessory, payload, speed limiter, fuel cut-off, lock-up: ``effects.VEHICLE_EFFECTS``); ``CampaignParams.apply``
adds them after the road load and the map.

Uncertainty (``CampaignParams.draw``), for paired comparisons (the same draw for every variant):

- road load: (A, B, C, a0) from a normal law with the coastdown fit's standard errors and correlations (HAC,
  coastdown stage); f0 = A, f1 = B, the mechanical f2 = C, the aerodynamic f2 scaled with a0;
- fuel map: the regression's scaled coefficients from a normal law with their Newey-West covariance (bsfc
  stage); the change of the polynomial is added at every fitted node, carried to the idle and extrapolated nodes
  of a speed row from its nearest fitted node (they are built from those nodes), never to the overrun edge;
  the map is then kept >= 0 and non-decreasing in torque as the bsfc stage keeps it;
- what the model assumes and the campaign does not measure (the converter, an AMT's shift and launch, the gearbox
  efficiencies: ``fmtvproc.sim.assumptions``), per gearbox, applied after the campaign's parameters (the
  converter's spread on the converter stage's curve where it ran, from its standard errors).

Pure computation except the readers at the bottom, which take paths and raise our errors.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fmtvproc import bsfc as B
from fmtvproc.artifacts import Artifact, read_table
from fmtvproc.config.fuel_map import ARTIFACT_COLUMNS as FUEL_MAP_COLUMNS
from fmtvproc.config.fuel_map import FuelMap, fuel_map_from_artifact
from fmtvproc.config.shift_schedule import order_problems
from fmtvproc.errors import InputDataError, NoResultError
from fmtvproc.sim import assumptions as A
from fmtvproc.sim import effects as E
from fmtvproc.sim.params import SimParams, idle_set_point_rpm
from fmtvproc.sim.schedule import Schedule

_RL_TERMS = ("A", "B", "C", "a0")


@dataclass(frozen=True, eq=False)
class RoadLoad:
    """Still-air road load at standard conditions: f0 [N], f1 [N/(km/h)], f2 split into a mechanical and an
    aerodynamic part [N/(km/h)²]; ``mean``/``cov`` of (A [N], B [N/(km/h)], C [N/(km/h)²], a0 [-])."""

    f0_n: float
    f1_n_per_kph: float
    f2_mech_n_per_kph2: float
    f2_aero_n_per_kph2: float
    mean: np.ndarray
    cov: np.ndarray

    def apply(self, p: SimParams) -> SimParams:
        return p.with_(road_load_f0_n=self.f0_n, road_load_f1_n_per_kph=self.f1_n_per_kph,
                       road_load_f2_mech_n_per_kph2=self.f2_mech_n_per_kph2,
                       road_load_f2_aero_n_per_kph2=self.f2_aero_n_per_kph2)

    def drawn(self, rng: np.random.Generator) -> RoadLoad:
        a, b, c, a0 = rng.multivariate_normal(self.mean, self.cov)
        aero = self.f2_aero_n_per_kph2 * a0 / self.mean[3]
        return RoadLoad(f0_n=a, f1_n_per_kph=b, f2_mech_n_per_kph2=c, f2_aero_n_per_kph2=aero, mean=self.mean,
                        cov=self.cov)


@dataclass(frozen=True, eq=False)
class FittedMap:
    """The bsfc stage's map with what is needed to draw it: the regressors at every node (``design``), which
    node takes the change of which fitted node (``carry``, -1: none) and the coefficients' covariance."""

    fuel_map: FuelMap
    coef_scaled: np.ndarray
    cov_scaled: np.ndarray
    design: np.ndarray  # (nodes, 9)
    carry: np.ndarray  # (speeds, torques) -> flat index of the fitted node whose change a node takes, or -1
    # the engine's standing idle [rpm] and its brake torque there [N·m] (NaN: not read; the model keeps its own)
    idle_speed_rpm: float = math.nan
    idle_torque_nm: float = math.nan

    def apply(self, p: SimParams, fuel_kgph: np.ndarray | None = None) -> SimParams:
        """The map (or a draw's) and the idle governor's set speed at which the model stands where the truck
        stood (``idle_set_point_rpm`` on the model's own full-load and friction curves)."""
        m = self.fuel_map
        p = p.with_(fuel_speed_rpm=np.asarray(m.speed_rpm, float), fuel_torque_nm=np.asarray(m.torque_nm, float),
                    fuel_kgph=np.ascontiguousarray(m.fuel_kgph if fuel_kgph is None else fuel_kgph, dtype=float))
        if not (math.isfinite(self.idle_speed_rpm) and math.isfinite(self.idle_torque_nm)):
            return p
        return p.with_(idle_speed_rpm=idle_set_point_rpm(p, self.idle_speed_rpm, self.idle_torque_nm))

    def drawn_fuel_kgph(self, rng: np.random.Generator) -> np.ndarray:
        delta_coef = rng.multivariate_normal(np.zeros(self.coef_scaled.size), self.cov_scaled)
        node_delta = self.design @ delta_coef
        shape = self.carry.shape
        delta = np.where(self.carry >= 0, node_delta[np.maximum(self.carry, 0).ravel()].reshape(shape), 0.0)
        fuel = np.maximum(np.asarray(self.fuel_map.fuel_kgph) + delta, 0.0)
        return np.maximum.accumulate(fuel, axis=1)


@dataclass(frozen=True, eq=False)
class FittedConverter:
    """The converter stage's curve (``params/converter.parquet``) for the gearbox it was measured on: K and TR at
    each speed ratio as the model takes them (fitted where the data cover them, the configs' shape beyond)."""

    transmission: str
    sr: np.ndarray
    torque_ratio: np.ndarray
    k_factor_rpm_per_sqrt_nm: np.ndarray
    covered: np.ndarray
    # relative standard errors of K and of TR - 1 over the covered speed ratios (NaN: the file has none)
    k_rel_sd: float = math.nan
    multiplication_rel_sd: float = math.nan

    def apply(self, p: SimParams, transmission: str) -> SimParams:
        """``p`` with this curve when its gearbox is the one measured; other gearboxes keep their own."""
        if transmission != self.transmission:
            return p
        return p.with_(tc_speed_ratio=np.asarray(self.sr, float), tc_torque_ratio=np.asarray(self.torque_ratio, float),
                       tc_capacity_factor=np.asarray(self.k_factor_rpm_per_sqrt_nm, float))


@dataclass(frozen=True)
class FittedShiftTiming:
    """The shifts stage's timing of the gearbox it was measured on: how long it shifts after passing its schedule's
    speed, and how long a shift takes [s]."""

    transmission: str
    delay_s: float
    duration_s: float

    def apply(self, p: SimParams, transmission: str) -> SimParams:
        if transmission != self.transmission:
            return p
        return p.with_(shift_delay_s=self.delay_s, shift_duration_s=self.duration_s)


@dataclass(frozen=True, eq=False)
class Draw:
    """One joint draw of the fitted parameters' uncertainty (module docstring)."""

    road_load: RoadLoad
    fuel_kgph: np.ndarray
    assumptions: A.AssumptionDraw

    def apply(self, p: SimParams, campaign: CampaignParams, transmission: str) -> SimParams:
        """``campaign.apply`` with this draw's road load and map on a model's own parameters ``p`` (the payload's
        tyre load scales the drawn road load), then this draw's assumptions for the gearbox."""
        p = campaign.apply(p, transmission=transmission, road_load=self.road_load, fuel_kgph=self.fuel_kgph)
        return self.assumptions.apply(p, transmission)


@dataclass(frozen=True, eq=False)
class CampaignParams:
    """A campaign's fitted road load and fuel map, the gap stage's accepted vehicle effects (``correlated``:
    records ``{"effect", "params"}``, empty when the model is not correlated), and the files they came from."""

    road_load: RoadLoad
    fitted_map: FittedMap
    sources: tuple[Path, ...]
    correlated: tuple = ()
    converter: FittedConverter | None = None
    shift_timing: FittedShiftTiming | None = None

    def apply(self, p: SimParams, *, transmission: str, road_load: RoadLoad | None = None,
              fuel_kgph: np.ndarray | None = None) -> SimParams:
        """A model's own parameters (of the gearbox ``transmission``) with the fitted road load and map (or a
        draw's) and the engine's idle speed, the fitted converter and shift timing where they are that gearbox's,
        then the vehicle effects."""
        p = self.fitted_map.apply((road_load or self.road_load).apply(p), fuel_kgph)
        if self.converter is not None:
            p = self.converter.apply(p, transmission)
        if self.shift_timing is not None:
            p = self.shift_timing.apply(p, transmission)
        return E.apply_all(p, E.vehicle_effects(self.correlated, p)) if self.correlated else p

    def correlated_by(self, accepted, source: Path) -> CampaignParams:
        """These parameters with the vehicle effects among a gap stage's ``accepted`` records."""
        mine = tuple({"effect": a["effect"], "params": dict(a["params"])} for a in accepted
                     if a["effect"] in E.VEHICLE_EFFECTS)
        return replace(self, correlated=mine, sources=(*self.sources, source))

    def spreads(self) -> A.Spreads:
        """The assumptions' spreads, the converter's from the converter stage's fit where it has them."""
        c = self.converter
        fitted = {} if c is None or not (math.isfinite(c.k_rel_sd) and math.isfinite(c.multiplication_rel_sd)) \
            else {c.transmission: (c.k_rel_sd, c.multiplication_rel_sd)}
        return A.Spreads(fitted)

    def draw(self, rng: np.random.Generator, transmissions: list[str]) -> Draw:
        return Draw(road_load=self.road_load.drawn(rng), fuel_kgph=self.fitted_map.drawn_fuel_kgph(rng),
                    assumptions=A.draw(rng, transmissions, self.spreads()))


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
    for i, a in enumerate(_RL_TERMS):
        for j, b in enumerate(_RL_TERMS):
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


def read_campaign_params(params_dir: Path, *, converter: bool = True) -> CampaignParams:
    """Road load and fuel map of a campaign's ``params/`` folder, its shift timing where the shifts stage read
    one, and (``converter``) its converter curve where the converter stage ran (else the configs' curve stays); a
    missing file says which stage writes it."""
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
    if converter and (params_dir / "converter.parquet").is_file():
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
