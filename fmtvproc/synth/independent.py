"""Campaigns of the independent truth truck (``synth.truck``) at the decoded-table level (issue 18).

A seed draws a truck whose physics differ in form from the analysis model (``synth.truck``'s docstring) and
whose parameters differ from the configs' the way a real truck's do:

- fuel from its own efficiency surface; friction of its own; WOT within ±3 % of the dealer's curve;
- overrun fuel cut-off only above 1000-1250 rpm and after 0.3-1.2 s; fuelled overrun at 0.7-1.2 kg/h at idle;
- lock-up in 2nd at 6-9 km/h (the configs say 5), another converter (K at stall 56-70, coupling at SR
  0.82-0.9, stall torque ratio 1.9-2.1);
- shifts scattered around the study's §4.4 schedule, taken 0.1-0.4 s after the speed, lasting 0.5-0.9 s with
  the engine's torque cut to 60-90 % (torque management);
- road load from its own coefficients (the coast-down stage's figures stand for the campaign's road-load fit:
  the still-air A, B, C at 20 °C and 98.21 kPa within 0.5 %, docs/coastdown.md), the oval's curves climbing
  1:380-1:460, a 0.3-2 m/s wind of the day with gusts, a fuel meter 1-2 s behind the engine;
- per test: the weather (5-25 °C, 92-98 kPa), a start position on the oval, a driver of its own (PID with
  feed-forward, 0.1-0.4 s reaction), the tyres' state (rolling resistance × N(1, 1 %)), a stand of 0-120 s
  before the cycle starts and 10-60 s after it ends (the cycle's start is in no channel);
- optionally one test with a dragging brake (250-600 N) — the test's own fault;
- a minute of the engine idling in neutral (``Campaign.neutral_idle``): what the coast-downs, which coast in
  neutral, show of the engine (its friction, accessories and losses) in a campaign that has them.

Hidden effects (``HIDDEN``) are the truck's own physics switched on; ``OUTSIDE`` are effects the gap's library
has no candidate for. The tables carry the decoded channels (docs/contract.md §3 names and resolutions: SPN 513/514
in 1 % of the reference torque, speed in 1/256 km/h, engine speed 0.125 rpm, pedal 0.4 %, the ECU fuel rate
in 0.05 L/h, the meter with 0.05 kg/h noise), time from the log's start. No CAN encoding: the shipped campaign
covers that path end to end.

This module imports neither the analysis simulator nor the gap stage (tests/test_synth.py checks).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd
from scipy.signal import lfilter

from fmtvproc.config import load_cycle, load_engine, load_track, load_transmission, load_vehicle
from fmtvproc.constants import KPH_PER_MPS
from fmtvproc.synth import truck as TR

VEHICLE = "fmtv_m1078_a1r"
FUEL_DENSITY_KG_PER_L = 0.8486  # configs/fuels/df2.toml
#: study §4.4 Allison schedule, order-corrected (configs/shift_schedules/allison_experimental.toml), km/h
UP_KPH = (math.inf, 11.05, 22.46, 28.23, 33.67, 53.68, math.inf)
DOWN_KPH = (-math.inf, -math.inf, 8.72, 16.95, 24.05, 31.99, 47.30)

#: hidden effects: truth parameter and the range a seed draws it from
HIDDEN = {
    "accessory": ("power_kw", 2.0, 8.0),
    "payload": ("mass_kg", 500.0, 3000.0),
    "overrun_fuel_cutoff": ("enabled", 0.0, 0.0),  # the truck never cuts fuel on overrun
    "speed_limiter": ("limit_kph", 78.0, 88.0),
    "head_wind": ("speed_kph", 8.0, 20.0),  # sign drawn too
    "rr_warmup": ("amplitude", 0.2, 0.5),
    "tc_lockup": ("delay_kph", 4.0, 10.0),  # 2nd gear locks up this much later than the truck's own speed
}
#: [s] the engine idling in neutral that the campaign's coast-downs would show (they coast in neutral)
NEUTRAL_IDLE_S = 60.0
#: [m] the distance over which the gap states the tyres' warm-up as a mean rise (its ``mean_rise_10km``)
WARMUP_MEAN_OVER_M = 10_000.0
#: effects no candidate of the gap's library has: an engine loss growing with speed squared
OUTSIDE = {"engine_speed_loss": ("nm_per_krpm2", 8.0, 15.0)}


@dataclass(frozen=True)
class Test:
    test: str
    cycle: str
    table: pd.DataFrame  # decoded channels, time from the log's start
    cycle_start_s: float  # when the driver's trace started
    driver_reaction_s: float  # how late the driver follows it: the truck starts the cycle at the sum of the two
    fault: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Campaign:
    seed: int
    truck: TR.Truck
    hidden: dict  # effect -> {parameter: value}
    tests: list
    road_load: dict  # what the coast-down stage gives: f0_n, f1_n_per_kph, f2_mech_n_per_kph2, f2_aero_n_per_kph2
    faulty_test: str | None = None
    #: what the coast-downs show of the engine: a minute idling in neutral (decoded channels)
    neutral_idle: pd.DataFrame | None = None


def draw_truck(rng: np.random.Generator) -> TR.Truck:
    """A truck around the study's FMTV: the configs' geometry and ratios, everything else its own."""
    veh, eng, box = load_vehicle(VEHICLE), load_engine("cat_c7"), load_transmission("allison_3700sp")
    u = lambda lo, hi: float(rng.uniform(lo, hi))  # noqa: E731
    ratio = np.asarray(box.ratio, float)
    up = np.array([v + (rng.normal(0, 0.4) if math.isfinite(v) else 0.0) for v in UP_KPH])
    down = np.array([v + (rng.normal(0, 0.4) if math.isfinite(v) else 0.0) for v in DOWN_KPH])
    lockup = np.zeros(ratio.size)
    lockup[0] = math.inf
    lockup[1] = u(6.0, 9.0)
    axle = veh.transfer_case_ratio * veh.rear_transfer_case_ratio * veh.final_drive_ratio * veh.wheel_end_ratio
    return TR.Truck(
        mass_kg=veh.test_mass_kg * u(0.995, 1.005), wheel_inertia_kgm2=229.6, rolling_radius_m=veh.rolling_radius_m,
        axle_ratio=axle, axle_efficiency=veh.axle_efficiency * veh.transfer_case_efficiency * u(0.995, 1.005),
        brake_capacity_n=60000.0,
        rolling_a_n=u(660.0, 760.0), rolling_b_n_per_kph=u(14.0, 17.5), mech_c_n_per_kph2=u(0.03, 0.05),
        rolling_temp_coeff_per_c=u(0.006, 0.009), frontal_area_m2=6.0, cd_zero_yaw=u(0.84, 0.94),
        cd_yaw_gain=u(0.9, 1.4),
        engine_inertia_kgm2=eng.inertia_kgm2 * u(0.97, 1.03), idle_speed_rpm=u(720.0, 780.0),
        max_speed_rpm=eng.max_speed_rpm, reference_torque_nm=eng.reference_torque_nm,
        wot_speed_rpm=np.asarray(eng.wot_speed_rpm, float),
        wot_torque_nm=np.asarray(eng.wot_torque_nm, float) * u(0.97, 1.03),
        friction_nm=(u(48.0, 58.0), u(6.0, 12.0), u(2.0, 4.0)),
        eta_peak=u(0.40, 0.42), eta_speed_curvature=u(0.04, 0.08), eta_part_load=u(0.25, 0.35),
        eta_part_load_torque_nm=u(120.0, 200.0), overrun_fuel_kgph_at_idle=u(0.7, 1.2), fuel_cutoff=True,
        fuel_cutoff_min_rpm=u(1000.0, 1250.0), fuel_cutoff_delay_s=u(0.3, 1.2), fuel_meter_lag_s=u(1.0, 2.0),
        gear_ratio=ratio, gear_efficiency=np.asarray(box.efficiency, float) * u(0.995, 1.005),
        gearbox_inertia_kgm2=np.asarray(box.inertia_kgm2, float) * u(0.9, 1.1), launch_gear=2, up_kph=up,
        down_kph=down, shift_delay_s=u(0.1, 0.4),
        shift_s=u(0.5, 0.9), shift_torque_frac=u(0.6, 0.9), lockup_kph=lockup, lockup_hysteresis_kph=1.5,
        lockup_engage_s=u(0.3, 0.6), k_stall_rpm_per_sqrt_nm=u(56.0, 70.0), k_shape=u(3.0, 5.0),
        coupling_speed_ratio=u(0.82, 0.9), stall_torque_ratio=u(1.9, 2.1))


def with_hidden(truck: TR.Truck, effect: str, rng: np.random.Generator) -> tuple[TR.Truck, dict]:
    """The truck with one hidden effect of ``HIDDEN`` or ``OUTSIDE`` drawn on, and the effect's truth."""
    key, lo, hi = {**HIDDEN, **OUTSIDE}[effect]
    value = float(rng.uniform(lo, hi))
    if effect == "accessory":
        return replace(truck, accessory_w=value * 1000.0), {key: value}
    if effect == "payload":
        return replace(truck, payload_kg=value), {key: value}
    if effect == "overrun_fuel_cutoff":
        return replace(truck, fuel_cutoff=False), {"enabled": False,
                                                   "overrun_kgph_at_idle": truck.overrun_fuel_kgph_at_idle}
    if effect == "speed_limiter":
        return replace(truck, speed_limit_kph=value), {key: value}
    if effect == "head_wind":
        value *= 1.0 if rng.random() < 0.5 else -1.0
        return replace(truck, head_wind_mps=value / TR.KPH_PER_MPS), {key: value}
    if effect == "rr_warmup":
        d = float(rng.uniform(1000.0, 3000.0))
        # the rise the truck's law (1 + w / (1 + x / d)) averages over the distance the gap states it on
        mean_rise = value * d / WARMUP_MEAN_OVER_M * math.log1p(WARMUP_MEAN_OVER_M / d)
        return replace(truck, rolling_warmup=value, rolling_warmup_m=d), {key: value, "distance_constant_m": d,
                                                                           "mean_rise_10km": mean_rise}
    if effect == "tc_lockup":
        lock = np.array(truck.lockup_kph, float)
        lock[1] += value
        return replace(truck, lockup_kph=lock), {key: value, "lockup_kph_2nd": float(lock[1])}
    if effect == "engine_speed_loss":
        return replace(truck, speed_loss_nm_per_krpm2=value), {key: value}
    raise KeyError(effect)


