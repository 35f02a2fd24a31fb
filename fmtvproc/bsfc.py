"""Engine fuel-rate / BSFC map from drive-cycle data (study §4.4 "Caterpillar C7 BSFC map", steps 1-6, App. 1).

Steps, as in the study:

1. all drive-cycle tests combined into one table (:func:`combine_tests`);
2. time derivatives [%/s] of accelerator pedal (SPN 91) and actual % torque (SPN 513, ``engine_torque_pct``),
   per test (:func:`add_derivatives`). The study's "Rounding functions were applied, 3rd order was final
   choice" is read here as: the derivative is rounded to 3 decimals (a spreadsheet ``ROUND(x, 3)``), which only
   decides what counts as exactly steady; it is *not* read as a 3rd-order smoothing (assumed: the study gives
   nothing more);
3. keep ``|d(%TQ)/dt| <= torque_rate_max_pct_per_s`` (the study: 0.5, 127,353 -> 71,331 rows, 56 %);
4. drop % torque below ``min_torque_pct`` (10 %: deceleration, fuel meter near zero; 51,950 rows, 41 %);
5. drop vehicle speed at or above ``max_speed_kph`` (90 km/h: the speed limiter; 47,774 rows, 37.5 %);
6. ordinary least squares of the fuel-METER rate [kg/h], its first-order lag compensated (below), on the nine
   terms 1, N, N², T, T², N·T, N·T², N²·T, N²·T² (N engine speed [rpm], T brake torque [N·m], docs/contract.md §3)
   (:func:`fit_fuel_rate`), then the grid (:func:`build_map`).

The fuel meter lags the engine (study §4.4: the reason for step 3). Its time constant is estimated from the data,
test by test, as the tau for which a first-order lag of the ECU fuel rate (SPN 183, no meter dynamics) best fits
the meter with free gain and offset (:func:`estimate_meter_lag`); the meter is then de-lagged with the exact
inverse of the discrete lag (:func:`compensate_meter_lag`) and that is the regression's (and the idle model's)
response, ``FIT_COLUMN``. ``analyse(meter_lag_s=0)`` fits the meter as logged, as the study did. On the sample
campaign: tau = 1.651 s (truth 1.649 s), and the map's error against the emulator's truth drops from 9.6 % to
1.8 % (1.6 % with the standing anchor below; docs/bsfc.md).

The study's printed equation (Appendix 1) cannot be evaluated: four of its nine coefficients print as
0.000000 (N·Trq², N²·Trq, N²·Trq²; and -0.000005 N² to one digit), and the torque's unit (N·m, lb-ft, %) is
not stated. Only its R² = 92.3 % and S = 3.119 kg/h are usable as comparison figures.

The regression is done on centred and scaled regressors (n = (N - 1500)/1000, t = (T - 500)/1000) so the
design matrix is well conditioned; the coefficients are then converted exactly to the raw polynomial in N and T
(with their covariance, hence standard errors, t and p, transformed the same way).

Map outside the data (:func:`build_map`), on the grid 600..2600 rpm x 0..1300 N·m:

- ``fitted``: grid nodes inside the convex hull of the filtered (N, T) points: the polynomial;
- ``extrapolated``: above the hull at a speed with fitted nodes, a Willans line (fuel linear in torque)
  fitted on the top ``WILLANS_POINTS`` fitted nodes of that speed, continued from the top fitted node; at a
  speed without any fitted node, linear extrapolation in speed at each torque from the two nearest speeds
  (fuel at constant torque is close to linear in speed), clamped at >= 0;
- ``idle``: between zero brake torque and the lowest fitted node of a speed: the low-torque model, a plane
  fuel = a + b·N + c·T fitted to the steady samples that step 4 removed with 0 <= T (the idle-in-drive and
  light-load points), blended linearly into the lowest fitted node;
- ``overrun``: the T = 0 column, where a negative brake torque lands when a map reader clamps it; its value is
  the low-torque model at T = 0. The fuel cut-off itself (0 kg/h for T < 0 above idle + ``OVERRUN_BAND_RPM``,
  the emulator's and the simulator's rule, study §5.1; with SPN 513 at hand only where the indicated torque
  reads 0 %) is a rule, recorded in the artifact's metadata and applied by :func:`trace_fuel_kgph`.

Then the map is anchored where the truck stands (:func:`anchor_standing_idle`): stopped in drive with the pedal
released, the truck holds one operating point for about a quarter of a drive cycle, and the low-torque plane
need not pass through it (on the independent truck the map was 1-6 % off there, of either sign). The four grid
nodes around the standing samples' median speed and torque move by one amount, so that the samples' mean
residual is zero. Only where the meter's lag is compensated: as logged, the first seconds of every stop read the
lagged fuel of the deceleration before it. On the sample campaign: +0.031 kg/h on the nodes 700/800 rpm x
150/200 N·m; on the independent truck's 30 acceptance seeds the gap's fuel gap after the workflow goes from 0.51
to 0.47 % pooled with the same names (docs/gap.md). Finally every speed row is made non-decreasing in torque
(running maximum) so the map passes :func:`fmtvproc.config.fuel_map.load_fuel_map`.

The engine's idle speed (:func:`standing_idle`): the median engine speed where the truck stands with the pedal
released in the drive-cycle tests, which is what it idles at in the cycle's stops (in drive, against the
converter's load; the engine config's value is an assumed calibration, 700-800 rpm programmable, study §3.1), with
the brake torque the engine gives there. The simulator takes the governor's set speed at which its own
governor stands at that speed under that torque (``sim.params.idle_set_point_rpm``; issue 18: a truck that
idles 37 rpm below the configs' 750 rpm used 0.8 % less fuel over FTP-72 than the model of it, on the
independent truck's tuning seed 3).

Computation only: nothing here reads files, prints or plots.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from itertools import product
from typing import TYPE_CHECKING

import numpy as np

from fmtvproc.errors import InputDataError, NoResultError

if TYPE_CHECKING:  # pandas and the compiled lag are imported where they are used: the options' defaults below are
    import pandas as pd  # read by the command's --help (docs/speed.md)

#: derivative rounding, decimals (the study's "3rd order" rounding, read as ROUND(x, 3); module docstring)
DERIVATIVE_DECIMALS = 3
#: [%/s] default |d(%TQ)/dt| cut-off. The study's 0.5 was on its own CAN rate; on the shipped sample campaign
#: (10 Hz, integer % torque, so central differences come in steps of 5 %/s) 0.5 keeps 52.6 % of rows, 4.9 keeps
#: 55.4 % (the study: 56 %) and then 40.9 % after step 4 (the study: 41 %); 5.0 would jump to 71.8 %
TORQUE_RATE_MAX_PCT_PER_S = 4.9
#: [%] step 4: below this actual % torque the sample is a deceleration (study §4.4 step 4)
MIN_TORQUE_PCT = 10.0
#: [km/h] step 5: at and above this speed the speed limiter upsets torque and fuel (study §4.4 step 5)
MAX_SPEED_KPH = 90.0
#: [rpm], [N·m] the map grid (docs/contract.md §1 bsfc_map; the simulator's fuel-map grid)
SPEED_GRID_RPM = np.arange(600.0, 2601.0, 100.0)
TORQUE_GRID_NM = np.arange(0.0, 1301.0, 50.0)
#: number of top fitted nodes per speed the Willans line is fitted on
WILLANS_POINTS = 3
#: [rpm] fuel cut-off on overrun above idle + this band (the simulator's governor band)
OVERRUN_BAND_RPM = 100.0
#: [%] actual (indicated) % torque below which an overrun sample is taken as cut off (SPN 513 is whole %)
CUTOFF_INDICATED_PCT = 0.5
#: [rpm] default idle speed for the overrun rule (configs/engines/cat_c7.toml calibration.idle_speed_rpm)
IDLE_SPEED_RPM = 750.0
#: standing idle (:func:`standing_idle`): vehicle speed below [km/h], pedal at most [%], engine above [rpm], and
#: the least number of samples (10 s at 10 Hz)
IDLE_STANDING_MAX_KPH = 0.5
IDLE_PEDAL_MAX_PCT = 0.5
IDLE_RUNNING_MIN_RPM = 300.0
IDLE_MIN_SAMPLES = 100
#: centring and scaling of the regressors: n = (N - N0)/NS, t = (T - T0)/TS
SPEED_CENTRE_RPM, SPEED_SCALE_RPM = 1500.0, 1000.0
TORQUE_CENTRE_NM, TORQUE_SCALE_NM = 500.0, 1000.0
#: [rows] Newey-West lag window of the map's covariance: 5 s of 10 Hz samples, past the fuel meter's settling
#: (3 x its ~1.65 s lag) within one steady stretch (assumed)
HAC_MAXLAGS = 50
#: condition number of the scaled design above which a collinearity warning is given (statsmodels' own limit)
CONDITION_WARN = 1000.0
#: (power of N, power of T) of the nine terms, in the study's order
TERMS = ((0, 0), (1, 0), (2, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 1), (2, 2))
TERM_NAMES = ("const", "N", "N^2", "T", "T^2", "N*T", "N*T^2", "N^2*T", "N^2*T^2")
CELL_FLAGS = ("fitted", "extrapolated", "idle", "overrun")
_KW_PER_NM_RPM = math.pi / 30.0 / 1000.0

REQUIRED = ("time_s", "engine_speed_rpm", "engine_torque_pct", "engine_torque_nm", "fuel_flow_kgph",
            "vehicle_speed_kph")
#: channels used when present: the pedal (its derivative, step 2) and the ECU fuel rate (the meter-lag estimate)
OPTIONAL = ("accel_pedal_pct", "fuel_rate_lph")
#: the regression's response: the fuel-meter rate with its first-order lag compensated (:func:`compensate_meter_lag`)
FIT_COLUMN = "fuel_fit_kgph"
#: [s] range and grid step of the search for the fuel meter's time constant (:func:`estimate_meter_lag`)
METER_LAG_MAX_S = 10.0
METER_LAG_GRID_S = 0.05
#: fewest rows with both the meter and the ECU fuel rate for a test's lag estimate
METER_LAG_MIN_ROWS = 600


@dataclass(frozen=True)
class MeterLag:
    """The fuel meter's first-order time constant: the value used and how it was obtained."""

    time_constant_s: float                          # used for the compensation (0: none)
    source: str                                     # "estimated ...", "given", or why there is none
    per_test_s: dict = field(default_factory=dict)  # test -> estimate [s]
    gain: dict = field(default_factory=dict)        # test -> meter [kg/h] per ECU fuel rate [L/h] (~density)
    r_squared: dict = field(default_factory=dict)   # test -> R² of the meter on the lagged ECU rate

    def summary(self) -> dict:
        return {"time_constant_s": self.time_constant_s, "source": self.source,
                "per_test_s": {k: round(v, 4) for k, v in self.per_test_s.items()},
                "gain_kg_per_l": {k: round(v, 5) for k, v in self.gain.items()},
                "r_squared": {k: round(v, 6) for k, v in self.r_squared.items()}}


