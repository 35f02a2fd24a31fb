"""Where the model and the truck disagree, and which missing effect explains it (the study's §6.4 open question).

Study §6.4: the baseline model used 114 g more fuel than the truck, mostly between 200 and 300 s near 90 km/h,
and "despite significant efforts" the cause was not found. Here every measured drive-cycle test is simulated
with the analysis model at the test's own conditions and compared column by column; candidate effects (the
simulator's own terms, ``fmtvproc.sim.effects``) are screened on the residual, confirmed by re-simulation and
accepted only under strict evidence; accepted effects go into a new model and the search repeats until nothing
passes. "No missing effect found" is a valid answer.

Simulations per test:

- **kinematic** on the measured speed trace (study §5 "solve backward"): the model must deliver what the truck
  did, so torque, fuel and engine speed are compared at the same speed, free of driver differences;
- **dynamic** on the drive cycle (the driver PID): only for the speed itself, which is where a speed limiter
  shows (the kinematic run imposes the limited speed and cannot see it).

The test's conditions: air density and K_m from its mean ambient temperature and pressure (the road load is
fitted at standard conditions), the start position on the track from its first lap distance.

Measures (residual = measured − model, each on its own samples):

- ``torque`` [N·m], brake torque (docs/contract.md §3) while fuelled, moving, in the model's gear, not shifting, the
  driveline closed (the kinematic solver's converter is quasi-static):
  load-type effects (grade, head wind, accessory, payload, rolling-resistance warm-up);
- ``speed`` [km/h] against the dynamic run, moving: the speed limiter;
- ``fuel_dynamics`` [kg/h], the meter against the model's meter channel, less their 20 s moving means (the
  dynamics, not the totals): the fuel-meter lag;
- ``overrun_fuel`` [kg/h], the ECU fuel rate where the model cuts fuel on overrun: the overrun cut-off;
- ``engine_speed`` [rpm] in the converter gears at low speed, not shifting: the converter lock-up schedule;
- ``shift_torque`` [N·m], brake torque through the model's power shifts under load (lock-up slipping) and 0.5 s
  either side, as its 1.5 s mean: the share of the engine's released inertia the clutches take as heat.

Screening: each candidate's sensitivity on its measure is the model's change for a reference amplitude (one run
per test and grid value of its nonlinear parameter); the amplitude is the least-squares slope of the residual
on it. Acceptance, all of:

1. significance under autocorrelation: |slope / HAC standard error| >= ``z_min`` (Newey-West, ``hac_lags``);
2. held-out fit: fitted on the even time blocks, it removes at least ``holdout_floor`` of the residual's sum of
   squares on the odd ones;
3. a block bootstrap (blocks resampled with replacement): in at least ``win_rate_min`` of the resamples it
   explains more of its measure than every other candidate on that measure, with the same sign;
4. the amplitude inside its physical bounds;
5. confirmed by re-simulation with the fitted parameters: the held-out improvement holds in the full model, and
   the effect's own measure where it acts (its systematic part) shrinks on the held-out blocks by at least
   ``holdout_floor`` too: an effect that makes its own measure worse is never accepted.

The torque candidates compete for one residual and are chosen together (``fmtvproc.gap_joint``; criteria 1-4
apply to the chosen set's joint fit, the bootstrap's to how often a member is in the chosen set). Their 95 %
intervals carry a model-form term (``_model_form_intervals``): refits beside the campaign's and each test's
rolling-resistance scale, and the rolling resistance's level, the driveline efficiency and the test mass off by
their stated uncertainty; a member
whose interval holds zero (the per-test refit aside) is not named.

Pure computation: no files, no printing.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

from fmtvproc import gap_joint as J
from fmtvproc.config.cycle import DriveCycle
from fmtvproc.config.track import Track
from fmtvproc.constants import KGPH_S_PER_G, REFERENCE_BARO_KPA, REFERENCE_TEMP_C
from fmtvproc.cycle_alignment import Alignment, align
from fmtvproc.errors import InputDataError
from fmtvproc.hac import long_run_sum
from fmtvproc.lag import first_order_lag
from fmtvproc.progress import Progress, counted
from fmtvproc.sim import effects as E
from fmtvproc.sim.kernel import LOCKED, SLIP
from fmtvproc.sim.params import SimParams, air_density_kg_m3
from fmtvproc.sim.simulate import Driver, KinematicRun, kinematic_run, refuelled_columns, simulate_columns

#: [1/°C] K_m = 1 + 0.0081 (T - 20) (study §4.5): the road load is fitted at 20 °C
MECH_TEMP_COEFF_PER_C = 0.0081
#: [s] the moving mean taken out of the fuel-rate residual for the dynamics measure
DYNAMICS_WINDOW_S = 20.0
SAMPLE_S = 0.1
#: [s] the moving mean that takes the effect's own measure to its systematic part (own_measure_ss)
OWN_MEASURE_WINDOW_S = 10.0


@dataclass(frozen=True)
class GapSettings:
    """Acceptance thresholds (module docstring); tuned on seeds and cycles apart from the acceptance tests."""

    z_min: float = 5.0
    hac_lags: int = 150  # 15 s of 10 Hz samples
    block_s: float = 30.0
    holdout_floor: float = 0.10
    # [%] the fuel an overrun effect puts back must be material: on the shipped-like model-truth campaigns the
    # timing of pedal releases and of the bus leaves 0.1 % of the fuel on the model's cut-off samples, the
    # independent truck's threshold and delay 0.9-1.2 % (tuning seeds 3, 4 of each generator)
    overrun_material_pct: float = 0.3
    # the torque candidates' joint choice: a member must lower the held-out error by more than this share (on the
    # model-truth tuning seeds a spurious second member lowers it by 0.3-1.6 %)
    joint_penalty: float = 0.02
    win_rate_min: float = 0.90
    # the joint members' intervals also span their fits beside a rolling resistance scale of the campaign and one
    # of each test: the correction of the rolling resistance to a test's temperature is a model (study §4.5), and
    # tyres differ from day to day (on the independent truck it pulled the accessory 0-26 % low)
    rolling_spread: bool = True
    # [fraction] the model's inputs the joint members' intervals carry (95 % half-widths): the test mass (weighed;
    # a vehicle scale's tolerance) and the driveline efficiencies (the study's "estimated based upon other
    # transmissions ... engineering judgment", §3)
    mass_uncertainty: float = 0.005
    efficiency_uncertainty: float = 0.01
    # [fraction] the campaign's rolling resistance (f0, f1) at the tests' conditions against the coast-down's, a
    # 95 % half-width the joint members' intervals carry too: the coast-down's fit (about 0.5 %) and the drag's law
    # at a test's temperature (the study's K_m against a tyre's own: up to 2.5 %); the efficiency has its own. A
    # coast-down off by more than that can still be taken for a small wind (docs/gap.md)
    rolling_level_uncertainty: float = 0.03
    bootstrap: int = 200
    seed: int = 9
    max_rounds: int = 6


@dataclass(frozen=True)
class Measured:
    """One decoded drive-cycle test, cleaned for comparison (10 Hz from 0)."""

    test: str
    cycle: DriveCycle  # the nominal cycle the driver followed
    table: pd.DataFrame  # time_s, vehicle_speed_kph, engine_speed_rpm, engine_torque_nm, fuel_flow_kgph, ...
    temp_c: float
    baro_kpa: float
    start_lap_m: float
    alignment: Alignment | None = None  # where the cycle starts in the log and how well the truck followed it
    # the table's channels as arrays, and what is derived from them alone, computed once (``col``, ``derived``)
    _cache: dict = field(init=False, repr=False, compare=False, default_factory=dict)

    def col(self, name: str) -> np.ndarray:
        """The table's column ``name`` as a float array, read-only: computed once, the searches read it
        thousands of times."""
        return self.derived(("col", name), lambda: self.table[name].to_numpy(float))

    def derived(self, key, compute: Callable[[], np.ndarray]) -> np.ndarray:
        """``compute()``, a function of the table alone, computed once under ``key`` and read-only."""
        got = self._cache.get(key)
        if got is None:
            got = np.asarray(compute())
            got.flags.writeable = False
            self._cache[key] = got
        return got

    @property
    def follows_cycle(self) -> bool:
        """Whether the test may be compared against a run over its cycle (no alignment known: taken as yes)."""
        return self.alignment is None or self.alignment.follows


@dataclass(frozen=True)
class Candidate:
    """A missing-effect candidate: a simulator effect with a linear amplitude and a grid of nonlinear values.

    ``bounds`` are physical bounds on the amplitude; an on/off effect (amplitude "scale": 1 is the effect as
    gridded) has none on its scale, only that the data ask for it (a positive slope), and its physical bounds
    are on the gridded parameters (``param_bounds``)."""

    name: str
    measure: str
    amplitude: str
    reference: float
    bounds: tuple[float, float]
    make: Callable  # (amplitude, context, **nonlinear) -> effect
    grid: dict = field(default_factory=dict)
    description: str = ""
    param_bounds: dict = field(default_factory=dict)
    # gridded parameters taken as they are, never refined between their values (``screen``)
    discrete: tuple[str, ...] = ()
    # the quantity the data identify, where it is not the amplitude: nonlinear -> (name, value per unit of
    # amplitude); the interval is stated on it (the amplitude of a law whose form is the model's is not)
    identified: Callable | None = None

    def reference_at(self, nonlinear: dict) -> float:
        """The amplitude the sensitivity is taken at: the reference, on the side the grid's ``side`` says (an
        effect whose response is not odd in its amplitude, such as a wind against or with the truck)."""
        return self.reference * nonlinear.get("side", 1.0)

    def grid_points(self) -> list[dict]:
        """Every combination of the gridded values."""
        points = [{}]
        for key, values in self.grid.items():
            points = [{**pt, key: float(v)} for pt in points for v in values]
        return points

    def in_bounds(self, amplitude: float, slope: float, nonlinear: dict) -> bool:
        ok = all(lo <= nonlinear[k] <= hi for k, (lo, hi) in self.param_bounds.items() if k in nonlinear)
        if self.amplitude == "scale":
            return ok and slope > 0.0
        return ok and self.bounds[0] <= amplitude <= self.bounds[1]


#: [rpm] the fuel cut-off's engine-speed thresholds tried (inf: the truck never cuts fuel)
CUTOFF_MIN_RPM = (900.0, 1050.0, 1200.0, 1400.0, 1700.0, math.inf)
CUTOFF_DELAY_S = (0.0, 0.6, 1.2)


def library(track: Track) -> tuple[Candidate, ...]:
    """The candidate effects, with physical bounds for a medium truck (names as in the model configs)."""
    return (
        Candidate("grade", "torque", "curve_grade", 1.0 / 400.0, (0.0, 1.0 / 30.0),
                  lambda a, ctx: E.Grade(replace(track, curve_grade=a), ctx["start_lap_m"]),
                  description="the oval's curve climb (rise per run), from the track's layout"),
        Candidate("head_wind", "torque", "speed_kph", 10.0, (-40.0, 40.0), lambda a, ctx, side: E.HeadWind(a),
                  grid={"side": (-1.0, 1.0)}, discrete=("side",),
                  description="a steady wind along the direction of travel (its sensitivity taken at 10 km/h "
                              "against the truck and at 10 km/h with it: the drag grows with the relative speed "
                              "squared, so a tail wind is not a head wind of opposite sign)"),
        Candidate("accessory", "torque", "power_kw", 5.0, (0.0, 40.0), lambda a, ctx: E.Accessory(a),
                  description="a constant accessory power off the engine"),
        Candidate("payload", "torque", "mass_kg", 1000.0, (-2000.0, 6000.0), lambda a, ctx: E.Payload(a),
                  description="mass missing from (or extra in) the model"),
        Candidate("rr_warmup", "torque", "amplitude", 0.2, (0.0, 1.0),
                  lambda a, ctx, distance_constant_m: E.RollingResistanceWarmup(a, distance_constant_m),
                  grid={"distance_constant_m": (500.0, 1000.0, 2000.0, 4000.0, 8000.0)},
                  identified=lambda nl: ("mean_rise_10km",
                                         E.RollingResistanceWarmup(1.0, nl["distance_constant_m"]).mean_rise()),
                  description="cold tyres: f0, f1 raised, decaying over distance; stated as the mean rise over "
                              "the first 10 km driven"),
        Candidate("speed_limiter", "speed", "scale", 1.0, (0.0, math.inf),
                  lambda a, ctx, limit_kph: E.SpeedLimiter(limit_kph),
                  grid={"limit_kph": tuple(np.arange(76.0, 95.01, 2.0))}, param_bounds={"limit_kph": (40.0, 130.0)},
                  description="a road-speed limiter"),
        Candidate("fuel_meter_lag", "fuel_dynamics", "scale", 1.0, (0.0, math.inf),
                  lambda a, ctx, time_constant_s: E.FuelMeterLag(time_constant_s),
                  grid={"time_constant_s": tuple(np.arange(0.25, 4.01, 0.25))},
                  param_bounds={"time_constant_s": (0.0, 10.0)}, description="a first-order lag of the fuel meter"),
        Candidate("overrun_fuel_cutoff", "overrun_fuel", "overrun_kgph", 1.0, (0.05, 6.0),
                  lambda a, ctx, min_rpm, delay_s: E.OverrunFuelCutoff.at(min_rpm, delay_s, a),
                  grid={"min_rpm": CUTOFF_MIN_RPM, "delay_s": CUTOFF_DELAY_S},
                  description="the fuel cut-off on overrun acts only above an engine speed and after a delay (or "
                              "never); the engine is fuelled at a rate of its own where it does not"),
        Candidate("shift_inertia", "shift_torque", "dissipated", 1.0, (0.0, 1.0),
                  lambda a, ctx: E.ShiftInertia(1.0 - a),
                  description="the share of the engine's inertia released through a power upshift that the "
                              "clutches take as heat instead of passing it to the output (the engine then gives "
                              "the torque the output needs through the shift)"),
        Candidate("tc_lockup", "engine_speed", "scale", 1.0, (0.0, math.inf),
                  lambda a, ctx, lockup_kph: E.lockup_at(ctx["params"], lockup_kph),
                  grid={"lockup_kph": (3.0, 5.0, 7.0, 9.0, 11.0, 13.0, 15.0, 18.0, 21.0)},
                  param_bounds={"lockup_kph": (0.0, 40.0)},
                  description="the converter gears lock up at another speed than the shift sequence says"),
    )


# ---- simulations and measures ---------------------------------------------------------------------------------

def test_params(p: SimParams, m: Measured) -> SimParams:
    """The analysis model at the test's conditions: mechanical road load / K_m(T), aerodynamic part scaled with
    the day's air density (both fitted at 20 °C, 98.21 kPa; study §4.5)."""
    k_m = 1.0 + MECH_TEMP_COEFF_PER_C * (m.temp_c - REFERENCE_TEMP_C)
    rho = air_density_kg_m3(m.temp_c, m.baro_kpa) / air_density_kg_m3(REFERENCE_TEMP_C, REFERENCE_BARO_KPA)
    return p.with_(road_load_f0_n=p.road_load_f0_n / k_m, road_load_f1_n_per_kph=p.road_load_f1_n_per_kph / k_m,
                   road_load_f2_mech_n_per_kph2=p.road_load_f2_mech_n_per_kph2 / k_m,
                   road_load_f2_aero_n_per_kph2=p.road_load_f2_aero_n_per_kph2 * rho)


