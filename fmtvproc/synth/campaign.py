"""A synthetic proving-ground campaign mirroring the study (§4): 7 FTP-72 tests on 02/17 (3) and 02/19 (4), and
continuous coast-down recordings on 02/17 (calm) and 02/18 (windy) with preconditioning and alternating
straights. Pure computation: ``build_campaign`` returns the files' contents; ``fmtvproc.synth.write`` writes."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta

import numpy as np
import pandas as pd

from fmtvproc.canlog.frames import FrameArrays
from fmtvproc.config import load_cycle
from fmtvproc.config.cycle import DriveCycle
from fmtvproc.constants import KM_PER_MI, KPH_PER_MPS, L_PER_US_GAL
from fmtvproc.sim import effects as E
from fmtvproc.sim import kernel as K
from fmtvproc.sim.model import load_sim_model
from fmtvproc.sim.simulate import Driver, simulate_cycle
from fmtvproc.synth import truth as T
from fmtvproc.synth.bus import bus_frames
from fmtvproc.synth.coast import DT_S as COAST_DT_S
from fmtvproc.synth.coast import coast
from fmtvproc.synth.environment import relative_wind, wind_sensor, wind_series

BASE_MODEL = "fmtv_allison_baseline"
FUEL_DENSITY_KG_PER_L = 0.8486  # configs/fuels/df2.toml
PRECONDITION_S = 180.0  # the study's 30 min, shortened to keep the shipped sample small (documented)
COAST_RUNS_PER_DAY = 10
RELEASE_KPH = 91.0
COAST_STOP_KPH = 10.0

#: (test id, day, format) of the drive-cycle tests, study §4.4 (021709_0005 the outlier, 021709_0009 the
#: shift-schedule test, 021909_0003 the correlation test)
DRIVE_TESTS = [("021709_0003", "2009-02-17", "blf"), ("021709_0005", "2009-02-17", "asc.gz"),
               ("021709_0009", "2009-02-17", "log.gz"), ("021909_0001", "2009-02-19", "log.gz"),
               ("021909_0003", "2009-02-19", "txt.gz"), ("021909_0004", "2009-02-19", "asc.gz"),
               ("021909_0006", "2009-02-19", "trc.gz")]
COAST_TESTS = [("021709_0020", "2009-02-17", "blf"), ("021809_0001", "2009-02-18", "log.gz")]


@dataclass
class Recording:
    """One test's raw data: CAN frames, LapDAQ table and the truth trace at 10 Hz."""

    test_id: str
    kind: str
    date: str
    fmt: str
    start_utc: datetime
    frames: FrameArrays
    lapdaq: pd.DataFrame
    truth_trace: pd.DataFrame
    clock_offset_s: float
    start_lap_m: float
    facts: dict = field(default_factory=dict)


def truth_params(truth: T.Truth, day: T.Day, *, drive_day: bool, start_lap_m: float, extra_accessory_kw=0.0):
    """Simulator parameters of the truth truck on a day (road load at the day's air, truth map and converter)."""
    model = load_sim_model(BASE_MODEL)
    base = model.params()
    fmap = T.fuel_map(truth, base.friction_speed_rpm, base.friction_torque_nm)
    k_m = 1.0 + 0.0081 * (day.air_temp_c - 20.0)
    rho = T.air_density(day.air_temp_c, day.baro_kpa)
    up = base.up_kph.copy()
    down = base.down_kph.copy()
    for key, v in truth.up_kph.items():
        up[int(key.split("-")[0]) - 1] = v
    for key, v in truth.down_kph.items():
        down[int(key.split("-")[0]) - 1] = v
    p = base.with_(
        mass_kg=truth.test_mass_kg, wheel_inertia_kgm2=truth.wheel_inertia_kgm2,
        road_load_f0_n=truth.mech_a_n / k_m, road_load_f1_n_per_kph=truth.mech_b_n_per_kph / k_m,
        road_load_f2_mech_n_per_kph2=truth.mech_c_n_per_kph2 / k_m,
        road_load_f2_aero_n_per_kph2=0.5 * rho * truth.frontal_area_m2 * truth.cd_zero_yaw / KPH_PER_MPS**2,
        fuel_speed_rpm=np.asarray(fmap.speed_rpm), fuel_torque_nm=np.asarray(fmap.torque_nm),
        fuel_kgph=np.asarray(fmap.fuel_kgph),
        tc_capacity_factor=base.tc_capacity_factor * truth.converter_k_factor / base.tc_capacity_factor[0],
        up_kph=up, down_kph=down, effects=(), shift_load_gain_kph=truth.shift_load_gain_kph,
    )
    effects = [E.Grade(T.track(truth), start_lap_distance_m=start_lap_m),
               E.Accessory(truth.accessory_kw + extra_accessory_kw), E.FuelMeterLag(truth.fuel_meter_lag_s)]
    if drive_day:
        effects.append(E.SpeedLimiter(truth.speed_limiter_kph))
    driver = Driver(kp=truth.driver_kp, ki=truth.driver_ki, lookahead_s=truth.driver_lookahead_s)
    return E.apply_all(p, effects), driver


