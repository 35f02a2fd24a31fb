"""Model-truth hidden-effect campaigns at the decoded-table level: the gap stage's regression check (issue 9).

Their truth is the analysis model itself plus one hidden effect, built with the gap's own conditions
correction: they check that the search finds what the model can express, never that it holds on a truck that is
not the model (that is ``fmtvproc.synth.independent``'s, issue 18). Kept in the tests for that reason.

"Hidden" means on in the truth, off in the documented default analysis model. A campaign here is a few
drive-cycle tests of a truck whose truth is the analysis model with

- its parameters off by what a campaign's fits leave (road load f0, f1, f2 each × N(1, 0.5 %), the fuel map
  × N(1, 0.5 %): coastdown and bsfc figures of docs/coastdown.md and docs/bsfc.md),
- a human driver of its own (Kp 45-60 %/(km/h), Ki 0.4-0.6, 0.1-0.3 s behind the trace; the emulator's),
- each test at its own weather (5-25 °C, 92-98 kPa) and start position on the oval,
- the measurement chain of the decoded tables: SPN 513 torque in 1 % steps of the reference torque, the
  ECU fuel rate in 0.05 L/h steps, the meter with 0.05 kg/h noise, wheel speed in 1/256 km/h,

and, unless ``effect`` is None, one library effect at a clearly detectable strength (``STRENGTHS``). No CAN
encoding: the shipped campaign covers that path end to end.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from fmtvproc.config.cycle import DriveCycle
from fmtvproc.config.track import Track
from fmtvproc.gap import Measured, test_params
from fmtvproc.sim import effects as E
from fmtvproc.sim.params import SimParams
from fmtvproc.sim.simulate import Driver, simulate_cycle


def lockup_later(p: SimParams, delay_kph: float):
    """The converter lock-up schedule with every gear that locks at a speed locking ``delay_kph`` [km/h] later."""
    speeds = np.array(p.lockup_kph, float)
    finite = np.isfinite(speeds) & (speeds > 0)
    speeds[finite] += delay_kph
    return E.LockupSchedule(tuple(speeds))


#: the hidden effects' strengths: ranges a seed draws from (clearly detectable on three FTP-72 tests)
STRENGTHS = {
    "grade": ("curve_grade", 1.0 / 250.0, 1.0 / 120.0),
    "head_wind": ("speed_kph", 10.0, 20.0),  # sign drawn too
    "accessory": ("power_kw", 4.0, 8.0),
    "payload": ("mass_kg", 1000.0, 2500.0),
    "speed_limiter": ("limit_kph", 80.0, 85.0),  # acting on the FTP-72 for tens of seconds, not at its peak only
    "fuel_meter_lag": ("time_constant_s", 1.0, 2.5),
    "overrun_fuel_cutoff": ("enabled", 0.0, 0.0),
    "rr_warmup": ("amplitude", 0.3, 0.5),
    "tc_lockup": ("delay_kph", 6.0, 12.0),
}


@dataclass(frozen=True)
class HiddenCampaign:
    seed: int
    effect: str | None
    truth: dict  # the hidden effect's parameters
    tests: list


def _hidden(effect: str, rng, track: Track, base: SimParams):
    key, lo, hi = STRENGTHS[effect]
    value = float(rng.uniform(lo, hi))
    if effect == "head_wind":
        value *= 1.0 if rng.random() < 0.5 else -1.0
    truth = {key: value}
    if effect == "grade":
        return truth, lambda lap: E.Grade(replace(track, curve_grade=value), lap)
    if effect == "head_wind":
        return truth, lambda lap: E.HeadWind(value)
    if effect == "accessory":
        return truth, lambda lap: E.Accessory(value)
    if effect == "payload":
        return truth, lambda lap: E.Payload(value)
    if effect == "speed_limiter":
        return truth, lambda lap: E.SpeedLimiter(value)
    if effect == "fuel_meter_lag":
        return truth, lambda lap: E.FuelMeterLag(value)
    if effect == "overrun_fuel_cutoff":
        return {"enabled": False}, lambda lap: E.OverrunFuelCutoff(False)
    if effect == "rr_warmup":
        d = float(rng.uniform(1000.0, 3000.0))
        truth["distance_constant_m"] = d
        truth["mean_rise_10km"] = E.RollingResistanceWarmup(value, d).mean_rise()
        return truth, lambda lap: E.RollingResistanceWarmup(value, d)
    if effect == "tc_lockup":
        return truth, lambda lap: lockup_later(base, value)
    raise KeyError(effect)


def hidden_campaign(base: SimParams, cycle: DriveCycle, track: Track, effect: str | None, seed: int, *,
                    n_tests: int = 3, dt_s: float = 0.05) -> HiddenCampaign:
    """A campaign of ``n_tests`` decoded-level tests over ``cycle`` (module docstring)."""
    rng = np.random.default_rng(seed)
    f = rng.normal(1.0, 0.005, 4)
    truth_p = base.with_(road_load_f0_n=base.road_load_f0_n * f[0],
                         road_load_f1_n_per_kph=base.road_load_f1_n_per_kph * f[1],
                         road_load_f2_mech_n_per_kph2=base.road_load_f2_mech_n_per_kph2 * f[2],
                         road_load_f2_aero_n_per_kph2=base.road_load_f2_aero_n_per_kph2 * f[2],
                         fuel_kgph=np.ascontiguousarray(np.asarray(base.fuel_kgph) * f[3]))
    truth, make = ({}, None) if effect is None else _hidden(effect, rng, track, base)
    tests = []
    for k in range(n_tests):
        lap = float(rng.uniform(0.0, track.lap_length_m))
        temp, baro = float(rng.uniform(5.0, 25.0)), float(rng.uniform(92.0, 98.0))
        m0 = Measured(f"h{seed}_{k}", cycle, None, temp, baro, lap)
        p = test_params(truth_p, m0)
        if make is not None:
            p = E.apply_all(p, [make(lap)])
        driver = Driver(kp=float(rng.uniform(45, 60)), ki=float(rng.uniform(0.4, 0.6)),
                        lookahead_s=float(rng.uniform(-0.3, -0.1)))
        t = simulate_cycle(p, cycle, driver=driver, dt_s=dt_s).table.copy()
        step = base.reference_torque_nm / 100.0  # SPN 513 resolution: 1 % of the reference torque
        t["engine_torque_nm"] = np.round(t["engine_torque_nm"] / step) * step
        t["fuel_rate_lph"] = np.round(t["fuel_rate_lph"] / 0.05) * 0.05
        t["fuel_flow_kgph"] = np.maximum(t["fuel_flow_kgph"] + rng.normal(0.0, 0.05, len(t)), 0.0)
        t["vehicle_speed_kph"] = np.round(t["vehicle_speed_kph"] * 256.0) / 256.0
        t["lap_distance_m"] = np.mod(lap + t["distance_m"], track.lap_length_m)
        t["ambient_temp_c"], t["baro_kpa"] = temp, baro
        tests.append(Measured(m0.test, cycle, t, temp, baro, lap))
    return HiddenCampaign(seed=seed, effect=effect, truth=truth, tests=tests)