@dataclass(frozen=True)
class FilterResult:
    """Rows kept after each step (study §4.4 steps 1-5) and the tables."""

    steps: pd.DataFrame        # step, rows, kept_pct (of the combined table)
    filtered: pd.DataFrame     # the rows the regression uses
    low_torque: pd.DataFrame   # steady rows step 4 removed with brake torque >= 0 (the idle model's data)
    meter_lag: MeterLag | None = None  # the lag compensation of the regression's response (analyse)


@dataclass(frozen=True)
class FitResult:
    """The regression: coefficients raw and scaled, statistics, residuals in data order."""

    coefficients: pd.DataFrame   # term, exponent_n, exponent_t, coef, std_err, t, p, coef_scaled, std_err_scaled
    s_kgph: float
    r_squared: float
    r_squared_adj: float
    n_obs: int
    condition_number_scaled: float
    condition_number_raw: float
    warnings: list = field(default_factory=list)
    fitted_kgph: np.ndarray = None
    residuals_kgph: np.ndarray = None
    covariance_scaled_hac: np.ndarray = None  # [(kg/h)^2] of coef_scaled, Newey-West with HAC_MAXLAGS
    standing_anchor: dict | None = None  # what anchor_standing_idle did to the map (None: nothing)

    def predict(self, speed_rpm, torque_nm) -> np.ndarray:
        """Fuel rate [kg/h] of the polynomial at engine speed [rpm] and brake torque [N·m] (scaled form)."""
        return _poly(self.coefficients["coef_scaled"].to_numpy(), speed_rpm, torque_nm)

    def summary(self) -> dict:
        return {"s_kgph": self.s_kgph, "r_squared": self.r_squared, "r_squared_adj": self.r_squared_adj,
                "n_obs": self.n_obs, "condition_number_scaled": self.condition_number_scaled,
                "condition_number_raw": self.condition_number_raw, "warnings": list(self.warnings),
                "standing_anchor": self.standing_anchor}