def bus_channels(p, table: pd.DataFrame) -> dict[str, np.ndarray]:
    """The CAN signals of a 10 Hz trace (docs/contract.md §3 names). The current gear lags the selected one for the
    duration of a shift (study §4.4: requested vs actual gear)."""
    gear = table["gear_selected"].to_numpy().astype(float)
    current = gear.copy()
    shifting = table["shifting"].to_numpy() > 0
    for i in range(1, gear.size):
        if shifting[i]:
            current[i] = current[i - 1] if gear[i] != gear[i - 1] or current[i - 1] != gear[i] else gear[i]
    ratio = np.where(current > 0, p.gear_ratio[np.clip(current.astype(int), 1, None) - 1], np.nan)
    speed = table["vehicle_speed_kph"].to_numpy()
    wot = np.interp(table["engine_speed_rpm"], p.wot_speed_rpm, p.wot_torque_nm)
    torque = table["engine_torque_nm"].to_numpy()
    return {
        "torque_mode": np.ones(gear.size),
        "engine_speed_rpm": table["engine_speed_rpm"].to_numpy(),
        "engine_torque_pct": np.clip(table["engine_torque_pct"].to_numpy(), 0, 125),
        "demand_torque_pct": np.clip(table["engine_torque_pct"].to_numpy(), 0, 125),
        "friction_torque_pct": table["friction_torque_pct"].to_numpy(),
        "accel_pedal_pct": table["accel_pedal_pct"].to_numpy(),
        "engine_load_pct": np.clip(100 * np.maximum(torque, 0) / np.maximum(wot, 1.0), 0, 100),
        "fuel_rate_lph": table["fuel_rate_lph"].to_numpy(),
        "gear_selected": gear, "gear_current": current, "gear_ratio_actual": ratio,
        "tc_lockup": table["tc_lockup"].to_numpy().astype(float),
        "output_shaft_speed_rpm": speed / KPH_PER_MPS / p.rolling_radius_m * p.axle_ratio_total * 30 / math.pi,
        "vehicle_speed_kph": speed,
        "manifold_pressure_kpa": 100.0 + 160.0 * np.clip(torque / 1169.0, 0, 1),
        "coolant_temp_c": np.full(gear.size, 88.0),
    }


def _lapdaq(time_s, lap_m, fuel_kgph, vr, yaw, truth, rng, track) -> pd.DataFrame:
    """The LapDAQ export (docs/contract.md §2): the wind sensor's readings of the free-stream relative wind."""
    hz, volts = wind_sensor(truth, vr, yaw, rng)
    return pd.DataFrame({"Time [s]": np.round(time_s, 3), "WindSpeed [Hz]": np.round(hz, 2),
                         "WindVane [V]": np.round(volts, 3), "FuelFlow [kg/h]": np.round(fuel_kgph, 3),
                         "LapDist [m]": np.round(np.mod(lap_m, track.lap_length_m), 2)})