#: a simulated run's channels: name -> array per output sample (``simulate_columns``; a table's columns read the same)
Trace = dict


@dataclass(frozen=True, eq=False)
class Runs:
    kinematic: Trace | None
    dynamic: Trace | None
    #: the kinematic run with its per-step state (``keep``): a candidate on the fuel alone is fuelled, not solved
    kept: KinematicRun | None = None


def simulate(p: SimParams, m: Measured, driver: Driver, dt_s: float, *, dynamic: bool = True,
             kinematic: bool = True, keep: bool = False) -> Runs:
    """The test's runs. The kinematic table gains ``meter_on_ecu_kgph``: the model's fuel-meter law applied to
    the truck's own ECU fuel rate (SPN 183), so the meter's dynamics are compared on the truck's consumption
    and not on the model's (whose transients differ from the truck's in time by a fraction of a sample).
    ``keep``: the kinematic run keeps its per-step state (``Runs.kept``)."""
    kin, kept = None, None
    if kinematic:
        trace = DriveCycle(name=m.test, time_s=m.table["time_s"].to_numpy(),
                           speed_kph=m.table["vehicle_speed_kph"].to_numpy(), path=None)
        if keep:
            kept = kinematic_run(p, trace, driver=driver, dt_s=dt_s)
            kin = dict(kept.columns)
        else:
            kin = simulate_columns(p, trace, driver=driver, dt_s=dt_s, method="kinematic")
        kin["meter_on_ecu_kgph"] = ecu_meter(m, p.fuel_density_kg_per_l, p.fuel_meter_lag_s, len(kin["time_s"]))
    dyn = simulate_columns(p, m.cycle, driver=driver, dt_s=dt_s) if dynamic else None
    return Runs(kinematic=kin, dynamic=dyn, kept=kept)


def _runs_for(name: str, p1: SimParams, m: Measured, base: Runs, driver: Driver, dt_s: float) -> Runs:
    """The runs a measure needs: the dynamic one for speed; for the meter's dynamics none (the meter law on the
    truck's ECU fuel rate); the kinematic one otherwise, fuelled again from the base's kept run where only the
    fuel settings differ (bit for bit the same as solving it)."""
    if name == "speed":
        return simulate(p1, m, driver, dt_s, dynamic=True, kinematic=False)
    if name == "fuel_dynamics" and "meter_on_ecu_kgph" in base.kinematic and \
            np.isfinite(base.kinematic["meter_on_ecu_kgph"]).any():
        kin = dict(base.kinematic)
        kin["meter_on_ecu_kgph"] = ecu_meter(m, p1.fuel_density_kg_per_l, p1.fuel_meter_lag_s,
                                             len(kin["meter_on_ecu_kgph"]))
        return Runs(kinematic=kin, dynamic=base.dynamic)
    kin = refuelled_columns(base.kept, p1, driver, dt_s) if base.kept is not None else None
    if kin is not None:
        kin["meter_on_ecu_kgph"] = ecu_meter(m, p1.fuel_density_kg_per_l, p1.fuel_meter_lag_s, len(kin["time_s"]))
        return Runs(kinematic=kin, dynamic=None)
    return simulate(p1, m, driver, dt_s, dynamic=False)


def ecu_meter(m: Measured, fuel_kg_per_l: float, time_constant_s: float, n: int) -> np.ndarray:
    """The truck's ECU fuel rate [kg/h] through a first-order meter lag; NaN without an ECU channel."""
    ecu = m.col("fuel_rate_lph")[:n] * fuel_kg_per_l
    if not np.isfinite(ecu).any():
        return np.full(n, np.nan)
    filled = m.derived(("ecu_filled", n, fuel_kg_per_l),
                       lambda: pd.Series(ecu).interpolate(limit_direction="both").to_numpy())
    out = first_order_lag(filled, SAMPLE_S, time_constant_s)
    out[~np.isfinite(ecu)] = np.nan
    return np.concatenate([out, np.full(max(0, n - out.size), np.nan)])


def _aligned(model: Trace, col: str, n: int) -> np.ndarray:
    v = np.asarray(model[col], dtype=float)
    out = np.full(n, np.nan)
    out[:min(n, v.size)] = v[:n]
    return out