def _scaled(speed_rpm, torque_nm):
    n = (np.asarray(speed_rpm, float) - SPEED_CENTRE_RPM) / SPEED_SCALE_RPM
    t = (np.asarray(torque_nm, float) - TORQUE_CENTRE_NM) / TORQUE_SCALE_NM
    return n, t


def _design(n, t) -> np.ndarray:
    return np.column_stack([n ** i * t ** j for i, j in TERMS])


def design_scaled(speed_rpm, torque_nm) -> np.ndarray:
    """The nine regressors of the scaled form at engine speed [rpm] and brake torque [N·m], one row per point:
    ``design_scaled(N, T) @ coef_scaled`` is the polynomial's fuel rate [kg/h]."""
    return _design(*_scaled(np.ravel(speed_rpm), np.ravel(torque_nm)))


def _poly(coef_scaled, speed_rpm, torque_nm) -> np.ndarray:
    n, t = _scaled(speed_rpm, torque_nm)
    n, t = np.broadcast_arrays(n, t)
    return sum(c * n ** i * t ** j for c, (i, j) in zip(coef_scaled, TERMS, strict=True))


def _raw_transform() -> np.ndarray:
    """Matrix M with raw = M @ scaled: expands c_ij ((N - N0)/NS)^i ((T - T0)/TS)^j into powers of N and T."""
    index = {term: k for k, term in enumerate(TERMS)}
    m = np.zeros((len(TERMS), len(TERMS)))
    for (i, j), col in index.items():
        for k, ll in product(range(i + 1), range(j + 1)):
            fn = math.comb(i, k) * (-SPEED_CENTRE_RPM) ** (i - k) / SPEED_SCALE_RPM ** i
            ft = math.comb(j, ll) * (-TORQUE_CENTRE_NM) ** (j - ll) / TORQUE_SCALE_NM ** j
            m[index[(k, ll)], col] += fn * ft
    return m