def _free_stream(table: pd.DataFrame, lap_m, day, track, rng) -> tuple[np.ndarray, np.ndarray]:
    """Relative wind [km/h] and yaw [deg] of a driven piece in the day's gusting wind."""
    wind, wind_dir = wind_series(day, len(table), 0.1, rng)
    return relative_wind(table["vehicle_speed_kph"].to_numpy(), track.heading_deg(lap_m), wind, wind_dir)


def drive_test(truth: T.Truth, test_id: str, date: str, fmt: str, start_utc: datetime, rng) -> Recording:
    day = truth.days[date]
    track = T.track(truth)
    start_lap = float(rng.uniform(0, track.lap_length_m))
    extra = truth.outlier_accessory_kw if test_id == truth.outlier_test else 0.0
    p, driver = truth_params(truth, day, drive_day=True, start_lap_m=start_lap, extra_accessory_kw=extra)
    result = simulate_cycle(p, load_cycle("ftp72"), driver=driver, dt_s=0.05)
    table = result.table
    t = table["time_s"].to_numpy()
    lap = start_lap + table["distance_m"].to_numpy()
    vr, yaw = _free_stream(table, lap, day, track, rng)
    lapdaq = _lapdaq(t, lap, table["fuel_flow_kgph"].to_numpy(), vr, yaw, truth, rng, track)
    return _recording(truth, p, table, lapdaq, vr, yaw, test_id, "drive_cycle", date, fmt, start_utc, start_lap,
                      rng, facts={"fuel_g": float(table["fuel_cum_g"].iloc[-1]),
                                  "distance_km": float(table["distance_m"].iloc[-1] / 1000.0)})


def _recording(truth, p, table, lapdaq, vr, yaw, test_id, kind, date, fmt, start_utc, start_lap, rng, facts):
    offset = round(float(rng.uniform(0.2, 0.8)) * (1 if rng.random() < 0.5 else -1), 4)
    epoch = fmt in ("blf", "log", "log.gz", "txt", "txt.gz")
    frames = bus_frames(bus_channels(p, table), table["time_s"].to_numpy(), reference_torque_nm=1169.0, rng=rng,
                        clock_offset_s=offset, epoch_start_s=start_utc.timestamp() if epoch else None)
    trace = table.copy()
    trace["lap_distance_m"] = lapdaq["LapDist [m]"].to_numpy()
    trace["wind_speed_rel_kph"] = vr
    trace["wind_yaw_deg"] = yaw
    return Recording(test_id=test_id, kind=kind, date=date, fmt=fmt, start_utc=start_utc, frames=frames,
                     lapdaq=lapdaq, truth_trace=trace, clock_offset_s=offset, start_lap_m=start_lap, facts=facts)


def _segment_cycle(v_from: float, v_to: float, ramp_s: float, hold_s: float) -> DriveCycle:
    return DriveCycle(name="segment", time_s=np.array([0.0, ramp_s, ramp_s + hold_s]),
                      speed_kph=np.array([v_from, v_to, v_to]), path=None)