def _moving_mean(x: np.ndarray, window: int) -> np.ndarray:
    ok = np.isfinite(x)
    k = np.ones(window) / window
    num = np.convolve(np.where(ok, x, 0.0), k, mode="same")
    den = np.convolve(ok.astype(float), k, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return num / den


#: [s] after the truck's current gear reaches the selected one, the shift's transient still settles
SHIFT_SETTLE_S = 0.5


def truck_not_shifting(t: pd.DataFrame) -> np.ndarray:
    """Samples where the truck itself is not in a shift: its current gear (SPN 523) equals the selected one
    (SPN 524), and has for ``SHIFT_SETTLE_S``; all samples where the log has no current gear."""
    if "gear_current" not in t or not np.isfinite(t["gear_current"].to_numpy(float)).any():
        return np.ones(len(t), bool)
    cur, sel = t["gear_current"].to_numpy(float), t["gear_selected"].to_numpy(float)
    shifting = ~(cur == sel) & np.isfinite(sel)
    k = int(round(SHIFT_SETTLE_S / SAMPLE_S))
    spread = np.convolve(shifting.astype(float), np.ones(k + 1), mode="full")[:len(t)] > 0
    return ~spread


def truck_locked(t: pd.DataFrame) -> np.ndarray:
    """Samples where the truck's converter is locked up (SPN 573), all samples where the log never shows a
    lock-up (no converter, or no channel): the torque measure compares a closed driveline on both sides."""
    if "tc_lockup" not in t:
        return np.ones(len(t), bool)
    lock = t["tc_lockup"].to_numpy(float)
    if not (lock == 1).any():
        return np.ones(len(t), bool)
    return lock == 1


def measure(name: str, m: Measured, runs: Runs, fuel_density_kg_per_l: float) -> tuple[np.ndarray, np.ndarray]:
    """(model value, mask) of a measure on the test's samples; the measured value is ``measured_value``."""
    t = m.table
    n = len(t)
    kin = runs.kinematic
    moving = m.derived("moving", lambda: m.col("vehicle_speed_kph") > 1.0)
    if name == "speed":
        model = _aligned(runs.dynamic, "vehicle_speed_kph", n)
        return model, moving & np.isfinite(model) & m.follows_cycle
    if name == "torque":
        model = _aligned(kin, "engine_torque_nm", n)
        gear_ok = _aligned(kin, "gear_selected", n) == m.col("gear_selected")
        fuelled = (m.col("accel_pedal_pct") > 0.5) & (_aligned(kin, "accel_pedal_pct", n) > 0.5)
        steady = (_aligned(kin, "shifting", n) < 0.5) & m.derived("not_shifting", lambda: truck_not_shifting(t))
        # driveline closed: the kinematic solver's converter is quasi-static, the truck's is not (launches)
        closed = (_aligned(kin, "coupling_mode", n) == LOCKED) & m.derived("locked", lambda: truck_locked(t))
        measured = np.isfinite(m.col("engine_torque_nm"))
        return model, moving & gear_ok & fuelled & steady & closed & np.isfinite(model) & measured
    if name == "shift_torque":
        # the model's power shifts under load, its lock-up clutch slipping (the torque measure leaves them out),
        # with SHIFT_SETTLE_S either side: the truck's shift need not be on the same samples
        model = _aligned(kin, "engine_torque_nm", n)
        fuelled = (m.col("accel_pedal_pct") > 0.5) & (_aligned(kin, "accel_pedal_pct", n) > 0.5)
        slip = (_aligned(kin, "shifting", n) >= 0.5) & (_aligned(kin, "coupling_mode", n) == SLIP)
        k = int(round(SHIFT_SETTLE_S / SAMPLE_S))
        near = np.convolve(slip.astype(float), np.ones(2 * k + 1), mode="same") > 0
        locked = m.derived("locked", lambda: truck_locked(t))
        return model, moving & fuelled & near & locked & np.isfinite(model) & np.isfinite(m.col("engine_torque_nm"))
    if name == "fuel_dynamics":
        model = _aligned(kin, "meter_on_ecu_kgph", n)
        if not np.isfinite(model).any():  # no ECU fuel rate: the model's own meter channel
            model = _aligned(kin, "fuel_flow_kgph", n)
        return model, np.isfinite(model) & np.isfinite(m.col("fuel_flow_kgph"))
    if name == "overrun_fuel":
        model = _aligned(kin, "fuel_rate_lph", n) * fuel_density_kg_per_l
        # the truck on overrun too (its pedal released): the timing of a pedal release is the driver's, not the
        # engine's fuel cut-off
        cut = (_aligned(kin, "accel_pedal_pct", n) <= 0.0) & (model <= 1e-9) & moving & \
            (m.col("accel_pedal_pct") <= 0.5)
        return model, cut & np.isfinite(measured_value(name, m, fuel_density_kg_per_l))
    if name == "engine_speed":
        model = _aligned(kin, "engine_speed_rpm", n)
        gear_ok = _aligned(kin, "gear_selected", n) == m.col("gear_selected")
        low = (m.col("vehicle_speed_kph") < 30.0) & (_aligned(kin, "coupling_mode", n) >= 0)
        # not shifting: the kinematic solver puts the engine on the new gear at once, the truck slips its lock-up
        # clutch through the shift; those samples are the solver's, not the lock-up schedule's
        steady = (_aligned(kin, "shifting", n) < 0.5) & m.derived("not_shifting", lambda: truck_not_shifting(t))
        return model, (moving & gear_ok & low & steady & np.isfinite(model)
                       & np.isfinite(m.col("engine_speed_rpm")))
    raise ValueError(f"unknown measure {name!r}")


def measured_value(name: str, m: Measured, fuel_density_kg_per_l: float) -> np.ndarray:
    if name == "speed":
        return m.col("vehicle_speed_kph")
    if name in ("torque", "shift_torque"):
        return m.col("engine_torque_nm")
    if name == "fuel_dynamics":
        return m.col("fuel_flow_kgph")
    if name == "overrun_fuel":
        if "fuel_rate_lph" in m.table and np.isfinite(m.col("fuel_rate_lph")).any():
            return m.col("fuel_rate_lph") * fuel_density_kg_per_l
        return m.col("fuel_flow_kgph")
    if name == "engine_speed":
        return m.col("engine_speed_rpm")
    raise ValueError(f"unknown measure {name!r}")


#: [s] the shift measure compares the torque's mean over this window: what a shift costs, not its shape, which is
#: the gearbox's and not the same in the model and the truck
SHIFT_WINDOW_S = 1.5


def _residual(name: str, meas: np.ndarray, model: np.ndarray) -> np.ndarray:
    """A measure's residual (measured − model; of a sensitivity, with-effect − without), as its measure compares
    it: the fuel rate's dynamics without its slow part, a shift's torque as its mean over ``SHIFT_WINDOW_S``."""
    r = meas - model
    if name == "fuel_dynamics":
        w = int(round(DYNAMICS_WINDOW_S / SAMPLE_S))
        r = r - _moving_mean(r, w)
    elif name == "shift_torque":
        r = _moving_mean(r, int(round(SHIFT_WINDOW_S / SAMPLE_S)))
    return r

#: measures whose residual ``_residual`` transforms, their sensitivities with it
TRANSFORMED_MEASURES = ("fuel_dynamics", "shift_torque")


def _sensitivity(name: str, meas: np.ndarray, with_effect: np.ndarray, without: np.ndarray) -> np.ndarray:
    """An effect's change of a measure (``with_effect`` − ``without``) as ``_residual`` transforms the residual:
    a moving mean over the samples where the measured value exists, as the residual's (a gap in the log would
    otherwise average the two over different samples, and bias the slope near it)."""
    if name not in TRANSFORMED_MEASURES:
        return with_effect - without
    return _residual(name, np.where(np.isfinite(meas), with_effect, np.nan), without)


# ---- the statistics -------------------------------------------------------------------------------------------

def hac_slope(s: np.ndarray, r: np.ndarray, segments: np.ndarray, lags: int) -> tuple[float, float]:
    """Least-squares slope of r on s (no intercept) and its Newey-West standard error (Bartlett weights,
    ``lags`` samples, within each contiguous segment id)."""
    sxx = float(s @ s)
    if sxx <= 0:
        return 0.0, math.inf
    a = float(s @ r) / sxx
    u = s * (r - a * s)
    var = float(long_run_sum(u[:, None], segments, lags)[0, 0])
    return a, math.sqrt(max(var, 0.0)) / sxx


@dataclass(frozen=True, eq=False)
class Pooled:
    """A measure's residual and a sensitivity pooled over tests on the measure's samples."""

    r: np.ndarray
    s: np.ndarray
    block: np.ndarray  # block id (test x time block), contiguous segments for the HAC
    holdout: np.ndarray  # odd blocks
    key: np.ndarray  # sample id (test x sample), increasing: where two candidates' pools meet


def pool(residuals: list[np.ndarray], sens: list[np.ndarray], masks: list[np.ndarray],
         settings: GapSettings) -> Pooled:
    rs, ss, bs, ks = [], [], [], []
    per = int(round(settings.block_s / SAMPLE_S))
    offset = sample0 = 0
    for r, s, mk in zip(residuals, sens, masks, strict=True):
        idx = np.flatnonzero(mk & np.isfinite(r) & np.isfinite(s))
        rs.append(r[idx])
        ss.append(s[idx])
        bs.append(offset + idx // per)
        ks.append(sample0 + idx)
        offset += r.size // per + 1
        sample0 += r.size
    block = np.concatenate(bs) if bs else np.array([], int)
    return Pooled(r=np.concatenate(rs) if rs else np.array([]), s=np.concatenate(ss) if ss else np.array([]),
                  block=block, holdout=block % 2 == 1, key=np.concatenate(ks) if ks else np.array([], int))


# ---- the search -----------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Screened:
    candidate: Candidate
    nonlinear: dict
    slope: float
    se: float
    z: float
    holdout_gain: float
    amplitude: float
    in_bounds: bool
    pooled: Pooled
    fuel_share_pct: float = math.nan  # overrun: the fuel the fitted effect adds, % of the measured fuel
    # a joint measure's candidate: every gridded value screened (this one among them), for the joint choice
    alternatives: tuple = field(default=(), repr=False)



class ScreenCache:
    """A candidate's measure at one test, by the model without and with it (``_screen_at``), kept for the
    search's second pass: with a test left out it meets the first pass's points again, and the solver is
    deterministic, so a kept value is the one a new run would give. Bounded at ``max_bytes``."""

    def __init__(self, max_bytes: int = 400 * 2**20):
        self._values: dict = {}
        self._bytes = 0
        self._max_bytes = max_bytes
        self._prints: dict[int, tuple[SimParams, bytes]] = {}  # id -> (the parameter set, kept alive; its print)

    def fingerprint(self, p: SimParams) -> bytes:
        """``p.fingerprint()``, once per parameter set: a round's model at a test serves every candidate."""
        got = self._prints.get(id(p))
        if got is None or got[0] is not p:
            got = (p, p.fingerprint())
            self._prints[id(p)] = got
        return got[1]

    def get(self, key, compute: Callable[[], np.ndarray]) -> np.ndarray:
        got = self._values.get(key)
        if got is None:
            got = compute()
            got.flags.writeable = False
            if self._bytes + got.nbytes <= self._max_bytes:
                self._values[key] = got
                self._bytes += got.nbytes
        return got


def _screen_at(cand: Candidate, nl: dict, model_of: Callable, tests: list[Measured], base_runs: list,
               driver: Driver, dt_s: float, fuel_kg_per_l: float, settings: GapSettings,
               cache: ScreenCache | None = None) -> tuple[float, Screened] | None:
    res, sens, masks = [], [], []
    for m, base in zip(tests, base_runs, strict=True):
        p0 = model_of(m)
        p1 = E.apply_all(p0, [cand.make(cand.reference_at(nl), {"start_lap_m": m.start_lap_m, "params": p0},
                                        **nl)])

        def with_effect(p1=p1, m=m, base=base):
            return measure(cand.measure, m, _runs_for(cand.measure, p1, m, base, driver, dt_s), fuel_kg_per_l)[0]

        y0, mk = measure(cand.measure, m, base, fuel_kg_per_l)
        y1 = with_effect() if cache is None else cache.get(
            (m.test, cand.measure, cache.fingerprint(p0), p1.fingerprint(), driver, dt_s, fuel_kg_per_l), with_effect)
        meas = measured_value(cand.measure, m, fuel_kg_per_l)
        res.append(_residual(cand.measure, meas, y0))
        sens.append(_sensitivity(cand.measure, meas, y1, y0))
        masks.append(mk)
    pl = pool(res, sens, masks, settings)
    sxx_all = float(pl.s @ pl.s) if pl.s.size else 0.0
    if pl.s.size < 100 or sxx_all <= 0:
        return None
    a, se = hac_slope(pl.s, pl.r, pl.block, settings.hac_lags)
    tr, ho = ~pl.holdout, pl.holdout
    sxx = float(pl.s[tr] @ pl.s[tr])
    a_tr = float(pl.s[tr] @ pl.r[tr]) / sxx if sxx > 0 else 0.0
    ss0 = float(pl.r[ho] @ pl.r[ho])
    e = pl.r[ho] - a_tr * pl.s[ho]
    gain = 1.0 - float(e @ e) / ss0 if ss0 > 0 else 0.0
    amp = a * cand.reference_at(nl)
    share = math.nan
    ok = cand.in_bounds(amp, a, nl)
    if cand.measure == "overrun_fuel":
        total_g = sum(float(np.nansum(m.col("fuel_flow_kgph"))) for m in tests) * SAMPLE_S / KGPH_S_PER_G
        share = 100.0 * float(np.sum(a * pl.s)) * SAMPLE_S / KGPH_S_PER_G / total_g if total_g > 0 else 0.0
        ok = ok and share >= settings.overrun_material_pct
    sc = Screened(cand, nl, a, se, a / se if se > 0 else 0.0, gain, amp, ok, pl, share)
    return float(pl.s @ pl.r) ** 2 / sxx_all, sc


def screen(cand: Candidate, model_of: Callable, tests: list[Measured], base_runs: list, driver: Driver,
           dt_s: float, fuel_kg_per_l: float, settings: GapSettings,
           cache: ScreenCache | None = None) -> Screened | None:
    """The candidate on top of the model so far (``model_of(test)`` gives its parameters at the test): the grid
    value that explains most of its measure (the grid refined twice around the best, to a quarter of its step),
    with slope, HAC z and held-out gain."""
    scored = {}
    for nl in cand.grid_points():
        got = _screen_at(cand, nl, model_of, tests, base_runs, driver, dt_s, fuel_kg_per_l, settings, cache)
        if got is not None:
            scored[tuple(nl.items())] = got
    if not scored:
        return None
    for key in (k for k in cand.grid if k not in cand.discrete):
        for _ in range(2):  # refine along each gridded parameter: halfway to each neighbour of the best, twice
            best = dict(max(scored.values(), key=lambda x: x[0])[1].nonlinear)
            known = sorted({dict(k)[key] for k in scored if all(dict(k)[o] == best[o] for o in best if o != key)})
            i = known.index(best[key])
            for j in (i - 1, i + 1):
                if 0 <= j < len(known) and math.isfinite(known[i]) and math.isfinite(known[j]):
                    point = {**best, key: 0.5 * (known[i] + known[j])}
                    if tuple(point.items()) not in scored:
                        got = _screen_at(cand, point, model_of, tests, base_runs, driver, dt_s, fuel_kg_per_l, settings,
                                         cache)
                        if got is not None:
                            scored[tuple(point.items())] = got
    best = max(scored.values(), key=lambda x: x[0])[1]
    if cand.measure in JOINT_MEASURES and len(scored) > 1:
        return replace(best, alternatives=tuple(sc for _, sc in scored.values()))
    return best


def win_rates(screened: list[Screened], settings: GapSettings) -> dict[str, float]:
    """Block bootstrap: the share of resamples in which each candidate explains more of its measure than every
    other candidate on that measure, with the sign of its full-sample slope."""
    rng = np.random.default_rng(settings.seed)
    out = {}
    by_measure: dict[str, list[Screened]] = {}
    for sc in screened:
        by_measure.setdefault(sc.candidate.measure, []).append(sc)
    for group in by_measure.values():
        blocks = np.unique(np.concatenate([g.pooled.block for g in group]))
        stats = []
        for g in group:
            idx = np.searchsorted(blocks, g.pooled.block)
            sr = np.bincount(idx, g.pooled.s * g.pooled.r, blocks.size)
            sxx = np.bincount(idx, g.pooled.s ** 2, blocks.size)
            rr = np.bincount(idx, g.pooled.r ** 2, blocks.size)
            stats.append((sr, sxx, rr, np.sign(g.slope)))
        wins = np.zeros(len(group))
        for _ in range(settings.bootstrap):
            counts = np.bincount(rng.integers(0, blocks.size, blocks.size), minlength=blocks.size)
            scores = []
            for sr, sxx, rr, sign in stats:
                a, b, c = counts @ sr, counts @ sxx, counts @ rr
                ok = b > 0 and c > 0 and np.sign(a) == sign
                scores.append(a * a / (b * c) if ok else -1.0)
            k = int(np.argmax(scores))
            if scores[k] > 0:
                wins[k] += 1
        for g, w in zip(group, wins, strict=True):
            out[g.candidate.name] = float(w / settings.bootstrap)
    return out


def _params(sc: Screened) -> dict:
    out = {k: float(v) for k, v in sc.nonlinear.items() if k not in sc.candidate.discrete}
    if sc.candidate.amplitude != "scale":
        out[sc.candidate.amplitude] = float(sc.amplitude)
    if sc.candidate.identified is not None:
        name, per_unit = sc.candidate.identified(sc.nonlinear)
        out[name] = float(sc.amplitude * per_unit)
    return out


def _stated(cand: Candidate, nonlinear: dict, lo: float, hi: float) -> dict:
    """The 95 % interval ``lo``-``hi`` of the amplitude, stated on the quantity the data identify."""
    if cand.identified is None:
        return {cand.amplitude: [lo, hi]}
    name, per_unit = cand.identified(nonlinear)
    return {name: sorted([lo * per_unit, hi * per_unit])}


def _stated_slopes(sc: Screened, slope_interval: np.ndarray) -> dict:
    """``_stated`` for an interval of the slope on ``sc``'s sensitivity (the amplitude per reference)."""
    ref = sc.candidate.reference_at(sc.nonlinear)
    return _stated(sc.candidate, sc.nonlinear, *sorted((slope_interval * ref).tolist()))


def fitted_effect(sc: Screened, model_p: SimParams, m: Measured):
    """The simulator effect of a screened candidate at its fitted parameters, on a model at a test."""
    amp = sc.amplitude if sc.candidate.amplitude != "scale" else sc.candidate.reference
    return sc.candidate.make(amp, {"start_lap_m": m.start_lap_m, "params": model_p}, **sc.nonlinear)


@dataclass(frozen=True)
class Accepted:
    """An accepted effect: what it is, its parameters and how it makes the simulator effect at a test."""

    name: str
    measure: str
    params: dict
    interval: dict
    win_rate: float
    round: int
    shrink_pct: float
    screened: Screened = field(repr=False, compare=False)

    def effect(self, model_p: SimParams, m: Measured):
        return fitted_effect(self.screened, model_p, m)

    def as_dict(self) -> dict:
        return {"effect": self.name, "measure": self.measure, "params": self.params, "interval": self.interval,
                "win_rate": self.win_rate, "round": self.round, "shrink_pct": self.shrink_pct}


def model_with(base_p: SimParams, accepted: list) -> Callable[[Measured], SimParams]:
    """The analysis model at a test's conditions with the accepted effects added, in order."""
    def at(m: Measured) -> SimParams:
        p = test_params(base_p, m)
        for a in accepted:
            p = E.apply_all(p, [a.effect(p, m)])
        return p
    return at


def own_measure_ss(name: str, tests: list[Measured], runs: list, fuel_kg_per_l: float, settings: GapSettings,
                   active: list | None = None) -> float:
    """Sum of squares of a measure's residual on the held-out blocks, from each test's runs. With ``active``, the
    effect's own measure: the residual's systematic part (its ``OWN_MEASURE_WINDOW_S`` moving mean over the
    measure's samples: sensor quantization and the driver's sub-second differences are not the effect's) where
    the effect acts."""
    res, masks = [], []
    w = int(round(OWN_MEASURE_WINDOW_S / SAMPLE_S))
    for i, (m, rn) in enumerate(zip(tests, runs, strict=True)):
        y, mk = measure(name, m, rn, fuel_kg_per_l)
        r = _residual(name, measured_value(name, m, fuel_kg_per_l), y)
        if active is not None:
            r = _moving_mean(np.where(mk, r, np.nan), w)
        res.append(r)
        masks.append(mk & active[i] if active is not None else mk)
    pl = pool(res, [np.zeros_like(r) for r in res], masks, settings)
    return float(pl.r[pl.holdout] @ pl.r[pl.holdout])


#: [%] an effect acts where its change of the measure is at least a tenth of this percentile of the change over
#: the measure's samples (not of its largest: one sample where a shift or a lock-up moves by a step in one run
#: and not in the other would leave almost no sample where the effect "acts", and its shrink unmeasured)
ACTIVE_PERCENTILE = 99.0


def _active(name: str, tests: list[Measured], base_runs: list, runs: list, fuel_kg_per_l: float) -> list[np.ndarray]:
    """Where an effect acts on its measure (``runs`` with it, ``base_runs`` without): on the measure's samples,
    |change| at least 10 % of its ``ACTIVE_PERCENTILE`` percentile."""
    out = []
    for m, base, rn in zip(tests, base_runs, runs, strict=True):
        y0, mk = measure(name, m, base, fuel_kg_per_l)
        y1, _ = measure(name, m, rn, fuel_kg_per_l)
        s = np.abs(_sensitivity(name, measured_value(name, m, fuel_kg_per_l), y1, y0))
        s = np.where(mk, s, np.nan)
        top = float(np.nanpercentile(s, ACTIVE_PERCENTILE)) if np.isfinite(s).any() else 0.0
        out.append(np.isfinite(s) & (s >= 0.1 * top) & (top > 0))
    return out


#: measures whose candidates compete for the same residual and are fitted together (``fmtvproc.gap_joint``)
JOINT_MEASURES = ("torque",)


def _blank_row(rnd: int, effect: str, measure: str, **values) -> dict:
    """A row of the candidates table: what is not given is missing (NaN) or false."""
    row = {"round": rnd, "effect": effect, "measure": measure, "params": {}, "slope": math.nan,
           "slope_se": math.nan, "z": math.nan, "holdout_gain": math.nan, "win_rate": math.nan, "in_bounds": False,
           "screen_pass": False, "confirmed_gain": math.nan, "own_shrink": math.nan, "accepted": False}
    row.update(values)
    return row


def _row(rnd: int, sc: Screened, win: float, ok: bool, **extra) -> dict:
    return _blank_row(rnd, sc.candidate.name, sc.candidate.measure, params=_params(sc), slope=sc.slope,
                      slope_se=sc.se, z=sc.z, holdout_gain=sc.holdout_gain, win_rate=win, in_bounds=sc.in_bounds,
                      screen_pass=ok, **extra)


def _interval(sc: Screened) -> dict:
    """95 % interval of a single candidate's amplitude from its HAC standard error (scale: of the slope)."""
    scale = abs(sc.candidate.reference_at(sc.nonlinear)) if sc.candidate.amplitude != "scale" else 1.0
    centre = sc.amplitude if sc.candidate.amplitude != "scale" else sc.slope
    half = 1.96 * sc.se * scale
    return _stated(sc.candidate, sc.nonlinear, centre - half, centre + half)


#: [N·m] the reference of the outside-the-library shape the torque candidates compete with: a loss growing with
#: the engine speed squared, this much at 2000 rpm
ENGINE_SPEED_LOSS_NM = 10.0


def rolling_columns(tests: list[Measured], model_of: Callable, base_runs: list) -> np.ndarray:
    """Per test, the engine torque of 1 % more rolling resistance (f0 + f1·v at its conditions) on its own
    samples and zero on the others' (samples of the tests one after the other x tests)."""
    n = [len(m.table) for m in tests]
    out = np.zeros((sum(n), len(tests)))
    start = 0
    for j, (m, runs) in enumerate(zip(tests, base_runs, strict=True)):
        p = model_of(m)
        v = m.table["vehicle_speed_kph"].to_numpy(float)
        per_newton = _shapes(p, m, runs.kinematic, n[j])["force-like"]
        out[start:start + n[j], j] = 0.01 * (p.road_load_f0_n + p.road_load_f1_n_per_kph * v) * per_newton
        start += n[j]
    return out


def _model_form_intervals(ch: J.JointChoice, sens, r, block, nuis, group, keys, torque_by_key, mass_kg,
                          settings: GapSettings, per_test: bool = True, groups: np.ndarray | None = None) -> np.ndarray:
    """The joint members' 95 % intervals (slopes, members x 2) with what the model is known not to hold:
    - the union with their refits beside the campaign's rolling resistance scale and beside each test's (the
      temperature correction of the rolling resistance is a model, tyres differ from day to day);
    - the union, for the other members, with their refits beside a member's law of another form: its columns at
      the other values of its nonlinear parameter (``groups``), free (cold tyres warming up as a sum of
      exponentials at several distances, not one; a wind seen from both sides). The model's law is not the
      truck's, and a small second member that only takes up the first's misfit in form is not named;
    - the model's inputs off by their stated uncertainty (``GapSettings``), added in quadrature to each side:
      the rolling resistance's level (the campaign's column), the driveline efficiency, which scales the
      model's torque, and the test mass, which moves it as the payload's signature does (which loads the tyres
      as well: a slight overstatement). The level is also free in the refit above; stated, it also widens the
      interval that decides the name (the zero rule leaves out the per-test refit only)."""
    intervals = ch.intervals.copy()
    if not ch.members:
        return intervals
    if nuis is not None:
        nuis = nuis[:, np.any(nuis != 0, axis=0) & np.all(np.isfinite(nuis), axis=0)]
    # the campaign's column: the engine torque of 1 % more f0 + f1·v on every test
    campaign = None if nuis is None or not nuis.shape[1] else nuis.sum(1, keepdims=True)
    specs = [] if campaign is None else [campaign] + ([nuis] if per_test else [])
    for cols in specs:  # the campaign's rolling resistance scale, and each test's
        alt = J.refit(sens, r, block, ch.members, cols, settings.hac_lags)
        intervals[:, 0] = np.minimum(intervals[:, 0], alt[:, 0])
        intervals[:, 1] = np.maximum(intervals[:, 1], alt[:, 1])
    if groups is not None and len(ch.members) > 1:  # each member's law of another form, for the other members
        for i, c in enumerate(ch.members):
            others = [k for k in np.flatnonzero(groups == groups[c]) if k != c]
            if not others:
                continue
            alt = J.refit(sens, r, block, ch.members, sens[:, others], settings.hac_lags)
            rest = np.arange(len(ch.members)) != i
            intervals[rest, 0] = np.minimum(intervals[rest, 0], alt[rest, 0])
            intervals[rest, 1] = np.maximum(intervals[rest, 1], alt[rest, 1])
    moved = []
    if campaign is not None and settings.rolling_level_uncertainty > 0.0:
        moved.append(J.shift(sens, ch.members, 100.0 * settings.rolling_level_uncertainty * campaign[:, 0]))
    if torque_by_key is not None and np.all(np.isfinite(torque_by_key[keys])):
        moved.append(J.shift(sens, ch.members, settings.efficiency_uncertainty * torque_by_key[keys]))
    mass = next((sc for sc in group if sc.candidate.name == "payload"), None)
    if mass is not None:
        per_kg = mass.pooled.s[np.searchsorted(mass.pooled.key, keys)] / mass.candidate.reference
        moved.append(J.shift(sens, ch.members, settings.mass_uncertainty * mass_kg * per_kg))
    if moved:
        extra = np.sqrt(np.sum(np.square(moved), axis=0))
        intervals[:, 0] = ch.slopes - np.hypot(ch.slopes - intervals[:, 0], extra)
        intervals[:, 1] = ch.slopes + np.hypot(intervals[:, 1] - ch.slopes, extra)
    return intervals


def _widen(mine: dict, got: dict) -> None:
    """``mine``'s stated intervals (parameter -> [lo, hi]) widened to the union with ``got``'s."""
    for key, (lo, hi) in got.items():
        if key in mine:
            mine[key] = [min(mine[key][0], lo), max(mine[key][1], hi)]


def _outside_row(rnd: int, group: list, ch: J.JointChoice, k: int | None, outside: int) -> dict:
    """The candidates row of the shape outside the library (a torque growing with the engine speed squared):
    its size at 2000 rpm where the joint choice took it (member ``k``), never accepted."""
    return _blank_row(rnd, "engine_speed_loss", group[0].candidate.measure,
                      params={"nm_at_2000_rpm": math.nan if k is None else float(ch.slopes[k] * ENGINE_SPEED_LOSS_NM)},
                      slope=math.nan if k is None else float(ch.slopes[k]),
                      z=math.nan if k is None else float(ch.z[k]), win_rate=float(ch.inclusion[outside]),
                      joint_holdout_gain=ch.holdout_gain)


def _common_keys(keys: list[np.ndarray]) -> np.ndarray:
    """The sample ids every pool has, increasing (each pool's ids are distinct and not negative)."""
    if len(keys) == 1:
        return keys[0]
    seen = np.zeros(max(int(k.max()) + 1 if k.size else 0 for k in keys), dtype=np.int64)
    for k in keys:
        seen[k] += 1
    return np.flatnonzero(seen == len(keys))


def _joint_trial(group: list[Screened], rnd: int, rows: list, settings: GapSettings, rpm_by_key: np.ndarray,
                 nuisance_by_key: np.ndarray | None = None, torque_by_key: np.ndarray | None = None,
                 mass_kg: float = 0.0):
    """The candidates of one measure fitted together (``fmtvproc.gap_joint.choose``): the chosen set as one
    trial of effects at their joint amplitudes, each with its bootstrap inclusion rate and interval; rows for
    every candidate of the group. They compete with a shape no candidate has, a torque growing with the engine
    speed squared: where the residual prefers it, it is reported (a row "engine_speed_loss", outside the
    library, never accepted) instead of giving its part to the wind or the accessories."""
    col_sc = [alt for sc in group for alt in (sc.alternatives or (sc,))]  # a column per candidate and value
    owner = np.array([c for c, sc in enumerate(group) for _ in (sc.alternatives or (sc,))])
    keys = _common_keys([sc.pooled.key for sc in col_sc])
    if keys.size < 100:
        for sc in group:
            rows.append(_row(rnd, sc, 0.0, False))
        return None
    cols, r, block = [], None, None
    for sc in col_sc:
        pos = np.searchsorted(sc.pooled.key, keys)
        cols.append(sc.pooled.s[pos])
        if r is None:
            r, block = sc.pooled.r[pos], sc.pooled.block[pos]
    outside = len(cols)
    cols.append(ENGINE_SPEED_LOSS_NM * (rpm_by_key[keys] / 2000.0) ** 2)
    groups = np.append(owner, len(group))
    sens = np.column_stack(cols)
    if not np.all(np.isfinite(sens)):
        sens, outside, groups = sens[:, :outside], None, groups[:outside]
    nuis = None if nuisance_by_key is None else nuisance_by_key[keys]

    unsure: set[int] = set()  # columns whose interval with the model-form term holds zero

    def allowed(c, slope):
        if c == outside:
            return slope > 0.0
        cand = col_sc[c].candidate
        return c not in unsure and cand.in_bounds(slope * cand.reference_at(col_sc[c].nonlinear), slope,
                                                  col_sc[c].nonlinear)

    for _ in range(len(col_sc)):
        # an effect the model's known shortcomings could make or unmake is not named: its interval with the
        # model-form term must leave out zero, else the choice is made again without it
        ch = J.choose(sens, r, block, allowed=allowed, z_min=settings.z_min, lags=settings.hac_lags,
                      penalty=settings.joint_penalty, bootstrap=settings.bootstrap, seed=settings.seed,
                      inclusion_min=settings.win_rate_min, groups=groups)
        intervals = _model_form_intervals(ch, sens, r, block, nuis, group, keys, torque_by_key, mass_kg, settings,
                                          per_test=False, groups=groups)
        # the least sure of them first: the one whose interval reaches furthest past zero for its size
        holds_zero = {c: min(hi, -lo) / (hi - lo) for c, (lo, hi) in zip(ch.members, intervals, strict=True)
                      if c != outside and lo <= 0.0 <= hi}
        if not holds_zero:
            break
        unsure.add(max(holds_zero, key=holds_zero.get))
    intervals = _model_form_intervals(ch, sens, r, block, nuis, group, keys, torque_by_key, mass_kg, settings,
                                      groups=groups)
    stated = {c: _stated_slopes(col_sc[c], intervals[i]) for i, c in enumerate(ch.members) if c != outside}
    # a nonlinear value the held-out error cannot tell from the chosen one widens the interval of what is
    # stated: the union with its own fit's (with the model-form term), where its members hold as the chosen do
    for i, t in J.rivals(ch, groups, settings.joint_penalty):
        alt = J.fitted(sens, r, block, t, settings.hac_lags)
        if all(abs(z) >= settings.z_min and allowed(c, b) for c, b, z in zip(t, alt.slopes, alt.z, strict=True)):
            alt_iv = _model_form_intervals(alt, sens, r, block, nuis, group, keys, torque_by_key, mass_kg, settings,
                                           groups=groups)
            new = next(c for c in t if c not in ch.members)
            _widen(stated[ch.members[i]], _stated_slopes(col_sc[new], alt_iv[t.index(new)]))
    members = {c: i for i, c in enumerate(ch.members)}
    if outside is not None:
        rows.append(_outside_row(rnd, group, ch, members.get(outside), outside))
        members.pop(outside, None)
    order = sorted(members, key=lambda c: -abs(ch.z[members[c]]))  # the strongest member first
    ok = bool(members) and ch.holdout_gain >= settings.holdout_floor and \
        all(ch.inclusion[c] >= settings.win_rate_min for c in members)
    chosen_col = {int(owner[c]): c for c in members}  # candidate -> its chosen column
    effects, trial_rows = [], []
    rank = {int(owner[c]): i for i, c in enumerate(order)}
    for g, sc in sorted(enumerate(group), key=lambda x: rank.get(x[0], len(group))):
        inclusion = float(ch.inclusion[np.flatnonzero(owner == g)[0]])
        if g in chosen_col:
            c = chosen_col[g]
            i = members[c]
            at = col_sc[c]
            slope = float(ch.slopes[i])
            ref = at.candidate.reference_at(at.nonlinear)
            joint = replace(at, slope=slope, amplitude=slope * ref, z=float(ch.z[i]), alternatives=())
            rows.append(_row(rnd, joint, inclusion, ok, joint_holdout_gain=ch.holdout_gain))
            trial_rows.append(len(rows) - 1)
            effects.append(Accepted(at.candidate.name, at.candidate.measure, _params(joint), stated[c], inclusion,
                                    rnd, math.nan, joint))
        else:
            rows.append(_row(rnd, sc, inclusion, False, joint_holdout_gain=ch.holdout_gain))
    return (effects, trial_rows, ch.holdout_gain) if ok else None


@dataclass(frozen=True, eq=False)
class SearchResult:
    candidates: pd.DataFrame  # one row per round and candidate
    accepted: list  # Accepted, in the order they were added


def _each(threads: ThreadPoolExecutor | None, run: Callable, items: list) -> list:
    """``run`` of each item, in their order, on ``threads`` if given (the solver releases the GIL)."""
    if threads is not None and len(items) > 1:
        return list(threads.map(run, items))
    return [run(m) for m in items]


def search(base_p: SimParams, tests: list[Measured], driver: Driver, dt_s: float, fuel_kg_per_l: float, track: Track,
           settings: GapSettings = GapSettings(), progress: Progress | None = None,
           workers: int = 1, cache: ScreenCache | None = None) -> SearchResult:
    """Screen, confirm, accept, add and repeat until nothing passes (module docstring). ``workers`` threads
    run the round's solver runs and screen the candidates side by side (the solver releases the GIL; the result
    is the same for any number); ``cache`` keeps the screened measures for another search over the same tests."""
    with ThreadPoolExecutor(workers) if workers > 1 else nullcontext() as threads:
        return _search(base_p, tests, driver, dt_s, fuel_kg_per_l, track, settings, progress, threads, cache)


def _search(base_p: SimParams, tests: list[Measured], driver: Driver, dt_s: float, fuel_kg_per_l: float,
            track: Track, settings: GapSettings, progress: Progress | None, threads: ThreadPoolExecutor | None,
            cache: ScreenCache | None) -> SearchResult:
    lib = library(track)
    accepted: list[Accepted] = []
    rows = []
    for rnd in range(1, settings.max_rounds + 1):
        at_test = {m.test: model_with(base_p, accepted)(m) for m in tests}  # this round's model, once per test

        def model_of(m, at_test=at_test):
            return at_test[m.test]

        base_runs = _each(threads, lambda m, model_of=model_of: simulate(model_of(m), m, driver, dt_s, keep=True),
                          tests)
        done = {a.name for a in accepted}
        todo = [cand for cand in lib if cand.name not in done]

        def screen_one(cand, model_of=model_of, base_runs=base_runs):
            return screen(cand, model_of, tests, base_runs, driver, dt_s, fuel_kg_per_l, settings, cache)

        label = f"round {rnd}: screening candidates"
        got = list(counted((threads.map if threads is not None else map)(screen_one, todo), len(todo), label,
                           progress))
        screened = [sc for sc in got if sc is not None]
        wins = win_rates([sc for sc in screened if sc.candidate.measure not in JOINT_MEASURES], settings)
        rpm_by_key = np.concatenate([m.table["engine_speed_rpm"].to_numpy(float) for m in tests])
        nuisance = rolling_columns(tests, model_of, base_runs) if settings.rolling_spread else None
        torque_by_key = np.concatenate([_aligned(runs.kinematic, "engine_torque_nm", len(m.table))
                                        for m, runs in zip(tests, base_runs, strict=True)])
        trials = []  # (effects to add together, their rows)
        for sc in screened:
            if sc.candidate.measure in JOINT_MEASURES:
                continue
            w = wins.get(sc.candidate.name, 0.0)
            ok = (abs(sc.z) >= settings.z_min and sc.holdout_gain >= settings.holdout_floor
                  and w >= settings.win_rate_min and sc.in_bounds)
            rows.append(_row(rnd, sc, w, ok))
            if ok:
                trials.append(([Accepted(sc.candidate.name, sc.candidate.measure, _params(sc), _interval(sc), w,
                                         rnd, math.nan, sc)], [len(rows) - 1], sc.holdout_gain))
        for measure_name in JOINT_MEASURES:
            group = [sc for sc in screened if sc.candidate.measure == measure_name]
            if group:
                trial = _joint_trial(group, rnd, rows, settings, rpm_by_key, nuisance, torque_by_key,
                                     base_p.mass_kg)
                if trial is not None:
                    trials.append(trial)
        if progress:
            progress(f"round {rnd}: {len(trials)} trials from {len(screened)} candidates pass the screen")
        best = None
        for effects, trial_rows, _gain in sorted(trials, key=lambda x: -x[2])[:3]:
            name = effects[0].measure
            trial_of = model_with(base_p, [*accepted, *effects])
            runs = _each(threads, lambda m, trial_of=trial_of, name=name: simulate(trial_of(m), m, driver, dt_s,
                                                                                   dynamic=name == "speed"), tests)
            before = own_measure_ss(name, tests, base_runs, fuel_kg_per_l, settings)
            after = own_measure_ss(name, tests, runs, fuel_kg_per_l, settings)
            gain = 1.0 - after / before if before > 0 else 0.0
            # honest acceptance: the effects' own measure, where they act, must shrink on the held-out blocks
            act = _active(name, tests, base_runs, runs, fuel_kg_per_l)
            own_before = own_measure_ss(name, tests, base_runs, fuel_kg_per_l, settings, act)
            own_after = own_measure_ss(name, tests, runs, fuel_kg_per_l, settings, act)
            shrink = 1.0 - own_after / own_before if own_before > 0 else 0.0
            for row in trial_rows:
                rows[row]["confirmed_gain"] = gain
                rows[row]["own_shrink"] = shrink
            if gain >= settings.holdout_floor and shrink >= settings.holdout_floor and (best is None or
                                                                                      gain > best[1]):
                best = (effects, gain, trial_rows, 100.0 * shrink)
        if best is None:
            break
        effects, gain, trial_rows, shrink_pct = best
        for row in trial_rows:
            rows[row]["accepted"] = True
        for a in effects:
            accepted.append(replace(a, shrink_pct=shrink_pct))
            if progress:
                progress(f"accepted {a.name} {a.params}")
    return SearchResult(candidates=pd.DataFrame(rows), accepted=accepted)


# ---- the gap, before and after, where and in which region ------------------------------------------------------

def from_decoded(table: pd.DataFrame, test: str, cycle: DriveCycle) -> tuple[Measured, list[str]]:
    """A decoded drive-cycle table as a ``Measured`` test on its cycle's time (``fmtvproc.cycle_alignment``: the
    cycle's start found in the log, the table shifted by it to the nearest 0.1 s and cut to the cycle), with
    notes on what was found and assumed: the offset and how well the truck followed the cycle, speed gaps
    interpolated (0 before the first sample), pedal 0 where missing, standard air without weather channels,
    lap distance 0 without LapDAQ."""
    notes = []
    t = table.copy()
    ok = np.isfinite(t["time_s"].to_numpy(float)) & np.isfinite(t["vehicle_speed_kph"].to_numpy(float))
    if ok.sum() < 0.5 * min(len(t), cycle.duration_s / SAMPLE_S):
        raise InputDataError(f"test {test}: vehicle_speed_kph holds {int(ok.sum())} values of {len(t)} samples, "
                             f"too few to compare with cycle {cycle.name}", hint="decode the whole test")
    fuel = [c for c in ("fuel_rate_lph", "fuel_flow_kgph") if c in t and np.isfinite(t[c].to_numpy(float)).any()]
    if not fuel:
        raise InputDataError(f"test {test}: neither fuel_rate_lph (ECU) nor fuel_flow_kgph (meter) holds a value",
                             hint="decode the test with a log carrying LFE or its LapDAQ record")
    al = align(t["time_s"].to_numpy(float)[ok], t["vehicle_speed_kph"].to_numpy(float)[ok], cycle.time_s,
               cycle.speed_kph) if ok.sum() > 10 else None
    if al is None or not math.isfinite(al.offset_s):
        notes.append(f"{test}: the log holds less than {100 * 0.9:.0f} % of cycle {cycle.name}; compared from the "
                     "log's start and not against a run over the cycle")
        al = Alignment(0.0, math.nan, 0.0, 0.0, False)
    elif not al.follows:
        notes.append(f"{test}: the truck does not follow cycle {cycle.name} ({al.within_tolerance_pct:.1f} % of its "
                     "samples inside the driver's tolerance): left out of the comparisons with a run over the cycle")
    shift = round(al.offset_s / SAMPLE_S) * SAMPLE_S
    t["time_s"] = t["time_s"].to_numpy(float) - shift
    n = int(round(cycle.duration_s / SAMPLE_S)) + 1
    t = t[(t["time_s"] >= -1e-6) & (t["time_s"] <= cycle.duration_s + 1e-6)].reset_index(drop=True)
    grid = np.round(np.arange(n) * SAMPLE_S, 6)
    t = t.set_index(np.round(t["time_s"].to_numpy(), 1)).loc[lambda d: ~d.index.duplicated()].reindex(grid)
    t["time_s"] = grid
    v = t["vehicle_speed_kph"].astype(float)
    have = np.flatnonzero(v.notna().to_numpy())
    inner = int(v.iloc[have[0]:have[-1] + 1].isna().sum()) if have.size else 0
    edge = int(v.isna().sum()) - inner  # the log ending (or starting) within the cycle: held at its last speed
    if inner or edge > int(round(1.0 / SAMPLE_S)):
        notes.append(f"{test}: {inner + edge} speed samples missing, interpolated")
    t["vehicle_speed_kph"] = v.interpolate(limit_direction="both").fillna(0.0).clip(lower=0.0)
    t["accel_pedal_pct"] = t.get("accel_pedal_pct", pd.Series(0.0, index=t.index)).astype(float).fillna(0.0)
    for col in ("engine_speed_rpm", "engine_torque_nm", "fuel_flow_kgph", "fuel_rate_lph", "gear_selected"):
        if col not in t:
            t[col] = np.nan
            notes.append(f"{test}: no {col}; its measure is left out")
    temp = float(np.nanmean(t["ambient_temp_c"])) if "ambient_temp_c" in t and t["ambient_temp_c"].notna().any() \
        else None
    baro = float(np.nanmean(t["baro_kpa"])) if "baro_kpa" in t and t["baro_kpa"].notna().any() else None
    if temp is None or baro is None:
        notes.append(f"{test}: no weather channels; standard air (20 °C, 98.21 kPa) assumed")
    lap = t["lap_distance_m"].dropna() if "lap_distance_m" in t else pd.Series(dtype=float)
    if lap.empty:
        notes.append(f"{test}: no lap distance; the test is taken to start at point A")
    m = Measured(test=test, cycle=cycle, table=t.reset_index(drop=True),
                 temp_c=temp if temp is not None else REFERENCE_TEMP_C,
                 baro_kpa=baro if baro is not None else REFERENCE_BARO_KPA,
                 start_lap_m=float(lap.iloc[0]) if not lap.empty else 0.0, alignment=al)
    return m, notes


def _fuel_rate_measured(m: Measured, fuel_kg_per_l: float) -> np.ndarray:
    t = m.table
    if np.isfinite(t["fuel_rate_lph"].to_numpy(float)).any():
        return t["fuel_rate_lph"].to_numpy(float) * fuel_kg_per_l
    return t["fuel_flow_kgph"].to_numpy(float)


def _phase(m: Measured) -> np.ndarray:
    v = m.table["vehicle_speed_kph"].to_numpy(float)
    acc = np.gradient(v / KGPH_S_PER_G, SAMPLE_S)
    pedal = m.table["accel_pedal_pct"].to_numpy(float)
    out = np.full(v.size, "cruising", dtype=object)
    out[acc > 0.1] = "accelerating"
    out[(acc < -0.1) & (pedal > 0.5)] = "decelerating"
    out[(pedal <= 0.5) & (v > 1.0)] = "overrun/braking"
    out[v <= 1.0] = "idle"
    return out


SPEED_BANDS_KPH = (0.0, 20.0, 40.0, 60.0, 80.0, 200.0)


def comparison(model_of: Callable, tests: list[Measured], driver: Driver, dt_s: float, fuel_kg_per_l: float,
               settings: GapSettings) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    """Per test: fuel measured (meter) and modelled [g], the gap (model − measured) [g, %], torque, fuel-rate and
    engine-speed RMSE overall and on the held-out blocks, gear agreement, and the study's comparison (the model
    driven over the cycle: its fuel and speed error); per region (speed band, gear, phase): RMSE and the fuel gap
    [g per test]; and the traces (test -> kinematic, (test, "dynamic") -> dynamic)."""
    rows, reg, traces = [], [], {}
    per = int(round(settings.block_s / SAMPLE_S))
    for m in tests:
        runs = simulate(model_of(m), m, driver, dt_s, dynamic=True)
        kin = runs.kinematic
        traces[m.test] = kin
        traces[(m.test, "dynamic")] = runs.dynamic
        n = len(m.table)
        dyn_g = float(runs.dynamic["fuel_cum_g"][-1])
        dv, dv_mask = measure("speed", m, runs, fuel_kg_per_l)
        dv = m.table["vehicle_speed_kph"].to_numpy(float) - dv
        rpm_model, rpm_mask = _aligned(kin, "engine_speed_rpm", n), m.table["vehicle_speed_kph"].to_numpy() > 1.0
        drpm = m.table["engine_speed_rpm"].to_numpy(float) - rpm_model
        rpm_mask = rpm_mask & np.isfinite(drpm)
        gear_meas = m.table["gear_selected"].to_numpy(float)
        gear_known = rpm_mask & np.isfinite(gear_meas)
        gear_agree = float(np.mean(_aligned(kin, "gear_selected", n)[gear_known] == gear_meas[gear_known])) \
            if gear_known.any() else math.nan
        meas_fuel = _fuel_rate_measured(m, fuel_kg_per_l)
        model_fuel = _aligned(kin, "fuel_rate_lph", n) * fuel_kg_per_l
        meter = m.table["fuel_flow_kgph"].to_numpy(float)
        measured_g = float(np.nansum(meter) * SAMPLE_S / KGPH_S_PER_G)
        model_g = float(_aligned(kin, "fuel_cum_g", n)[-1])
        tq_model, tq_mask = measure("torque", m, runs, fuel_kg_per_l)
        dtq = m.table["engine_torque_nm"].to_numpy(float) - tq_model
        dfu = meas_fuel - model_fuel
        fu_mask = np.isfinite(dfu) & (m.table["vehicle_speed_kph"].to_numpy() > 1.0)
        odd = (np.arange(n) // per) % 2 == 1
        rms = lambda x, k: float(np.sqrt(np.mean(x[k] ** 2))) if k.any() else math.nan  # noqa: E731
        rows.append({"test": m.test, "cycle": m.cycle.name, "fuel_measured_g": measured_g, "fuel_model_g": model_g,
                     "fuel_gap_g": model_g - measured_g, "fuel_gap_pct": 100.0 * (model_g / measured_g - 1.0),
                     "torque_rmse_nm": rms(dtq, tq_mask), "fuel_rate_rmse_kgph": rms(dfu, fu_mask),
                     "torque_rmse_holdout_nm": rms(dtq, tq_mask & odd),
                     "fuel_rate_rmse_holdout_kgph": rms(dfu, fu_mask & odd),
                     "engine_speed_rmse_rpm": rms(drpm, rpm_mask), "gear_agreement_pct": 100.0 * gear_agree,
                     # the study's comparison (Figure 34): the model driven over the cycle by its driver, on the
                     # aligned window of a test that follows its cycle
                     "fuel_model_dynamic_g": dyn_g if m.follows_cycle else math.nan,
                     "fuel_gap_dynamic_pct": 100.0 * (dyn_g / measured_g - 1.0) if m.follows_cycle else math.nan,
                     "speed_rmse_dynamic_kph": rms(dv, dv_mask),
                     **(m.alignment.as_dict() if m.alignment is not None else {})})
        v = m.table["vehicle_speed_kph"].to_numpy(float)
        band = np.digitize(v, SPEED_BANDS_KPH[1:-1])
        labels = {"speed_band": np.array([f"{SPEED_BANDS_KPH[b]:.0f}-{SPEED_BANDS_KPH[b + 1]:.0f} km/h"
                                          for b in band]),
                  "gear": np.array([f"gear {g:.0f}" if np.isfinite(g) else "gear ?" for g in
                                    m.table["gear_selected"].to_numpy(float)]),
                  "phase": _phase(m)}
        for kind, lab in labels.items():
            for value in np.unique(lab):
                k = lab == value
                reg.append({"test": m.test, "cycle": m.cycle.name, "kind": kind, "region": value,
                            "samples": int(k.sum()), "sq_torque": float(np.sum(dtq[k & tq_mask] ** 2)),
                            "n_torque": int((k & tq_mask).sum()), "sq_fuel": float(np.sum(dfu[k & fu_mask] ** 2)),
                            "n_fuel": int((k & fu_mask).sum()),
                            "fuel_gap_g": -float(np.nansum(np.where(k, dfu, 0.0)) * SAMPLE_S / KGPH_S_PER_G)})
    r = pd.DataFrame(reg)
    regions = r.groupby(["cycle", "kind", "region"], sort=True).agg(
        samples=("samples", "sum"), sq_torque=("sq_torque", "sum"), n_torque=("n_torque", "sum"),
        sq_fuel=("sq_fuel", "sum"), n_fuel=("n_fuel", "sum"), fuel_gap_g=("fuel_gap_g", "mean")).reset_index()
    with np.errstate(invalid="ignore", divide="ignore"):
        regions["torque_rmse_nm"] = np.sqrt(regions.sq_torque / regions.n_torque)
        regions["fuel_rate_rmse_kgph"] = np.sqrt(regions.sq_fuel / regions.n_fuel)
    regions = regions.drop(columns=["sq_torque", "n_torque", "sq_fuel", "n_fuel"])
    return pd.DataFrame(rows), regions, traces


def _long_run_sd(x: np.ndarray, lags: int) -> float:
    x = x - x.mean()
    var = float(x @ x) / x.size
    for lag in range(1, min(lags, x.size - 1) + 1):
        var += 2.0 * (1.0 - lag / (lags + 1.0)) * float(x[lag:] @ x[:-lag]) / x.size
    return math.sqrt(max(var, 1e-12))


def windows(tests: list[Measured], traces: dict, fuel_kg_per_l: float, settings: GapSettings, *,
            min_length_s: float = 20.0, threshold: float = 4.0, max_windows: int = 12) -> pd.DataFrame:
    """Time windows where the fuel-rate residual (averaged over the tests of a cycle) departs
    from its overall level: binary segmentation on its mean, a split kept when the CUSUM statistic exceeds
    ``threshold`` long-run (HAC) standard deviations; each window with its mean residuals and fuel gap (model −
    measured, the sign of every reported gap), speed and gear (study Figure 34's 200-300 s)."""
    out = []
    by_cycle: dict[str, list[Measured]] = {}
    for m in tests:
        by_cycle.setdefault(m.cycle.name, []).append(m)
    per = int(round(min_length_s / SAMPLE_S))
    for cname, group in by_cycle.items():
        n = min(len(m.table) for m in group)
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # samples no test has (the logs' first instants)
            dfu = np.nanmean([_fuel_rate_measured(m, fuel_kg_per_l)[:n] - _aligned(traces[m.test], "fuel_rate_lph", n)
                              * fuel_kg_per_l for m in group], axis=0)
            dtq = np.nanmean([m.table["engine_torque_nm"].to_numpy(float)[:n] - _aligned(traces[m.test],
                              "engine_torque_nm", n) for m in group], axis=0)
        speed = np.nanmean([m.table["vehicle_speed_kph"].to_numpy(float)[:n] for m in group], axis=0)
        x = np.nan_to_num(dfu)
        sd = _long_run_sd(x, settings.hac_lags)
        cuts = [0, n]
        stack = [(0, n)]
        while stack and len(cuts) < max_windows + 1:
            a, b = stack.pop()
            if b - a < 2 * per:
                continue
            seg = x[a:b]
            k = np.arange(1, seg.size)
            s = np.cumsum(seg)[:-1] - k / seg.size * seg.sum()
            stat = np.abs(s) / np.sqrt(k * (seg.size - k) / seg.size)
            stat[:per] = 0.0
            stat[-per:] = 0.0
            j = int(np.argmax(stat))
            if stat[j] > threshold * sd:
                cut = a + j + 1
                cuts.append(cut)
                stack += [(a, cut), (cut, b)]
        cuts = sorted(set(cuts))
        overall = float(np.mean(x))
        for a, b in zip(cuts, cuts[1:], strict=False):
            seg = x[a:b]
            z = (seg.mean() - overall) / (sd / math.sqrt(seg.size))
            gears = group[0].table["gear_selected"].to_numpy(float)[a:b]
            gears = gears[np.isfinite(gears)]
            out.append({"cycle": cname, "start_s": a * SAMPLE_S, "end_s": b * SAMPLE_S,
                        "fuel_residual_kgph": -float(seg.mean()),
                        "torque_residual_nm": -float(np.nanmean(dtq[a:b])),
                        "fuel_gap_g": -float(seg.sum() * SAMPLE_S / KGPH_S_PER_G), "z": -float(z),
                        "significant": bool(abs(z) >= threshold),
                        "mean_speed_kph": float(np.mean(speed[a:b])),
                        "max_speed_kph": float(np.max(speed[a:b])),
                        "main_gear": int(np.bincount(gears.astype(int)).argmax()) if gears.size else -1})
    return pd.DataFrame(out)


#: [%] a fuel gap left after the accepted effects at least this large is reported as unexplained (the shipped
#: campaign's is 0.3 %, the independent truck's controls 1-2 %: its converter and shift losses have no candidate)
UNEXPLAINED_MIN_PCT = 0.5
#: the shapes a residual's signature is told by: engine-side torque [N·m] per unit of each
SIGNATURES = {
    "force-like": "a constant force at the wheels [N] (rolling resistance, a dragging brake, grade)",
    "power-like": "a constant power off the engine [kW] (accessories)",
    "speed-like": "a force growing with the vehicle speed squared [N at 100 km/h] (aero, wind)",
    "engine-speed-like": "a torque growing with the engine speed squared [N·m at 2000 rpm] (a parasitic loss)",
}


def _shapes(p: SimParams, m: Measured, kin: Trace, n: int) -> dict[str, np.ndarray]:
    gear = _aligned(kin, "gear_selected", n)
    ok = np.isfinite(gear) & (gear >= 1)
    ratio = np.full(n, np.nan)
    ratio[ok] = np.asarray(p.gear_ratio)[gear[ok].astype(int) - 1] * p.axle_ratio_total
    eff = p.axle_efficiency * p.transfer_case_efficiency
    per_newton = p.rolling_radius_m / (ratio * eff)
    rpm = m.table["engine_speed_rpm"].to_numpy(float)
    v = m.table["vehicle_speed_kph"].to_numpy(float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return {"force-like": per_newton, "power-like": 1000.0 / (rpm * math.pi / 30.0),
                "speed-like": per_newton * (v / 100.0) ** 2, "engine-speed-like": (rpm / 2000.0) ** 2}


def _torque_residual_nm(m: Measured, kin: Trace, fuel_kg_per_l: float) -> tuple[np.ndarray, np.ndarray]:
    """The engine torque residual [N·m], measured − model, of a kinematic run, and the torque measure's samples
    where it is finite."""
    model, ok = measure("torque", m, Runs(kinematic=kin, dynamic=None), fuel_kg_per_l)
    r = measured_value("torque", m, fuel_kg_per_l) - model
    return r, ok & np.isfinite(r)


def unexplained(model_of: Callable, tests: list[Measured], after: pd.DataFrame, traces: dict, fuel_kg_per_l: float,
                settings: GapSettings) -> dict:
    """What the accepted effects leave: the fuel gap (model − measured) of the fitted cycle's tests, and the
    signature of the torque residual that is left (the share of its sum of squares each shape of ``SIGNATURES``
    explains alone, with its size); ``unexplained`` when the gap is at least ``UNEXPLAINED_MIN_PCT``. A residual
    whose torque carries no shape (best share under 10 %) is "fuel-only": the map, the converter or the shifts."""
    rows = after[after["test"].isin([m.test for m in tests])]
    measured_g, model_g = float(rows["fuel_measured_g"].sum()), float(rows["fuel_model_g"].sum())
    gap_pct = 100.0 * (model_g / measured_g - 1.0) if measured_g > 0 else math.nan
    r_all, x_all = [], {k: [] for k in SIGNATURES}
    for m in tests:
        kin = traces[m.test]
        n = len(m.table)
        r, mk = _torque_residual_nm(m, kin, fuel_kg_per_l)
        shapes = _shapes(model_of(m), m, kin, n)
        ok = mk & np.all([np.isfinite(v) for v in shapes.values()], axis=0)
        r_all.append(-r[ok])  # model − measured
        for k, v in shapes.items():
            x_all[k].append(v[ok])
    r = np.concatenate(r_all) if r_all else np.array([])
    signature = {}
    for k, parts in x_all.items():
        x = np.concatenate(parts) if parts else np.array([])
        sxx, srr = float(x @ x), float(r @ r)
        if sxx > 0 and srr > 0:
            a = float(x @ r) / sxx
            signature[k] = {"share_pct": 100.0 * float(x @ r) ** 2 / (sxx * srr), "size": -a}
    best = max(signature, key=lambda k: signature[k]["share_pct"]) if signature else None
    kind = best if best and signature[best]["share_pct"] >= 10.0 else "fuel-only"
    return {"fuel_gap_g": model_g - measured_g, "fuel_gap_pct": gap_pct,
            "unexplained": bool(abs(gap_pct) >= UNEXPLAINED_MIN_PCT), "signature": kind,
            "signature_meaning": SIGNATURES.get(kind, "no torque shape: the map, the converter or the shifts"),
            "shapes": signature, "torque_residual_mean_nm": float(np.mean(r)) if r.size else math.nan}


#: [N] a test whose own constant force at the wheels differs from the other tests' by more than this is a
#: test-specific anomaly (a dragging brake, a tyre of its own); tests of one truck on one track differ by tens of
#: newtons (their tyres ±1 %, the day's wind), a dragging brake by hundreds
ANOMALY_FORCE_N = 150.0


#: [%] the largest road-load level at the tests' conditions that the comparison after takes in. The causes of such
#: a level that the model leaves open, each at its size here: the coast-down's fit (about 0.5 %, docs/coastdown.md),
#: the drag's law at a test's temperature (the study's K_m against a tyre's own: up to 2.5 % at 5 °C on the
#: independent truck) and the driveline efficiency (1 %, the configs' estimate): 4 %, rounded up. A larger level is
#: another effect's misfit (a head wind's of 10 % on the independent truck), reported and not taken in.
ROAD_LOAD_LEVEL_MAX_PCT = 5.0


def road_load_level(model_of: Callable, tests: list[Measured], driver: Driver, dt_s: float, fuel_kg_per_l: float,
                    settings: GapSettings) -> dict:
    """The road load's level at the tests' conditions once the accepted effects are in: the least-squares slope
    [%] of the torque residual (measured − model, on the torque measure's samples) on the engine torque of 1 % more
    rolling resistance (``rolling_columns``, every test's in one column), with its Newey-West SE within each test.
    Like the grade, a condition of the tests and not of the truck: the comparison after takes it in where its z
    reaches ``z_min`` and it is within ``ROAD_LOAD_LEVEL_MAX_PCT`` (``applied``); the new model config never."""
    runs = [simulate(model_of(m), m, driver, dt_s, dynamic=False) for m in tests]
    column = rolling_columns(tests, model_of, runs).sum(axis=1)
    pairs = [_torque_residual_nm(m, r.kinematic, fuel_kg_per_l) for m, r in zip(tests, runs, strict=True)]
    res = np.concatenate([r for r, _ in pairs]) if pairs else np.array([])
    ok = (np.concatenate([k for _, k in pairs]) if pairs else np.array([], bool)) & np.isfinite(column)
    test_of = np.repeat(np.arange(len(tests)), [len(m.table) for m in tests])
    level, se = hac_slope(column[ok], res[ok], test_of[ok], settings.hac_lags) if ok.any() else (0.0, math.inf)
    z = level / se if 0.0 < se < math.inf else 0.0
    why = (f"|z| under {settings.z_min:g}" if abs(z) < settings.z_min else
           f"beyond ±{ROAD_LOAD_LEVEL_MAX_PCT:g} %, another effect's misfit" if abs(level) > ROAD_LOAD_LEVEL_MAX_PCT
           else "")
    return {"level_pct": level, "se_pct": se, "z": z, "interval_pct": [level - 1.96 * se, level + 1.96 * se],
            "samples": int(ok.sum()), "max_pct": ROAD_LOAD_LEVEL_MAX_PCT, "applied": not why, "not_applied_why": why}


def with_road_load_level(model_of: Callable, level: dict) -> Callable[[Measured], SimParams]:
    """``model_of`` with the rolling resistance (f0, f1) at ``level`` where it is ``applied``."""
    if not level.get("applied"):
        return model_of
    k = 1.0 + level["level_pct"] / 100.0

    def at(m: Measured) -> SimParams:
        p = model_of(m)
        return p.with_(road_load_f0_n=p.road_load_f0_n * k, road_load_f1_n_per_kph=p.road_load_f1_n_per_kph * k)
    return at


def anomalies(model_of: Callable, tests: list[Measured], driver: Driver, dt_s: float, fuel_kg_per_l: float,
              settings: GapSettings) -> list[dict]:
    """Tests whose torque residual carries a constant force of their own: each test's force-like size (the
    least-squares force at the wheels, N, on its torque samples, residual measured − model) against the median of
    all tests'. Needs three tests or more; at most a third of them can be odd."""
    if len(tests) < 3:
        return []
    sizes = {}
    for m in tests:
        p = model_of(m)
        kin = simulate(p, m, driver, dt_s, dynamic=False).kinematic
        r, mk = _torque_residual_nm(m, kin, fuel_kg_per_l)
        x = _shapes(p, m, kin, len(m.table))["force-like"]
        ok = mk & np.isfinite(x)
        if ok.sum() >= 100:
            sizes[m.test] = float(x[ok] @ r[ok]) / float(x[ok] @ x[ok])
    if len(sizes) < 3:
        return []
    centre = float(np.median(list(sizes.values())))  # robust to one odd test of three
    out = [{"test": test, "signature": "force-like", "size_n": size - centre,
            "window_s": [0.0, float(tests[0].cycle.duration_s)]}
           for test, size in sizes.items() if abs(size - centre) > ANOMALY_FORCE_N]
    # a campaign-wide effect is not an anomaly: at most a third of the tests can be odd
    return out if len(out) <= len(sizes) // 3 else []


@dataclass(frozen=True, eq=False)
class GapReport:
    """Everything ``fmtvproc gap`` reports."""

    search: SearchResult
    primary_cycle: str
    before: pd.DataFrame  # per test
    after: pd.DataFrame
    regions_before: pd.DataFrame
    regions_after: pd.DataFrame
    windows: pd.DataFrame  # before the accepted effects
    windows_after: pd.DataFrame
    traces_before: dict
    traces_after: dict
    unexplained: dict = field(default_factory=dict)  # what the accepted effects leave (``unexplained``)
    anomalies: list = field(default_factory=list)  # test-specific anomalies, left out of the search
    road_load_level: dict = field(default_factory=dict)  # the tests' road-load level (``road_load_level``)

    @staticmethod
    def summary(table: pd.DataFrame) -> dict:
        """Mean over tests per cycle: fuel [g], torque and fuel-rate RMSE (overall and held-out); the fuel gaps [%]
        are those of the totals (the mean model over the mean measured − 1, on the tests that have both), as the
        report gives them, not a mean of the tests' percentages."""
        out = {}
        for cycle, t in table.groupby("cycle", sort=True):
            out[cycle] = {k: float(t[k].mean()) for k in t.columns if k not in ("test", "cycle")}
            for model, pct in (("fuel_model_g", "fuel_gap_pct"), ("fuel_model_dynamic_g", "fuel_gap_dynamic_pct")):
                if model in t.columns and pct in t.columns:
                    both = t[np.isfinite(t[model]) & np.isfinite(t["fuel_measured_g"])]
                    out[cycle][pct] = (100.0 * (float(both[model].sum()) / float(both["fuel_measured_g"].sum())
                                                - 1.0) if len(both) else math.nan)
            out[cycle]["tests"] = int(len(t))
        return out


def analyse(base_p: SimParams, tests: list[Measured], driver: Driver, dt_s: float, fuel_kg_per_l: float, track: Track,
            settings: GapSettings = GapSettings(), progress: Progress | None = None,
            workers: int = 1) -> GapReport:
    """Search on the tests of the most common cycle; the gap before and after on every test (tests of other
    cycles are the second-cycle check: the effects are never fitted on them)."""
    counts = pd.Series([m.cycle.name for m in tests]).value_counts()
    primary = str(sorted(counts[counts == counts.max()].index)[0])
    fit_tests = [m for m in tests if m.cycle.name == primary]
    cache = ScreenCache()
    result = search(base_p, fit_tests, driver, dt_s, fuel_kg_per_l, track, settings, progress, workers, cache)
    # a test that keeps a constant force of its own once the campaign's effects are in is left out, and the search
    # runs again without it (campaign-wide effects such as the oval's climb differ between tests before)
    odd = anomalies(model_with(base_p, result.accepted), fit_tests, driver, dt_s, fuel_kg_per_l, settings)
    if odd:
        if progress:
            progress("test-specific anomalies, left out of the search: " + ", ".join(a["test"] for a in odd))
        fit_tests = [m for m in fit_tests if m.test not in {a["test"] for a in odd}]
        result = search(base_p, fit_tests, driver, dt_s, fuel_kg_per_l, track, settings, progress, workers, cache)
    before, reg_b, tr_b = comparison(model_with(base_p, []), tests, driver, dt_s, fuel_kg_per_l, settings)
    level = road_load_level(model_with(base_p, result.accepted), fit_tests, driver, dt_s, fuel_kg_per_l, settings)
    corrected = with_road_load_level(model_with(base_p, result.accepted), level)
    after, reg_a, tr_a = comparison(corrected, tests, driver, dt_s, fuel_kg_per_l, settings)
    left = unexplained(corrected, fit_tests, after, tr_a, fuel_kg_per_l, settings)
    return GapReport(search=result, primary_cycle=primary, before=before, after=after, regions_before=reg_b,
                     regions_after=reg_a, windows=windows(tests, tr_b, fuel_kg_per_l, settings),
                     windows_after=windows(tests, tr_a, fuel_kg_per_l, settings), traces_before=tr_b, traces_after=tr_a,
                     unexplained=left, anomalies=odd, road_load_level=level)