def combine_tests(tables: list[tuple[str, pd.DataFrame]]) -> pd.DataFrame:
    """Step 1: the decoded drive-cycle tables ``(test id, table)`` stacked, with ``test`` and ``order``
    (row number in the combined table, for the residual-vs-order plot). Raises InputDataError for a table
    without a required channel (docs/contract.md §4), NoResultError when there is no table."""
    import pandas as pd

    if not tables:
        raise NoResultError("no drive-cycle table to fit the fuel map on", hint="decode the drive-cycle tests")
    parts = []
    for test, table in tables:
        missing = [c for c in REQUIRED if c not in table.columns]
        if missing:
            raise InputDataError(f"test {test}: missing channel(s) {', '.join(missing)}",
                                 hint="decode the test with its CAN log (EEC1, EC1/engine config) and LapDAQ record")
        cols = [*REQUIRED, *(c for c in OPTIONAL if c in table)]
        parts.append(add_derivatives(table.loc[:, cols]).assign(test=test))
    out = pd.concat(parts, ignore_index=True)
    out["order"] = np.arange(len(out))
    return out


def add_derivatives(table: pd.DataFrame, decimals: int = DERIVATIVE_DECIMALS) -> pd.DataFrame:
    """Step 2: ``torque_rate`` = d(engine_torque_pct)/dt and ``pedal_rate`` = d(accel_pedal_pct)/dt [%/s],
    central differences in ``time_s`` (one test at a time), rounded to ``decimals`` (module docstring)."""
    out = table.copy()
    t = out["time_s"].to_numpy(float)
    for src, dst in (("engine_torque_pct", "torque_rate"), ("accel_pedal_pct", "pedal_rate")):
        if src in out and len(out) > 1:
            out[dst] = np.round(np.gradient(out[src].to_numpy(float), t), decimals)
    return out


def _lag_fit(time_s, meter, ecu) -> tuple[float, float, float] | None:
    """(time constant [s], gain, R²) of the meter on the lagged ECU fuel rate, or None with too few rows."""
    from scipy.optimize import minimize_scalar

    from fmtvproc.lag import first_order_lag

    t, y, x = (np.asarray(v, float) for v in (time_s, meter, ecu))
    ok = np.isfinite(t) & np.isfinite(y) & np.isfinite(x)
    if ok.sum() < METER_LAG_MIN_ROWS:
        return None
    dt = float(np.median(np.diff(t[ok])))
    # short gaps (a dropped frame, a missing LapDAQ line) are bridged linearly; the SSE uses only the real rows
    x = np.interp(t, t[ok], x[ok])

    def fit(tau):
        z = first_order_lag(x, dt, tau)[ok]
        design = np.column_stack([z, np.ones_like(z)])
        coef, *_ = np.linalg.lstsq(design, y[ok], rcond=None)
        return float(np.sum((y[ok] - design @ coef) ** 2)), coef

    grid = np.arange(0.0, METER_LAG_MAX_S + METER_LAG_GRID_S / 2, METER_LAG_GRID_S)
    best = grid[int(np.argmin([fit(tau)[0] for tau in grid]))]
    res = minimize_scalar(lambda tau: fit(tau)[0], method="bounded",
                          bounds=(max(best - METER_LAG_GRID_S, 0.0), best + METER_LAG_GRID_S),
                          options={"xatol": 1e-4})
    tau = float(res.x) if res.fun <= fit(best)[0] else float(best)
    sse, coef = fit(tau)
    r2 = 1.0 - sse / float(np.sum((y[ok] - y[ok].mean()) ** 2))
    return tau, float(coef[0]), r2


def estimate_meter_lag(combined: pd.DataFrame) -> MeterLag:
    """The fuel meter's first-order time constant [s], estimated per test as the tau that best fits the meter
    ``fuel_flow_kgph`` with a first-order lag of the ECU fuel rate ``fuel_rate_lph`` (SPN 183, broadcast every
    100 ms, computed from the injection command and so without the meter's lag). Gain and offset are free: the
    ECU rate is in L/h and its calibration is not trusted, only its timing. The campaign value is the median of
    the tests' estimates. Without the ECU rate in any test the returned constant is 0 (no compensation)."""
    per, gain, r2 = {}, {}, {}
    if "fuel_rate_lph" in combined:
        for test, g in combined.groupby("test", sort=False):
            found = _lag_fit(g["time_s"], g["fuel_flow_kgph"], g["fuel_rate_lph"])
            if found is not None:
                per[test], gain[test], r2[test] = found
    if not per:
        return MeterLag(0.0, "none: no test has the ECU fuel rate (SPN 183) beside the meter; meter lag not "
                             "compensated (give --meter-lag)")
    return MeterLag(float(np.median(list(per.values()))),
                    f"estimated: meter vs first-order lag of the ECU fuel rate, median of {len(per)} tests",
                    per, gain, r2)


def compensate_meter_lag(combined: pd.DataFrame, time_constant_s: float) -> np.ndarray:
    """The meter rate with its first-order lag removed, test by test: the exact inverse of the discrete lag,
    x[i] = (y[i] - a y[i-1]) / (1 - a) with a = exp(-(t[i] - t[i-1]) / tau). It amplifies the meter's own noise
    by about 2 tau / dt (the sample's 0.001 kg/h resolution: to +-0.02 kg/h at tau = 1.65 s, 10 Hz), small
    against the fuel rates fitted. A missing meter sample makes that row and the next missing."""
    out = np.empty(len(combined))
    y_all = combined["fuel_flow_kgph"].to_numpy(float)
    t_all = combined["time_s"].to_numpy(float)
    for idx in combined.groupby("test", sort=False).indices.values():
        y, t = y_all[idx], t_all[idx]
        x = y.copy()
        if time_constant_s > 0.0 and y.size > 1:
            a = np.exp(-np.diff(t) / time_constant_s)
            x[1:] = (y[1:] - a * y[:-1]) / (1.0 - a)
        out[idx] = x
    return out