def coastdown_test(truth: T.Truth, test_id: str, date: str, fmt: str, start_utc: datetime, rng) -> Recording:
    """Preconditioning at 55 km/h, then runs released at the start of alternating straights (A, C)."""
    day = truth.days[date]
    track = T.track(truth)
    pieces, runs = [], []
    lap = float(track.point_distance_m["C"])  # start on straight C-D, preconditioning first
    t_now = 0.0
    v_now = 0.0

    def drive(cycle, stop_at=None):
        nonlocal lap, t_now, v_now
        p, driver = truth_params(truth, day, drive_day=False, start_lap_m=lap)
        table = simulate_cycle(p, cycle, driver=driver, dt_s=0.05).table
        if stop_at is not None:
            pos = np.mod(lap + table["distance_m"].to_numpy(), track.lap_length_m)
            prev = np.roll(pos, 1)
            crossing = ((prev < stop_at) & (pos >= stop_at)) | ((stop_at == 0.0) & (prev > pos))
            ok = np.flatnonzero(crossing & (table["vehicle_speed_kph"].to_numpy() >= RELEASE_KPH - 1.5))
            ok = ok[ok > 0]
            table = table.iloc[: int(ok[0]) + 1] if ok.size else table
        # a piece starts in the state the previous one ended in: drop that duplicate sample, so that position and
        # speed stay continuous over the joins of the one continuous record
        table = (table.iloc[1:] if pieces else table).copy()
        table["time_s"] = table["time_s"] + t_now
        table["distance_m"] = table["distance_m"] + lap
        table["rel_wind_kph"], table["yaw_deg"] = _free_stream(table, table["distance_m"].to_numpy(), day, track,
                                                               rng)
        pieces.append((p, table))
        lap = float(table["distance_m"].iloc[-1])
        t_now = float(table["time_s"].iloc[-1]) + 0.1
        v_now = float(table["vehicle_speed_kph"].iloc[-1])

    drive(_segment_cycle(0.0, 55.0, 30.0, PRECONDITION_S))
    n_wind = int(300 / COAST_DT_S)
    starts = ["A", "C"]
    for k in range(COAST_RUNS_PER_DAY):
        target = track.point_distance_m[starts[k % 2]]
        drive(_segment_cycle(v_now, RELEASE_KPH + 2.0, 40.0, 400.0), stop_at=target)
        wind, wind_dir = wind_series(day, n_wind, COAST_DT_S, rng)
        c = coast(truth, day, track, start_lap_m=lap, start_kph=v_now, stop_kph=COAST_STOP_KPH, wind_mps=wind,
                  wind_from_deg=wind_dir)
        p_idle = pieces[-1][0]
        idle = _idle_table(p_idle, c, t_now, lap).iloc[1:]
        runs.append({"run": k + 1, "start_point": starts[k % 2], "release_kph": float(c["v"][0]),
                     "start_time_s": t_now, "start_lap_m": float(np.mod(lap, track.lap_length_m)),
                     "time_90_to_20_s": _time_between(c["t"], c["v"], 90.0, 20.0)})
        pieces.append((p_idle, idle))
        lap = float(idle["distance_m"].iloc[-1])
        t_now = float(idle["time_s"].iloc[-1]) + 0.1
        v_now = float(idle["vehicle_speed_kph"].iloc[-1])
    table = pd.concat([tb for _, tb in pieces], ignore_index=True)
    table["time_s"] = np.round(np.arange(len(table)) * 0.1, 3)  # one continuous 10 Hz record
    p0 = pieces[0][0]
    lap_all = table["distance_m"].to_numpy()
    vr, yaw = table.pop("rel_wind_kph").to_numpy(), table.pop("yaw_deg").to_numpy()
    lapdaq = _lapdaq(table["time_s"].to_numpy(), lap_all, table["fuel_flow_kgph"].to_numpy(), vr, yaw, truth, rng,
                     track)
    return _recording(truth, p0, table, lapdaq, vr, yaw, test_id, "coastdown", date, fmt, start_utc,
                      float(track.point_distance_m["C"]), rng, facts={"runs": runs})


def _idle_table(p, c, t0: float, lap0: float) -> pd.DataFrame:
    """The 10 Hz trace of a coast in neutral: engine idling, pedal released, gear 0."""
    n = c["t"].size
    idle_rpm = p.idle_speed_rpm
    fr = float(np.interp(idle_rpm, p.friction_speed_rpm, p.friction_torque_nm))
    acc_nm = p.accessory_power_w / (idle_rpm * math.pi / 30)
    fuel_acc = float(K.fuel_kgph(idle_rpm, acc_nm, p.fuel_speed_rpm, p.fuel_torque_nm, p.fuel_kgph))
    return pd.DataFrame({
        "time_s": t0 + c["t"], "vehicle_speed_kph": c["v"], "target_speed_kph": np.zeros(n),
        "engine_speed_rpm": np.full(n, idle_rpm), "engine_torque_nm": np.full(n, acc_nm),
        "engine_torque_pct": np.full(n, 100 * (acc_nm + fr) / p.reference_torque_nm),
        "friction_torque_pct": np.full(n, 100 * fr / p.reference_torque_nm),
        "accel_pedal_pct": np.zeros(n), "fuel_rate_lph": np.full(n, fuel_acc / p.fuel_density_kg_per_l),
        "fuel_flow_kgph": np.full(n, fuel_acc), "gear_selected": np.zeros(n, np.int64),
        "gear_current": np.zeros(n, np.int64), "tc_lockup": np.zeros(n, np.int64),
        "grade_pct": np.zeros(n), "distance_m": lap0 + c["x"], "fuel_cum_g": np.zeros(n),
        "wheel_force_n": np.zeros(n), "brake_force_n": np.zeros(n), "at_full_load": np.zeros(n, np.int64),
        "shifting": np.zeros(n, np.int64), "coupling_mode": np.zeros(n, np.int64),
        "rel_wind_kph": c["vr"], "yaw_deg": c["yaw"],
    })


