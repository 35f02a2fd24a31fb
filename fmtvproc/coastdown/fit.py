"""Least-squares road-load fits of the coast-down equation of motion (study §4.2), per run and pooled.

    M_e · (−dV/dt) − M g dh/ds = D_m,std / K_m + ½ ρ A V_r² (a0 + a1 Y + a2 Y² + a3 Y³ + a4 Y⁴)

with D_m,std = A + B V + C V² [N, V in m/s], K_m the mechanical correction of the day and ρ the day's measured
air density (``aero = "density"``), or the reference density over the study's K_a (``aero = "k_a"``) — never
both. The regressors carry the corrections, so A, B, C and a0…a4 come out at standard conditions.

Identifiability (what a fit may estimate is decided from its data, never assumed):
- the yaw terms need valid points reaching ``min_yaw_span_deg`` and a well-conditioned design;
- in still air V_r = V, so C·V² and the a0 term are the same column; a wind that is constant along one run
  keeps them collinear too (V_r² = V² + 2wV + w² lies in the span of 1, V, V²). Only runs in opposite
  directions (w changes sign) or gusts separate them. A run that cannot separate them reports their sum at
  test conditions (``f2_test_n_per_kph2``) and leaves C and a0 missing; a pooled fit that cannot is refused.
Standard errors are heteroscedasticity-and-autocorrelation consistent (Newey-West, 5 s of lags): 10 Hz
coast-down residuals are strongly autocorrelated and plain OLS errors would be several times too small.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fmtvproc.coastdown.corrections import aero_factor, mechanical_factor
from fmtvproc.coastdown.run import PreparedRun
from fmtvproc.config.coastdown import CoastdownSettings
from fmtvproc.constants import G_MPS2, KPH_PER_MPS
from fmtvproc.sim.params import air_density_kg_m3

HAC_LAG_S = 5.0  # Newey-West lag window [s]: the moving average plus the gusts' correlation time


@dataclass(frozen=True)
class VehicleMass:
    """Masses and area the equation of motion needs."""

    mass_kg: float  # M, for the grade term
    effective_mass_kg: float  # M_e = M + (I_f + I_r)/R², study §4.2
    frontal_area_m2: float


@dataclass(frozen=True)
class DayConditions:
    """The day's mean air temperature and pressure over its runs (study §4.5: averaged for the test) and the
    factors derived from them."""

    day: str
    temp_c: float
    baro_kpa: float
    k_m: float
    k_a: float
    air_density_kg_m3: float


def day_conditions(day: str, runs: list[PreparedRun], settings: CoastdownSettings) -> DayConditions:
    weights = np.array([max(r.duration_s, 1e-9) for r in runs])
    temp = float(np.average([r.temp_c for r in runs], weights=weights))
    baro = float(np.average([r.baro_kpa for r in runs], weights=weights))
    return DayConditions(
        day=day, temp_c=temp, baro_kpa=baro,
        k_m=float(mechanical_factor(temp, coeff_per_c=settings.mech_temp_coeff_per_c,
                                    reference_temp_c=settings.reference_temp_c)),
        k_a=float(aero_factor(temp, baro, reference_temp_c=settings.reference_temp_c,
                              reference_baro_kpa=settings.reference_baro_kpa, kelvin_offset=settings.kelvin_offset)),
        air_density_kg_m3=air_density_kg_m3(temp, baro))


def reference_density_kg_m3(settings: CoastdownSettings) -> float:
    return air_density_kg_m3(settings.reference_temp_c, settings.reference_baro_kpa)


def aero_density_kg_m3(cond: DayConditions, settings: CoastdownSettings) -> float:
    """The density the aerodynamic term uses on a day: measured (``aero = "density"``) or the reference density
    over the study's K_a (``aero = "k_a"``) — one correction, never both."""
    if settings.aero == "density":
        return cond.air_density_kg_m3
    return reference_density_kg_m3(settings) / cond.k_a


@dataclass
class Fit:
    """One fit: estimates at standard conditions (SI inside, reported in km/h units by ``road_load``)."""

    scope: str
    terms: tuple[str, ...] = ()
    params: dict = field(default_factory=dict)
    se: dict = field(default_factory=dict)
    correlation: dict = field(default_factory=dict)  # "x,y" -> r
    condition: float = float("nan")
    n_points: int = 0
    n_runs: int = 0
    residual_sd_n: float = float("nan")
    missing: dict = field(default_factory=dict)  # parameter -> why it is not estimated
    refused: str | None = None

    def road_load(self, settings: CoastdownSettings, frontal_area_m2: float) -> dict:
        """Still-air road load at standard conditions, F = f0 + f1 V + f2 V² with V in km/h, and standard
        errors; f2 = (C + ½ ρ_ref A a0)/3.6² needs both C and a0."""
        out = {k: float("nan") for k in ("f0_n", "f1_n_per_kph", "f2_n_per_kph2",
                                        "f0_se_n", "f1_se_n_per_kph", "f2_se_n_per_kph2")}
        if self.refused or "A" not in self.params:
            return out
        out["f0_n"], out["f0_se_n"] = self.params["A"], self.se["A"]
        out["f1_n_per_kph"], out["f1_se_n_per_kph"] = self.params["B"] / KPH_PER_MPS, self.se["B"] / KPH_PER_MPS
        if "C" in self.params and "a0" in self.params:
            q = 0.5 * reference_density_kg_m3(settings) * frontal_area_m2
            cov = self.correlation.get("C,a0", 0.0) * self.se["C"] * self.se["a0"]
            out["f2_n_per_kph2"] = (self.params["C"] + q * self.params["a0"]) / KPH_PER_MPS**2
            out["f2_se_n_per_kph2"] = float(np.sqrt(max(self.se["C"] ** 2 + (q * self.se["a0"]) ** 2 + 2 * q * cov,
                                                        0.0))) / KPH_PER_MPS**2
        return out


