"""The flat parameter set of one vehicle model, built from configs (study §5.1-5.2).

Everything the compiled solvers need, in SI units unless the name says otherwise. A ``SimParams`` is immutable;
effects (``fmtvproc.sim.effects``) return modified copies. The engine-side inertia of gear g is the engine's plus
that gear's gearbox inertia (study Figure 5, taken as referred to the input shaft); the output-side mass is the
vehicle's plus its wheel-end rotating inertia (study §5.2.2, 9099 kg for the M1078).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field, fields, replace

import numpy as np

from fmtvproc.config.engine import EngineConfig
from fmtvproc.config.fuel_map import FuelMap
from fmtvproc.config.shift_schedule import ShiftSchedule
from fmtvproc.config.transmission import TransmissionConfig
from fmtvproc.config.vehicle import VehicleConfig
from fmtvproc.constants import G_MPS2, KELVIN_OFFSET, KPH_PER_MPS, R_DRY_AIR, REFERENCE_BARO_KPA, REFERENCE_TEMP_C

#: [rpm] below the first full-load point the curve falls linearly to zero at this speed (assumed: a diesel's
#: torque collapses below idle; only reached in a lugging transient).
WOT_ZERO_SPEED_RPM = 400.0
#: [km/h] hysteresis of the converter lock-up: unlock this far below the lock-up speed (assumed).
LOCKUP_HYSTERESIS_KPH = 1.0
#: [s] time a lock-up clutch takes to close (assumed, typical 0.2-0.4 s).
LOCKUP_DURATION_S = 0.3
#: [-] service brake capacity as a fraction of the vehicle weight (assumed: 0.6 g, air brakes of a medium truck).
BRAKE_CAPACITY_G = 0.6
#: [rpm] idle-governor proportional band: full fuel this far below idle speed (assumed).
IDLE_GOVERNOR_BAND_RPM = 50.0

#: [s] output sample period of a simulated trace (docs/contract.md §4: 10 Hz)
OUTPUT_PERIOD_S = 0.1


@dataclass(frozen=True)
class Driver:
    """Driver PID on speed error. Units (ours; the study's GT-Drive units are not stated, study §6.3): ``kp``
    [% pedal per km/h], ``ki`` [% pedal per (km/h·s)], ``kd`` [% pedal·s per km/h]; positive output is pedal,
    negative is service brake (-100 % = full brake). ``lookahead_s`` [s]: how far ahead on the trace it aims
    (negative: how far it lags behind, a reaction delay)."""

    kp: float = 40.0
    ki: float = 0.4
    kd: float = 0.0
    lookahead_s: float = 0.5


def air_density_kg_m3(temp_c: float, baro_kpa: float) -> float:
    """Dry-air density [kg/m³] at temperature [°C] and pressure [kPa] (ideal gas)."""
    return baro_kpa * 1000.0 / (R_DRY_AIR * (temp_c + KELVIN_OFFSET))


@dataclass(frozen=True, eq=False)
class SimParams:
    """One vehicle model for the solvers. Arrays are indexed by gear number - 1."""

    # vehicle and road load
    mass_kg: float
    wheel_inertia_kgm2: float
    rolling_radius_m: float
    axle_ratio_total: float  # transfer case x rear transfer case x axle (final drive x wheel end)
    axle_efficiency: float  # transfer case x axle
    transfer_case_efficiency: float
    road_load_f0_n: float
    road_load_f1_n_per_kph: float
    road_load_f2_mech_n_per_kph2: float  # mechanical part of f2
    road_load_f2_aero_n_per_kph2: float  # aerodynamic part of f2, scaled with relative wind speed
    brake_capacity_n: float
    # engine
    engine_inertia_kgm2: float
    idle_speed_rpm: float
    max_speed_rpm: float
    reference_torque_nm: float
    wot_speed_rpm: np.ndarray
    wot_torque_nm: np.ndarray
    friction_speed_rpm: np.ndarray
    friction_torque_nm: np.ndarray
    fuel_speed_rpm: np.ndarray
    fuel_torque_nm: np.ndarray
    fuel_kgph: np.ndarray
    fuel_density_kg_per_l: float
    # gearbox
    automatic: bool
    gear_ratio: np.ndarray
    gear_efficiency: np.ndarray
    gear_inertia_kgm2: np.ndarray
    gear_labels: tuple[str, ...]
    up_kph: np.ndarray  # upshift speed out of gear g (inf: none)
    down_kph: np.ndarray  # downshift speed out of gear g (-inf: none)
    launch_gear: int
    top_gear: int
    shift_duration_s: float
    torque_interruption: bool
    lockup_kph: np.ndarray  # converter locks above this speed in gear g (0: always, inf: never)
    tc_speed_ratio: np.ndarray
    tc_torque_ratio: np.ndarray
    tc_capacity_factor: np.ndarray  # [rpm/sqrt(N*m)]
    clutch_capacity_nm: float
    launch_engine_speed_rpm: float
    # effects (neutral values = effect off)
    grade_distance_m: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0]))
    grade_fraction: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0]))
    grade_lap_length_m: float = 0.0  # 0: the profile does not repeat
    start_distance_m: float = 0.0
    head_wind_kph: float = 0.0
    accessory_power_w: float = 0.0
    speed_limit_kph: float = math.inf
    speed_limit_band_kph: float = 2.0
    overrun_fuel_cutoff: bool = True
    fuel_cutoff_min_rpm: float = math.nan  # the cut-off acts above this engine speed (NaN: idle + governor band)
    fuel_cutoff_delay_s: float = 0.0  # ... after this long on overrun
    overrun_fuel_kgph: float = math.nan  # fuelled overrun (no cut-off) at this rate (NaN: the map's idle quantity)
    rr_warmup_amplitude: float = 0.0
    rr_warmup_distance_m: float = 1.0
    fuel_meter_lag_s: float = 0.0
    shift_load_gain_kph: float = 0.0  # load-dependent schedule: shift speeds + gain x pedal (0-1)
    shift_delay_s: float = 0.0  # a shift starts once its speed has been passed this long (the gearbox's hold)
    # the share of the engine's inertia released through a power upshift that reaches the output (1: the clutches
    # pass it and the engine gives that much less; 0: they take it as heat); the kinematic solver's
    shift_inertia_share: float = 1.0
    effects: tuple[str, ...] = ()

    @property
    def output_mass_kg(self) -> float:
        """Vehicle mass plus wheel-end rotating inertia as linear mass [kg], M_e of study §4.2."""
        return self.mass_kg + self.wheel_inertia_kgm2 / self.rolling_radius_m**2

    def overall_ratio(self, gear: int) -> float:
        return float(self.gear_ratio[gear - 1] * self.axle_ratio_total)

    def effective_mass_kg(self, gear: int) -> float:
        """Linear mass [kg] with engine and gearbox inertia reflected through gear ``gear`` (locked driveline)."""
        reflected = (self.engine_inertia_kgm2 + self.gear_inertia_kgm2[gear - 1]) * (
            self.overall_ratio(gear) / self.rolling_radius_m) ** 2
        return self.output_mass_kg + reflected

    def with_(self, **changes) -> SimParams:
        return replace(self, **changes)

    def fingerprint(self) -> bytes:
        """A digest of every field's value (arrays by dtype, shape and bytes; the rest by repr, which round-trips
        floats): two parameter sets with one fingerprint give the solvers identical inputs."""
        h = hashlib.blake2b(digest_size=20)
        for f in fields(self):
            h.update(f.name.encode())
            h.update(_value_key(getattr(self, f.name)))
        return h.digest()

    def same_but(self, other: SimParams, names: frozenset[str]) -> bool:
        """Whether every field outside ``names`` has the same value in ``other``, compared as
        :meth:`fingerprint` digests them."""
        for f in fields(self):
            if f.name in names:
                continue
            a, b = getattr(self, f.name), getattr(other, f.name)
            if a is not b and _value_key(a) != _value_key(b):
                return False
        return True


def _value_key(v) -> bytes:
    """A field's value as :meth:`SimParams.fingerprint` compares it: an array by dtype, shape and bytes, anything
    else by repr."""
    if isinstance(v, np.ndarray):
        return f"{v.dtype.str}{v.shape}".encode() + np.ascontiguousarray(v).tobytes()
    return repr(v).encode()


def idle_set_point_rpm(p: SimParams, standing_rpm: float, standing_torque_nm: float) -> float:
    """The idle governor's set speed [rpm] at which the model's engine stands at ``standing_rpm`` delivering the
    brake torque ``standing_torque_nm`` [N·m] (accessories included): the governor's proportional band
    (``IDLE_GOVERNOR_BAND_RPM``, the solvers' law) drops the speed by its fuelling's share of the band."""
    tfr = float(np.interp(standing_rpm, p.friction_speed_rpm, p.friction_torque_nm))
    span = float(np.interp(standing_rpm, p.wot_speed_rpm, p.wot_torque_nm)) + tfr
    share = min(max((standing_torque_nm + tfr) / span, 0.0), 1.0) if span > 0 else 0.0
    return float(standing_rpm + IDLE_GOVERNOR_BAND_RPM * share)


def _lockup_speeds(transmission: TransmissionConfig, n: int) -> np.ndarray:
    """Per-gear lock-up speed from the shift sequence (study §3.1 'Option 3'): a gear with a C and an L step locks
    at the converter's lock-up speed (study §5.2.2, ~5 km/h), one with only L is always locked, one with only C
    never; an AMT has no converter (inf, the clutch handles it)."""
    out = np.full(n, np.inf)
    tc = transmission.torque_converter
    if tc is None:
        return out
    if not transmission.sequence:
        out[:] = tc.lockup_speed_kph
        return out
    for g in range(1, n + 1):
        modes = {s.lockup for s in transmission.sequence if s.gear == g}
        if modes == {True}:
            out[g - 1] = 0.0
        elif modes == {True, False}:
            out[g - 1] = tc.lockup_speed_kph
        elif modes == {False}:
            out[g - 1] = np.inf
        else:  # a gear the sequence does not name: locked above the lock-up speed
            out[g - 1] = tc.lockup_speed_kph
    return out


def build_params(vehicle: VehicleConfig, engine: EngineConfig, transmission: TransmissionConfig,
                 schedule: ShiftSchedule, fuel_map: FuelMap, *, fuel_density_kg_per_l: float,
                 axle_ratio_overall: float | None = None) -> SimParams:
    """Parameters of the vehicle model; ``axle_ratio_overall`` replaces final drive x wheel end (study §7.3)."""
    n = transmission.n_gears
    up = np.full(n, np.inf)
    down = np.full(n, -np.inf)
    for (a, _b), kph in schedule.up_kph.items():
        up[a - 1] = kph
    for (a, _b), kph in schedule.down_kph.items():
        down[a - 1] = kph
    gears = schedule.gears
    axle = vehicle.axle_ratio_overall if axle_ratio_overall is None else axle_ratio_overall
    rho_ref = air_density_kg_m3(REFERENCE_TEMP_C, REFERENCE_BARO_KPA)
    # aerodynamic share of the road-load f2 at zero yaw: 1/2 rho A a0, per (km/h)^2 (study §4.2 D_a)
    f2_aero = 0.5 * rho_ref * vehicle.frontal_area_m2 * vehicle.aero_yaw_coefficients[0] / KPH_PER_MPS**2
    f2_aero = min(f2_aero, vehicle.road_load_f2_n_per_kph2)
    wot_speed = np.concatenate(([WOT_ZERO_SPEED_RPM], engine.wot_speed_rpm))
    wot_torque = np.concatenate(([0.0], engine.wot_torque_nm))
    tc = transmission.torque_converter
    clutch = transmission.clutch
    max_wot = float(np.max(engine.wot_torque_nm))
    return SimParams(
        mass_kg=vehicle.test_mass_kg, wheel_inertia_kgm2=vehicle.rotating_inertia_kgm2,
        rolling_radius_m=vehicle.rolling_radius_m,
        axle_ratio_total=vehicle.transfer_case_ratio * vehicle.rear_transfer_case_ratio * axle,
        axle_efficiency=vehicle.axle_efficiency, transfer_case_efficiency=vehicle.transfer_case_efficiency,
        road_load_f0_n=vehicle.road_load_f0_n, road_load_f1_n_per_kph=vehicle.road_load_f1_n_per_kph,
        road_load_f2_mech_n_per_kph2=vehicle.road_load_f2_n_per_kph2 - f2_aero,
        road_load_f2_aero_n_per_kph2=f2_aero,
        brake_capacity_n=BRAKE_CAPACITY_G * vehicle.test_mass_kg * G_MPS2,
        engine_inertia_kgm2=engine.inertia_kgm2, idle_speed_rpm=engine.idle_speed_rpm,
        max_speed_rpm=engine.max_speed_rpm, reference_torque_nm=engine.reference_torque_nm,
        wot_speed_rpm=wot_speed, wot_torque_nm=wot_torque,
        friction_speed_rpm=np.asarray(engine.friction_speed_rpm, float),
        friction_torque_nm=np.asarray(engine.friction_torque_nm, float),
        fuel_speed_rpm=np.asarray(fuel_map.speed_rpm, float), fuel_torque_nm=np.asarray(fuel_map.torque_nm, float),
        fuel_kgph=np.ascontiguousarray(fuel_map.fuel_kgph, dtype=float), fuel_density_kg_per_l=fuel_density_kg_per_l,
        automatic=transmission.kind == "automatic", gear_ratio=np.asarray(transmission.ratio, float),
        gear_efficiency=np.asarray(transmission.efficiency, float),
        gear_inertia_kgm2=np.asarray(transmission.inertia_kgm2, float), gear_labels=transmission.labels,
        up_kph=up, down_kph=down, launch_gear=gears[0], top_gear=gears[-1],
        shift_duration_s=transmission.shift_duration_s, torque_interruption=transmission.torque_interruption,
        lockup_kph=_lockup_speeds(transmission, n),
        tc_speed_ratio=np.asarray(tc.speed_ratio if tc else (0.0, 1.0), float),
        tc_torque_ratio=np.asarray(tc.torque_ratio if tc else (1.0, 1.0), float),
        tc_capacity_factor=np.asarray(tc.capacity_factor_rpm_per_sqrt_nm if tc else (1.0, 1.0), float),
        # an automatic's shift clutches are sized like the AMT clutch: 1.5x the peak engine torque (assumed)
        clutch_capacity_nm=clutch.capacity_nm if clutch else 1.5 * max_wot,
        launch_engine_speed_rpm=clutch.launch_engine_speed_rpm if clutch else engine.idle_speed_rpm,
    )