def _time_between(t, v, v_hi, v_lo):
    if v[0] < v_hi or v[-1] > v_lo:
        return None
    return float(np.interp(-v_lo, -v, t) - np.interp(-v_hi, -v, t))


def weather_table(day: T.Day, start: datetime, end: datetime, rng) -> pd.DataFrame:
    """The proving ground's station over a day's tests, 0.1 Hz (docs/contract.md §2)."""
    n = int((end - start).total_seconds() // 10) + 1
    stamps = [start + timedelta(seconds=10 * i) for i in range(n)]
    wind, wdir = wind_series(day, n, 10.0, rng)
    return pd.DataFrame({
        "Timestamp [UTC]": [s.strftime("%Y-%m-%dT%H:%M:%SZ") for s in stamps],
        "AirTemp [degC]": np.round(day.air_temp_c + rng.normal(0, 0.15, n), 2),
        "BaroPress [kPa]": np.round(day.baro_kpa + rng.normal(0, 0.02, n), 3),
        "RelHum [%]": np.round(day.rel_humidity_pct + rng.normal(0, 0.5, n), 1),
        "WindSpeed [m/s]": np.round(wind, 2), "WindDir [deg]": np.round(wdir, 1),
    })


def build_campaign(seed: int, overrides: dict | None = None, tests: list[str] | None = None):
    """The truth and every recording of a campaign (``tests`` limits it to some test ids)."""
    truth = T.sample_truth(seed, overrides)
    rng = np.random.default_rng(seed + 1)
    recordings = []
    clock = {d: datetime.fromisoformat(d).replace(hour=16, minute=2, second=11, tzinfo=UTC)
             for d in ("2009-02-17", "2009-02-18", "2009-02-19")}
    for test_id, date, fmt in COAST_TESTS + DRIVE_TESTS:
        if tests and test_id not in tests:
            continue
        kind_fn = coastdown_test if (test_id, date, fmt) in COAST_TESTS else drive_test
        rec = kind_fn(truth, test_id, date, fmt, clock[date], rng)
        # the next test starts half an hour after this one ends, on a whole second (LapDAQ start_utc resolution)
        clock[date] += timedelta(seconds=math.ceil(float(rec.truth_trace["time_s"].iloc[-1])) + 1800)
        recordings.append(rec)
    return truth, recordings


def campaign_summary(truth, recordings) -> dict:
    """Figures to compare with the study: fuel economy of the drive cycles, coast-down times, shift schedule."""
    drive = [r for r in recordings if r.kind == "drive_cycle"]
    mpg = {r.test_id: r.facts["distance_km"] / KM_PER_MI
           / (r.facts["fuel_g"] / 1000.0 / FUEL_DENSITY_KG_PER_L / L_PER_US_GAL) for r in drive}
    values = np.array(list(mpg.values()))
    runs = {r.test_id: [x["time_90_to_20_s"] for x in r.facts["runs"]] for r in recordings if r.kind == "coastdown"}
    out = {"mpg": {k: round(v, 3) for k, v in mpg.items()}, "coastdown_90_20_s": runs,
           "shift_up_kph": truth.up_kph, "shift_down_kph": truth.down_kph}
    if values.size:
        out.update(mpg_mean=float(values.mean()), mpg_min=float(values.min()), mpg_max=float(values.max()),
                   mpg_cov_pct=float(100 * values.std(ddof=1) / values.mean()) if values.size > 1 else 0.0)
    return out