def _rows(runs: list[PreparedRun], conds: dict[str, DayConditions], vehicle: VehicleMass,
          settings: CoastdownSettings) -> dict[str, np.ndarray]:
    """Response [N] and regressors of every valid point, in SI."""
    parts = {k: [] for k in ("y", "v", "k_m", "q", "yaw", "vr")}
    for r in runs:
        m = r.valid
        c = conds[r.source.day]
        v = r.speed_kph[m] / KPH_PER_MPS
        vr = r.rel_wind_kph[m] / KPH_PER_MPS
        rho = aero_density_kg_m3(c, settings)
        parts["y"].append(vehicle.effective_mass_kg * r.decel_mps2[m]
                          - vehicle.mass_kg * G_MPS2 * r.grade_pct[m] / 100.0)
        parts["v"].append(v)
        parts["vr"].append(vr)
        parts["k_m"].append(np.full(v.size, c.k_m))
        parts["q"].append(0.5 * rho * vehicle.frontal_area_m2 * vr**2)
        parts["yaw"].append(r.yaw_deg[m])
    return {k: np.concatenate(v) if v else np.array([]) for k, v in parts.items()}


def _columns(rows: dict, terms: tuple[str, ...]) -> np.ndarray:
    cols = []
    for t in terms:
        if t == "A":
            cols.append(1.0 / rows["k_m"])
        elif t == "B":
            cols.append(rows["v"] / rows["k_m"])
        elif t == "C":
            cols.append(rows["v"] ** 2 / rows["k_m"])
        elif t == "f2_test":
            cols.append(rows["v"] ** 2)
        else:  # a<k>
            cols.append(rows["q"] * rows["yaw"] ** int(t[1:]))
    return np.column_stack(cols)


def scaled_condition(x: np.ndarray) -> float:
    """Condition number of the design with unit-length columns (Belsley's collinearity diagnostic)."""
    norms = np.linalg.norm(x, axis=0)
    if (norms == 0).any():
        return float("inf")
    return float(np.linalg.cond(x / norms))


def _ols(rows: dict, terms: tuple[str, ...], lag: int) -> tuple[dict, dict, dict, float]:
    from statsmodels.regression.linear_model import OLS  # not statsmodels.api: it imports all statsmodels (1.3 s)

    x = _columns(rows, terms)
    norms = np.linalg.norm(x, axis=0)
    res = OLS(rows["y"], x / norms).fit(cov_type="HAC", cov_kwds={"maxlags": lag})
    params = np.asarray(res.params) / norms
    cov = np.asarray(res.cov_params()) / np.outer(norms, norms)
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    corr = {}
    for i, a in enumerate(terms):
        for j, b in enumerate(terms):
            if j > i and se[i] > 0 and se[j] > 0:
                corr[f"{a},{b}"] = float(cov[i, j] / (se[i] * se[j]))
    return ({t: float(p) for t, p in zip(terms, params, strict=True)},
            {t: float(s) for t, s in zip(terms, se, strict=True)}, corr, float(np.sqrt(res.scale)))


def fit(scope: str, runs: list[PreparedRun], conds: dict[str, DayConditions], vehicle: VehicleMass,
        settings: CoastdownSettings, *, pooled: bool) -> Fit:
    """Fit what the points identify (module docstring); a pooled fit that cannot separate C and a0 is refused."""
    rows = _rows(runs, conds, vehicle, settings)
    out = Fit(scope=scope, n_points=int(rows["y"].size), n_runs=len(runs))
    if out.n_points < settings.min_points:
        out.refused = f"only {out.n_points} valid points (needs {settings.min_points})"
        return out
    yaw_terms = tuple(f"a{k}" for k in settings.yaw_powers if k > 0)
    span = float(np.max(np.abs(rows["yaw"])))
    base = ("A", "B", "C", "a0")
    terms = base + yaw_terms
    if yaw_terms and span < settings.min_yaw_span_deg:
        out.missing.update({t: f"valid points reach only |yaw| {span:.1f} deg (needs {settings.min_yaw_span_deg:g})"
                            for t in yaw_terms})
        terms = base
    cond = scaled_condition(_columns(rows, terms))
    if terms != base and cond > settings.max_condition:
        out.missing.update({t: f"yaw terms not identifiable: condition number {cond:.0f} > "
                               f"{settings.max_condition:g}" for t in yaw_terms})
        terms = base
        cond = scaled_condition(_columns(rows, terms))
    if cond > settings.max_condition:
        why = (f"C·V² and the a0 term are not separable (condition number {cond:.0f} > {settings.max_condition:g}): "
               "the relative wind follows the vehicle speed")
        if pooled:
            out.refused = why + "; pool runs in both directions with some along-track wind"
            out.condition = cond
            return out
        out.missing.update({"C": why, "a0": why})
        terms = ("A", "B", "f2_test")
        cond = scaled_condition(_columns(rows, terms))
    for t in ("a1", "a2", "a3", "a4"):
        if t not in terms and t not in out.missing:
            out.missing[t] = "symmetric yaw model (settings aero.yaw_powers)"
    step = np.median(np.concatenate([np.diff(r.time_s) for r in runs])) if runs else 0.1
    out.terms = terms
    out.params, out.se, out.correlation, out.residual_sd_n = _ols(rows, terms, max(int(HAC_LAG_S / step), 1))
    out.condition = cond
    return out