def filter_steady(combined: pd.DataFrame, *, torque_rate_max_pct_per_s: float | None = TORQUE_RATE_MAX_PCT_PER_S,
                  min_torque_pct: float = MIN_TORQUE_PCT, max_speed_kph: float = MAX_SPEED_KPH) -> FilterResult:
    """Steps 3-5 with the row count after each. ``torque_rate_max_pct_per_s=None`` skips the transient filter
    (the study's "preliminary" model). Rows with a missing value in a used channel are dropped first."""
    import pandas as pd

    total = len(combined)
    valid = combined.dropna(subset=[*REQUIRED, *([FIT_COLUMN] if FIT_COLUMN in combined else [])])
    rows = [("combined", total)]
    if torque_rate_max_pct_per_s is None:
        steady = valid
        rows.append(("transient filter skipped", len(steady)))
    else:
        steady = valid[valid["torque_rate"].abs() <= torque_rate_max_pct_per_s]
        rows.append((f"|d(%TQ)/dt| <= {torque_rate_max_pct_per_s:g} %/s", len(steady)))
    low = steady["engine_torque_pct"] < min_torque_pct
    low_torque = steady[low & (steady["engine_torque_nm"] >= 0)]
    loaded = steady[~low]
    rows.append((f"% torque >= {min_torque_pct:g}", len(loaded)))
    filtered = loaded[loaded["vehicle_speed_kph"] < max_speed_kph]
    rows.append((f"speed < {max_speed_kph:g} km/h", len(filtered)))
    steps = pd.DataFrame(rows, columns=["step", "rows"])
    steps["kept_pct"] = 100.0 * steps["rows"] / max(total, 1)
    return FilterResult(steps=steps, filtered=filtered.reset_index(drop=True),
                        low_torque=low_torque.reset_index(drop=True))


def _response(table: pd.DataFrame) -> np.ndarray:
    """The fitted fuel rate [kg/h]: the lag-compensated meter when :func:`analyse` made it, else the meter."""
    return table[FIT_COLUMN if FIT_COLUMN in table else "fuel_flow_kgph"].to_numpy(float)


def fit_fuel_rate(filtered: pd.DataFrame) -> FitResult:
    """Step 6: OLS of fuel_flow_kgph [kg/h] on the nine terms (module docstring), statsmodels.

    Coefficients are reported for the scaled regressors and, transformed exactly, for the raw N [rpm] and
    T [N·m]; S [kg/h] is the residual standard error. A warning is added when the scaled design's condition
    number exceeds ``CONDITION_WARN`` (collinear terms: coefficients individually unreliable)."""
    import pandas as pd
    from statsmodels.regression.linear_model import OLS  # statsmodels and scipy.stats: for the fit only

    if len(filtered) <= 2 * len(TERMS):
        raise NoResultError(f"only {len(filtered)} steady rows left after filtering, too few for 9 terms",
                            hint="relax the filter thresholds or give more drive-cycle tests")
    speed = filtered["engine_speed_rpm"].to_numpy(float)
    torque = filtered["engine_torque_nm"].to_numpy(float)
    y = _response(filtered)
    x = _design(*_scaled(speed, torque))
    rank = int(np.linalg.matrix_rank(x))
    if rank < x.shape[1]:  # the rows cover too little of the map: the nine terms are not determined
        raise NoResultError(f"the {len(filtered)} steady rows span too little of the engine map for the "
                            f"{x.shape[1]} terms (rank {rank}: speeds {np.nanmin(speed):.0f}-{np.nanmax(speed):.0f} "
                            f"rpm, torques {np.nanmin(torque):.0f}-{np.nanmax(torque):.0f} N·m)",
                            hint="give drive-cycle tests that cover more engine speeds and torques")
    res = OLS(y, x).fit()
    # the rows are 10 Hz samples, strongly autocorrelated: the OLS covariance is optimistic; the Newey-West one
    # is what an uncertainty band on the map must use (variants stage)
    hac = np.asarray(res.get_robustcov_results(cov_type="HAC", maxlags=HAC_MAXLAGS).cov_params())
    m = _raw_transform()
    raw = m @ res.params
    cov = m @ res.cov_params() @ m.T
    se = np.sqrt(np.diag(cov))
    with np.errstate(divide="ignore", invalid="ignore"):
        tval = raw / se
    from scipy import stats

    p = 2 * stats.t.sf(np.abs(tval), res.df_resid)
    coefficients = pd.DataFrame({"term": TERM_NAMES, "exponent_n": [i for i, _ in TERMS],
                                 "exponent_t": [j for _, j in TERMS], "coef": raw, "std_err": se, "t": tval, "p": p,
                                 "coef_scaled": res.params, "std_err_scaled": res.bse})
    cond_scaled = float(np.linalg.cond(x))
    cond_raw = float(np.linalg.cond(_design(speed, torque)))
    warnings = []
    if cond_scaled > CONDITION_WARN:
        warnings.append(f"collinearity: condition number {cond_scaled:.3g} of the scaled design exceeds "
                        f"{CONDITION_WARN:g}; individual coefficients are unreliable")
    warnings.append(f"raw-form design condition number {cond_raw:.3g}: evaluate the raw coefficients in "
                    "double precision with all digits (the study's printed equation lost four of them)")
    return FitResult(coefficients=coefficients, s_kgph=float(np.sqrt(res.scale)), r_squared=float(res.rsquared),
                     r_squared_adj=float(res.rsquared_adj), n_obs=int(res.nobs),
                     condition_number_scaled=cond_scaled, condition_number_raw=cond_raw, warnings=warnings,
                     fitted_kgph=np.asarray(res.fittedvalues), residuals_kgph=np.asarray(res.resid),
                     covariance_scaled_hac=hac)