def _wind(rng, n_steps: int, mean_mps: float, from_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """The day's wind (where it blows to) in the track frame on the truck's steps, with Ornstein-Uhlenbeck
    gusts (30 % of the mean, 7 s) in speed and 10° in direction, evaluated at 1 s and interpolated."""
    n = int(n_steps * TR.STEP_S) + 2
    a = math.exp(-1.0 / 7.0)
    b = math.sqrt(1.0 - a * a)
    noise = rng.normal(size=(n, 2))
    gust, wander = np.zeros(n), np.zeros(n)
    for i in range(1, n):
        gust[i] = a * gust[i - 1] + b * 0.3 * mean_mps * noise[i, 0]
        wander[i] = a * wander[i - 1] + b * 10.0 * noise[i, 1]
    speed = np.maximum(mean_mps + gust, 0.0)
    to = np.radians(from_deg + wander + 180.0)
    t = np.arange(n_steps) * TR.STEP_S
    return np.interp(t, np.arange(n), speed * np.cos(to)), np.interp(t, np.arange(n), speed * np.sin(to))


def _lap_tables(curve_run_per_rise: float):
    track = replace(load_track("apg_oval"), curve_grade=1.0 / curve_run_per_rise)
    lap = np.arange(0.0, track.lap_length_m + 1.0, 1.0)
    heading = np.radians(track.heading_deg(lap))
    grade = np.interp(lap + 0.5, *track.profile())
    slope = np.gradient(grade, lap)
    return track, heading, slope


def decoded_channels(truck: TR.Truck, true: pd.DataFrame, rng: np.random.Generator, temp_c: float,
                     baro_kpa: float, lap_length_m: float, start_lap_m: float) -> pd.DataFrame:
    """The truck's true 10 Hz channels as a decoded table would hold them (module docstring)."""
    ref = truck.reference_torque_nm
    ind_pct = np.clip(np.round(true["indicated_torque_nm"] / ref * 100.0), 0, 125)
    fr_pct = np.round(true["friction_torque_nm"] / ref * 100.0)
    fuel = true["fuel_kgph"].to_numpy()
    a = math.exp(-TR.OUTPUT_S / truck.fuel_meter_lag_s)
    meter = lfilter([1.0 - a], [1.0, -a], fuel, zi=[a * fuel[0]])[0]
    n = len(true)
    return pd.DataFrame({
        "time_s": true["time_s"].to_numpy(),
        "vehicle_speed_kph": np.round(true["vehicle_speed_kph"].to_numpy() * 256.0) / 256.0,
        "engine_speed_rpm": np.round(true["engine_speed_rpm"].to_numpy() * 8.0) / 8.0,
        "engine_torque_pct": ind_pct, "friction_torque_pct": fr_pct,
        "engine_torque_nm": (ind_pct - fr_pct) / 100.0 * ref,
        "accel_pedal_pct": np.round(true["accel_pedal_pct"].to_numpy() / 0.4) * 0.4,
        "fuel_rate_lph": np.round(fuel / FUEL_DENSITY_KG_PER_L / 0.05) * 0.05,
        "fuel_flow_kgph": np.round(np.maximum(meter + rng.normal(0.0, 0.05, n), 0.0), 3),
        "gear_selected": true["gear_selected"].to_numpy(np.int64),
        "gear_current": true["gear_current"].to_numpy(np.int64),
        "tc_lockup": true["tc_lockup"].to_numpy(np.int64),
        "lap_distance_m": np.round(np.mod(start_lap_m + true["distance_m"].to_numpy(), lap_length_m), 2),
        "ambient_temp_c": np.round(temp_c + rng.normal(0.0, 0.15, n), 2),
        "baro_kpa": np.round(baro_kpa + rng.normal(0.0, 0.02, n), 3),
    })


def campaign(seed: int, hidden: tuple[str, ...] = (), *, n_tests: int = 3, cycle: str = "ftp72",
             fault: bool = False, idle_before_s: tuple[float, float] = (0.0, 120.0)) -> Campaign:
    """A campaign of ``n_tests`` tests of the seed's truck over ``cycle`` with the ``hidden`` effects on
    (module docstring); ``fault`` gives one test a dragging brake."""
    # three streams: the same seed gives the same truck and tests whatever is hidden (paired comparisons)
    rng = np.random.default_rng([18, seed, 0])
    truck = draw_truck(rng)
    truths = {}
    hidden_rng = np.random.default_rng([18, seed, 1])
    for effect in hidden:
        truck, truths[effect] = with_hidden(truck, effect, hidden_rng)
    rng = np.random.default_rng([18, seed, 2])
    curve = float(rng.uniform(380.0, 460.0))
    track, heading, slope = _lap_tables(curve)
    wind_mps, wind_from = float(rng.uniform(0.3, 2.0)), float(rng.uniform(0.0, 360.0))
    cyc = load_cycle(cycle)
    faulty = int(rng.integers(0, n_tests)) if fault else -1
    tests = []
    for k in range(n_tests):
        temp, baro = float(rng.uniform(5.0, 25.0)), float(rng.uniform(92.0, 98.0))
        before = float(rng.uniform(*idle_before_s))
        after = float(rng.uniform(10.0, 60.0))
        reaction = float(rng.uniform(0.1, 0.4))
        target = TR.target_trace(cyc.time_s, cyc.speed_kph, before, after, reaction)
        wx, wy = _wind(rng, target.size, wind_mps, wind_from)
        start = float(rng.uniform(0.0, track.lap_length_m))
        cond = TR.Conditions(
            temp_c=temp, baro_kpa=baro, wind_x_mps=wx, wind_y_mps=wy, lap_length_m=track.lap_length_m,
            lap_heading_rad=heading, lap_grade=slope, start_lap_m=start,
            driver_kp_pct_per_kph=float(rng.uniform(40.0, 60.0)), driver_ki_pct_per_kph_s=float(rng.uniform(0.3, 0.6)),
            driver_ff_pct_per_mps2=float(rng.uniform(10.0, 25.0)), driver_reaction_s=reaction,
            rolling_factor=float(rng.normal(1.0, 0.01)))
        t_truck = truck
        fault_info = {}
        if k == faulty:
            drag = float(rng.uniform(250.0, 600.0))
            t_truck = replace(truck, drag_brake_n=drag)
            fault_info = {"drag_brake_n": drag}
        true = TR.drive(t_truck, cond, target)
        table = decoded_channels(truck, true, rng, temp, baro, track.lap_length_m, start)
        tests.append(Test(test=f"i{seed}_{k}", cycle=cycle, table=table, cycle_start_s=before,
                          driver_reaction_s=reaction, fault=fault_info))
    rho_ref = 98.21e3 / (287.05 * 293.15)
    err = rng.normal(1.0, 0.005, 4)
    road_load = {"f0_n": truck.rolling_a_n * err[0], "f1_n_per_kph": truck.rolling_b_n_per_kph * err[1],
                 "f2_mech_n_per_kph2": truck.mech_c_n_per_kph2 * err[2],
                 "f2_aero_n_per_kph2": 0.5 * rho_ref * truck.frontal_area_m2 * truck.cd_zero_yaw / KPH_PER_MPS**2
                 * err[3]}
    # a stream of its own, so the tests are the same with or without it
    idle_rng = np.random.default_rng([18, seed, 3])
    neutral = decoded_channels(truck, TR.idle_in_neutral(truck, NEUTRAL_IDLE_S), idle_rng, temp, baro,
                               track.lap_length_m, 0.0)
    return Campaign(seed=seed, truck=truck, hidden=truths, tests=tests, road_load=road_load,
                    faulty_test=tests[faulty].test if fault else None, neutral_idle=neutral)