def fit_low_torque(low_torque: pd.DataFrame) -> np.ndarray:
    """The idle / low-torque model: fuel [kg/h] = a + b·N + c·T (N [rpm], T [N·m]), least squares on the steady
    samples below ``MIN_TORQUE_PCT`` with T >= 0. Returns (a, b, c)."""
    if len(low_torque) < 10:
        raise NoResultError(f"only {len(low_torque)} steady low-torque rows for the idle model",
                            hint="give drive-cycle tests with idle periods")
    n = low_torque["engine_speed_rpm"].to_numpy(float)
    t = low_torque["engine_torque_nm"].to_numpy(float)
    x = np.column_stack([np.ones_like(n), n, t])
    coef, *_ = np.linalg.lstsq(x, _response(low_torque), rcond=None)
    return coef


def build_map(fit: FitResult, filtered: pd.DataFrame, idle_coef, *, speed_grid_rpm=SPEED_GRID_RPM,
              torque_grid_nm=TORQUE_GRID_NM) -> pd.DataFrame:
    """The map in long format: engine_speed_rpm, engine_torque_nm, fuel_kgph, bsfc_gpkwh, cell (one of
    ``CELL_FLAGS``), sorted by speed then torque (rules in the module docstring)."""
    from scipy.spatial import Delaunay

    s = np.asarray(speed_grid_rpm, float)
    q = np.asarray(torque_grid_nm, float)
    ns, nt = np.meshgrid(s, q, indexing="ij")
    hull = Delaunay(filtered[["engine_speed_rpm", "engine_torque_nm"]].to_numpy(float) / [1000.0, 1000.0])
    inside = hull.find_simplex(np.column_stack([ns.ravel(), nt.ravel()]) / 1000.0).reshape(ns.shape) >= 0
    inside[:, 0] = False  # zero brake torque is the overrun/idle edge, never the polynomial
    fuel = np.full(ns.shape, np.nan)
    cell = np.full(ns.shape, "extrapolated", dtype=object)
    fuel[inside] = fit.predict(ns[inside], nt[inside])
    cell[inside] = "fitted"
    a, b, c = idle_coef
    low_model = lambda n, t: np.maximum(a + b * n + c * t, 0.0)  # noqa: E731
    for i in range(s.size):
        cols = np.flatnonzero(inside[i])
        fuel[i, 0] = low_model(s[i], 0.0)
        cell[i, 0] = "overrun"
        if cols.size == 0:
            continue
        lo, hi = cols[0], cols[-1]
        inside[i, lo:hi + 1] = True  # a hole inside a row (hull concavity cannot occur; keep the polynomial)
        fuel[i, lo:hi + 1] = fit.predict(s[i], q[lo:hi + 1])
        cell[i, lo:hi + 1] = "fitted"
        for j in range(1, lo):  # low-torque band: blend the low-torque model into the lowest fitted node
            w = q[j] / q[lo]
            fuel[i, j] = low_model(s[i], q[j]) + w * (fuel[i, lo] - low_model(s[i], q[lo]))
            cell[i, j] = "idle"
        top = cols[-WILLANS_POINTS:] if cols.size >= 2 else cols
        if top.size >= 2:
            slope = np.polyfit(q[top], fuel[i, top], 1)[0]
        else:
            slope = c
        slope = max(slope, c)  # fuel never rises more slowly with torque than at light load (Willans)
        for j in range(hi + 1, q.size):
            fuel[i, j] = fuel[i, hi] + slope * (q[j] - q[hi])
    have = np.flatnonzero(np.any(cell == "fitted", axis=1))
    if have.size < 2:
        raise NoResultError("the steady data cover fewer than two grid speeds", hint="give more drive-cycle data")
    for i in range(s.size):  # speeds without data: linear in speed from the two nearest rows with data
        if i in have:
            continue
        k = have[:2] if i < have[0] else have[-2:] if i > have[-1] else None
        if k is None:  # a gap inside: interpolate between neighbours
            lo_k, hi_k = have[have < i].max(), have[have > i].min()
            k = np.array([lo_k, hi_k])
        w = (s[i] - s[k[0]]) / (s[k[1]] - s[k[0]])
        row = (1 - w) * fuel[k[0]] + w * fuel[k[1]]
        fuel[i, 1:] = np.maximum(row[1:], 0.0)
        cell[i, 1:] = "extrapolated"
    return _map_frame(s, q, fuel, cell)


def _map_frame(s: np.ndarray, q: np.ndarray, fuel: np.ndarray, cell: np.ndarray) -> pd.DataFrame:
    """The long-format map of the grid ``s`` [rpm] x ``q`` [N·m] with fuel [kg/h] (2-D), each speed row made
    non-decreasing in torque (running maximum, fuel >= 0), and its BSFC [g/kWh]."""
    import pandas as pd

    ns, nt = np.meshgrid(s, q, indexing="ij")
    fuel = np.maximum.accumulate(np.maximum(fuel, 0.0), axis=1)
    power_kw = ns * nt * _KW_PER_NM_RPM
    with np.errstate(divide="ignore", invalid="ignore"):
        bsfc = np.where(power_kw > 0, fuel * 1000.0 / power_kw, np.nan)
    return pd.DataFrame({"engine_speed_rpm": ns.ravel(), "engine_torque_nm": nt.ravel(),
                         "fuel_kgph": np.round(fuel.ravel(), 6), "bsfc_gpkwh": np.round(bsfc.ravel(), 4),
                         "cell": np.asarray(cell).ravel().astype(str)})


def map_grid(table: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(speed [rpm], torque [N·m], fuel [kg/h] 2-D, cell flags 2-D) of a long-format map table."""
    s = np.unique(table["engine_speed_rpm"].to_numpy())
    q = np.unique(table["engine_torque_nm"].to_numpy())
    t = table.sort_values(["engine_speed_rpm", "engine_torque_nm"])
    return (s, q, t["fuel_kgph"].to_numpy().reshape(s.size, q.size),
            t["cell"].to_numpy().reshape(s.size, q.size))


def trace_fuel_kgph(fuel_map, speed_rpm, torque_nm, *, torque_pct=None, idle_speed_rpm: float = IDLE_SPEED_RPM,
                    overrun_band_rpm: float = OVERRUN_BAND_RPM) -> np.ndarray:
    """Fuel rate [kg/h] along a trace: the map (a :class:`~fmtvproc.config.fuel_map.FuelMap`) at engine speed
    [rpm] and brake torque [N·m]. On overrun (T < 0): 0 kg/h above idle + band (the fuel cut-off, study §5.1),
    the T = 0 value at and below. With ``torque_pct`` (SPN 513, actual % torque, which is *indicated* torque)
    the cut-off applies only where it reads 0 %: a negative brake torque with positive indicated torque is a
    partly fuelled engine (a light pedal on a descent, the start of a tip-in), given the T = 0 value; on the
    sample campaign the lag-compensated meter reads 0.02 kg/h on the cut-off rows and 2.3 kg/h on those
    (docs/bsfc.md). Missing samples give 0 (speed: the idle value)."""
    n = np.nan_to_num(np.asarray(speed_rpm, float), nan=idle_speed_rpm)
    t = np.nan_to_num(np.asarray(torque_nm, float), nan=-1.0)
    fuel = np.asarray(fuel_map.fuel_kgph_at(n, np.maximum(t, 0.0)), float)
    cut = (t < 0) & (n > idle_speed_rpm + overrun_band_rpm)
    if torque_pct is not None:
        cut &= np.nan_to_num(np.asarray(torque_pct, float), nan=0.0) < CUTOFF_INDICATED_PCT
    return np.where(cut, 0.0, fuel)


@dataclass(frozen=True)
class StandingIdle:
    """The engine speed where the truck stands with the pedal released (module docstring): median, quartile
    spread [rpm], the median brake torque there [N·m] (what the idle governor carries: friction aside, the
    accessories and a converter's load) and the samples it rests on."""

    speed_rpm: float
    iqr_rpm: float
    torque_nm: float
    samples: int

    def as_dict(self) -> dict:
        return {"speed_rpm": self.speed_rpm, "iqr_rpm": self.iqr_rpm, "torque_nm": self.torque_nm,
                "samples": self.samples}


def _standing(speed_kph: np.ndarray, pedal_pct: np.ndarray, engine_speed_rpm: np.ndarray) -> np.ndarray:
    """Where the truck stands with the pedal released and its engine running (the standing idle's samples)."""
    return (speed_kph < IDLE_STANDING_MAX_KPH) & (pedal_pct <= IDLE_PEDAL_MAX_PCT) \
        & (engine_speed_rpm > IDLE_RUNNING_MIN_RPM)


def standing_idle(tables: list[tuple[str, pd.DataFrame]]) -> StandingIdle | None:
    """The idle speed of the drive-cycle tests (module docstring); None with fewer than ``IDLE_MIN_SAMPLES``
    standing samples (or without the speed, pedal and engine-speed channels)."""
    speeds, torques = [], []
    for _, t in tables:
        if not {"vehicle_speed_kph", "accel_pedal_pct", "engine_speed_rpm", "engine_torque_nm"} <= set(t.columns):
            continue
        v, pedal = t["vehicle_speed_kph"].to_numpy(float), t["accel_pedal_pct"].to_numpy(float)
        rpm, torque = t["engine_speed_rpm"].to_numpy(float), t["engine_torque_nm"].to_numpy(float)
        k = _standing(v, pedal, rpm) & np.isfinite(torque)
        speeds.append(rpm[k])
        torques.append(torque[k])
    x = np.concatenate(speeds) if speeds else np.array([])
    if x.size < IDLE_MIN_SAMPLES:
        return None
    q1, med, q3 = np.quantile(x, [0.25, 0.5, 0.75])
    return StandingIdle(speed_rpm=float(med), iqr_rpm=float(q3 - q1), torque_nm=float(np.median(np.concatenate(
        torques))), samples=int(x.size))


def anchor_standing_idle(table: pd.DataFrame, combined: pd.DataFrame) -> tuple[pd.DataFrame, dict | None]:
    """The map with its idle cells at the standing idle moved so that the map gives the measured fuel there.

    The truck stands in drive, pedal released, for about a quarter of a drive cycle, all of it at one operating
    point that the low-torque plane (fitted on every steady light-load sample) need not hit. The mean fitted
    response of the standing samples against the map's bilinear value at their (N, T) is put, as one amount A,
    on the grid nodes within one step of their median speed and torque (the four that carry them), with A such
    that the standing samples' mean residual is zero. Returns the map and what was done (None: too few standing
    samples, or most of them outside those nodes' cells)."""
    v = combined["vehicle_speed_kph"].to_numpy(float)
    pedal = combined["accel_pedal_pct"].to_numpy(float)
    n = combined["engine_speed_rpm"].to_numpy(float)
    t = combined["engine_torque_nm"].to_numpy(float)
    y = _response(combined)
    k = _standing(v, pedal, n) & (t >= 0) & np.isfinite(y) & np.isfinite(n) & np.isfinite(t)
    if k.sum() < IDLE_MIN_SAMPLES:
        return table, None
    s, q, fuel, cell = map_grid(table)
    fuel = np.array(fuel, float)
    nk, tk = np.clip(n[k], s[0], s[-1]), np.clip(t[k], q[0], q[-1])
    centre_rpm, centre_nm = float(np.median(nk)), float(np.median(tk))
    hat = ((np.abs(s - centre_rpm) < s[1] - s[0])[:, None] & (np.abs(q - centre_nm) < q[1] - q[0])[None, :]) \
        .astype(float)
    from scipy.interpolate import RegularGridInterpolator

    def at(grid):
        return RegularGridInterpolator((s, q), grid)(np.column_stack([nk, tk]))

    reach = float(np.mean(at(hat)))
    before = float(np.mean(y[k] - at(fuel)))
    if reach < 0.5:
        return table, None
    amount = before / reach
    out = _map_frame(s, q, fuel + amount * hat, cell)
    fuel = map_grid(out)[2]
    return out, {"samples": int(k.sum()), "speed_rpm": centre_rpm, "torque_nm": centre_nm,
                 "residual_before_kgph": before, "amount_kgph": amount,
                 "residual_after_kgph": float(np.mean(y[k] - at(fuel)))}


def analyse(tables: list[tuple[str, pd.DataFrame]], *, meter_lag_s: float | None = None,
            **thresholds) -> tuple[FilterResult, FitResult, pd.DataFrame]:
    """Steps 1-6 and the map: (filter result, fit, map table). ``thresholds`` go to :func:`filter_steady`.

    The regression's response is the fuel-meter rate with its first-order lag compensated
    (:func:`compensate_meter_lag`), the time constant ``meter_lag_s`` [s] given, or estimated from the data when
    None (:func:`estimate_meter_lag`); 0 fits the meter as logged (the study's procedure)."""
    combined = combine_tests(tables)
    if meter_lag_s is None:
        lag = estimate_meter_lag(combined)
    elif meter_lag_s < 0 or not math.isfinite(meter_lag_s):
        raise InputDataError(f"meter lag {meter_lag_s} s: must be a finite time constant >= 0",
                             hint="give --meter-lag 0 to fit the meter as logged, or leave it out to estimate it")
    else:
        lag = MeterLag(float(meter_lag_s), "given" if meter_lag_s > 0 else "none: given as 0 (meter as logged)")
    combined[FIT_COLUMN] = compensate_meter_lag(combined, lag.time_constant_s)
    filt = filter_steady(combined, **thresholds)
    filt = FilterResult(steps=filt.steps, filtered=filt.filtered, low_torque=filt.low_torque, meter_lag=lag)
    fit = fit_fuel_rate(filt.filtered)
    if lag.time_constant_s <= 0.0 and lag.source.startswith("none: no test"):
        fit.warnings.append(lag.source)
    idle = fit_low_torque(filt.low_torque)
    table = build_map(fit, filt.filtered, idle)
    if lag.time_constant_s <= 0.0:  # the meter as logged (the study's procedure): its stops carry the lag
        return filt, fit, table
    anchored, anchor = anchor_standing_idle(table, combined)
    return filt, replace(fit, standing_anchor=anchor), anchored
