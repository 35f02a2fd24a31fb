"""Run the vehicle model over a drive cycle and return a trace on the docs/contract.md §4 schema (study §5, §6.3-6.4).

``simulate_cycle`` packs the parameter set for the compiled solver (``fmtvproc.sim.kernel``), runs it at the
internal time step, and returns a 10 Hz table with the decoded tables' channel names plus model-only channels
(``fuel_cum_g``, ``wheel_force_n``, ``brake_force_n``, ``target_speed_kph``, ``power_limited``, ``energy_*_j``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from fmtvproc.config.cycle import DriveCycle
from fmtvproc.constants import G_MPS2, KPH_PER_MPH
from fmtvproc.lag import first_order_lag
from fmtvproc.sim import kernel as K
from fmtvproc.sim.params import (
    IDLE_GOVERNOR_BAND_RPM,
    LOCKUP_DURATION_S,
    LOCKUP_HYSTERESIS_KPH,
    OUTPUT_PERIOD_S,
    Driver,
    SimParams,
)

#: [km/h] EPA driver tolerance: ±2 mph within ±1 s of the schedule (40 CFR 86.115-78)
EPA_SPEED_TOLERANCE_KPH = 2.0 * KPH_PER_MPH
EPA_TIME_TOLERANCE_S = 1.0


def pack_scalars(p: SimParams, driver: Driver, dt_s: float, *, neutral: bool = False,
                 initial_speed_kph: float = 0.0) -> np.ndarray:
    s = np.full(K.N_SCALARS, np.nan)  # a slot left unset stays NaN (tests/test_simulator.py checks none is)
    s[K.S_MASS], s[K.S_JWHEEL], s[K.S_RADIUS] = p.mass_kg, p.wheel_inertia_kgm2, p.rolling_radius_m
    s[K.S_AXLE], s[K.S_ETA_AXLE] = p.axle_ratio_total, p.axle_efficiency * p.transfer_case_efficiency
    s[K.S_F0], s[K.S_F1] = p.road_load_f0_n, p.road_load_f1_n_per_kph
    s[K.S_F2M], s[K.S_F2A] = p.road_load_f2_mech_n_per_kph2, p.road_load_f2_aero_n_per_kph2
    s[K.S_BRAKE] = p.brake_capacity_n
    s[K.S_JENG], s[K.S_IDLE], s[K.S_MAXRPM], s[K.S_TREF] = (p.engine_inertia_kgm2, p.idle_speed_rpm,
                                                           p.max_speed_rpm, p.reference_torque_nm)
    s[K.S_AUTO], s[K.S_LAUNCH], s[K.S_TOP] = float(p.automatic), p.launch_gear, p.top_gear
    s[K.S_SHIFT_S], s[K.S_INTERRUPT] = p.shift_duration_s, float(p.torque_interruption)
    s[K.S_SHIFT_DELAY_S], s[K.S_SHIFT_INERTIA] = p.shift_delay_s, p.shift_inertia_share
    s[K.S_CLUTCH_CAP], s[K.S_LAUNCH_RPM] = p.clutch_capacity_nm, p.launch_engine_speed_rpm
    s[K.S_LAP], s[K.S_START], s[K.S_WIND] = p.grade_lap_length_m, p.start_distance_m, p.head_wind_kph
    s[K.S_ACC_W], s[K.S_LIMIT], s[K.S_LIMIT_BAND] = p.accessory_power_w, min(p.speed_limit_kph, 1e9), \
        p.speed_limit_band_kph
    s[K.S_CUTOFF], s[K.S_RRA], s[K.S_RRD] = float(p.overrun_fuel_cutoff), p.rr_warmup_amplitude, p.rr_warmup_distance_m
    s[K.S_KP], s[K.S_KI], s[K.S_KD], s[K.S_LOOKAHEAD_S] = driver.kp, driver.ki, driver.kd, driver.lookahead_s
    s[K.S_DT], s[K.S_NEUTRAL], s[K.S_V0_KPH] = dt_s, float(neutral), initial_speed_kph
    s[K.S_LOCKUP_S], s[K.S_LOCKUP_HYST], s[K.S_GOV_BAND] = LOCKUP_DURATION_S, LOCKUP_HYSTERESIS_KPH, \
        IDLE_GOVERNOR_BAND_RPM
    s[K.S_G] = G_MPS2
    s[K.S_SHIFT_LOAD] = p.shift_load_gain_kph
    s[K.S_CUTOFF_RPM] = p.fuel_cutoff_min_rpm if math.isfinite(p.fuel_cutoff_min_rpm) else \
        p.idle_speed_rpm + IDLE_GOVERNOR_BAND_RPM
    s[K.S_CUTOFF_DELAY_S] = p.fuel_cutoff_delay_s
    s[K.S_OVERRUN_KGPH] = p.overrun_fuel_kgph if math.isfinite(p.overrun_fuel_kgph) else -1.0
    return s


def kernel_args(p: SimParams, scalars: np.ndarray, target_kph: np.ndarray, stride: int) -> tuple:
    f = np.ascontiguousarray
    return (scalars, f(p.wot_speed_rpm), f(p.wot_torque_nm), f(p.friction_speed_rpm), f(p.friction_torque_nm),
            f(p.fuel_speed_rpm), f(p.fuel_torque_nm), f(p.fuel_kgph), f(p.gear_ratio), f(p.gear_efficiency),
            f(p.gear_inertia_kgm2), f(p.up_kph), f(p.down_kph), f(np.minimum(p.lockup_kph, 1e9)),
            f(p.tc_speed_ratio), f(p.tc_torque_ratio), f(p.tc_capacity_factor), f(p.grade_distance_m),
            f(p.grade_fraction), f(target_kph), target_kph.size, stride)


def _stride(dt_s: float) -> int:
    stride = round(OUTPUT_PERIOD_S / dt_s)
    if stride < 1 or abs(stride * dt_s - OUTPUT_PERIOD_S) > 1e-9:
        raise ValueError(f"time step {dt_s} s does not divide the {OUTPUT_PERIOD_S} s output period")
    return stride


def state_rows(cycle: DriveCycle, dt_s: float) -> int:
    """The solver's step count over ``cycle`` at ``dt_s``: the points of :func:`target_trace`, the rows of a
    kinematic run's per-step state."""
    return int(round(cycle.duration_s / dt_s)) + 1


def target_trace(cycle: DriveCycle, dt_s: float) -> np.ndarray:
    """The cycle's speed [km/h] at every internal step, linear between its points."""
    return np.interp(np.arange(state_rows(cycle, dt_s)) * dt_s, cycle.time_s, cycle.speed_kph)


def trace_columns(p: SimParams, raw: np.ndarray) -> dict[str, np.ndarray]:
    """The solver output as docs/contract.md §4 channels (canonical names and units) plus model channels, one array
    each: what a caller running the solver thousands of times reads (the gap) without building a table."""
    torque = raw[:, K.C_TORQUE]
    friction = raw[:, K.C_FRICTION]
    fuel = _fuel_columns(p, raw[:, K.C_FUEL], raw[:, K.C_FUELCUM])
    return {
        "time_s": np.round(raw[:, K.C_TIME], 6),
        "vehicle_speed_kph": raw[:, K.C_SPEED],
        "target_speed_kph": raw[:, K.C_TARGET],
        "engine_speed_rpm": raw[:, K.C_RPM],
        "engine_torque_nm": torque,
        # SPN 513 is indicated torque: brake + friction, in % of the reference torque (docs/contract.md §3)
        "engine_torque_pct": 100.0 * (torque + friction) / p.reference_torque_nm,
        "friction_torque_pct": 100.0 * friction / p.reference_torque_nm,
        "accel_pedal_pct": raw[:, K.C_PEDAL],
        "fuel_rate_lph": fuel["fuel_rate_lph"],
        "fuel_flow_kgph": fuel["fuel_flow_kgph"],
        "gear_selected": raw[:, K.C_GEAR].astype(np.int64),
        "gear_current": raw[:, K.C_GEAR].astype(np.int64),
        "tc_lockup": raw[:, K.C_LOCKUP].astype(np.int64),
        "grade_pct": raw[:, K.C_GRADE],
        "distance_m": raw[:, K.C_DIST],
        "fuel_cum_g": fuel["fuel_cum_g"],
        "wheel_force_n": raw[:, K.C_FWHEEL],
        "brake_force_n": raw[:, K.C_BRAKE],
        "at_full_load": raw[:, K.C_LIMITED].astype(np.int64),
        "shifting": raw[:, K.C_SHIFTING].astype(np.int64),
        "coupling_mode": raw[:, K.C_MODE].astype(np.int64),
    }


def _fuel_columns(p: SimParams, fuel_kgph: np.ndarray, fuel_cum_g: np.ndarray) -> dict[str, np.ndarray]:
    """The channels made of the solver's fuel rate [kg/h] and cumulative fuel [g]."""
    return {"fuel_rate_lph": fuel_kgph / p.fuel_density_kg_per_l,
            "fuel_flow_kgph": first_order_lag(fuel_kgph, OUTPUT_PERIOD_S, p.fuel_meter_lag_s),
            "fuel_cum_g": fuel_cum_g}


def trace_table(p: SimParams, raw: np.ndarray) -> pd.DataFrame:
    """The solver output as a docs/contract.md §4 table (:func:`trace_columns`)."""
    return pd.DataFrame(trace_columns(p, raw))


ENERGY_CHANNELS = {
    "engine": K.C_E_ENGINE, "accessory": K.C_E_ACC, "road_load": K.C_E_ROAD, "grade": K.C_E_GRADE,
    "brake": K.C_E_BRAKE, "gearbox_loss": K.C_E_GEARBOX, "axle_loss": K.C_E_AXLE, "converter_loss": K.C_E_CONV,
    "clutch_loss": K.C_E_CLUTCH, "sync_loss": K.C_E_SYNC, "kinetic_vehicle": K.C_KE_VEH,
    "kinetic_engine": K.C_KE_ENG,
}


@dataclass(frozen=True, eq=False)
class SimResult:
    """A simulated trace (docs/contract.md §4 names) and its energy book: cumulative work of the engine and of every
    loss, and the kinetic energies, in J at each output sample (columns named as ``ENERGY_CHANNELS``)."""

    table: pd.DataFrame
    energy_j: pd.DataFrame

    def energy_balance(self) -> dict:
        """End-of-run energy book [J]: engine work against the sum of losses and stored energy changes."""
        first, last = self.energy_j.iloc[0], self.energy_j.iloc[-1]
        book = {k: float(last[k]) for k in ENERGY_CHANNELS if not k.startswith("kinetic")}
        book["kinetic_change"] = float(last["kinetic_vehicle"] - first["kinetic_vehicle"]
                                       + last["kinetic_engine"] - first["kinetic_engine"])
        out = sum(v for k, v in book.items() if k != "engine")
        book["residual"] = book["engine"] - out
        return book


def _result(p: SimParams, raw: np.ndarray) -> SimResult:
    energy = pd.DataFrame({name: raw[:, col] for name, col in ENERGY_CHANNELS.items()})
    return SimResult(table=trace_table(p, raw), energy_j=energy)


def simulate_cycle(p: SimParams, cycle: DriveCycle, *, driver: Driver = Driver(), dt_s: float = 0.05,
                   method: str = "dynamic") -> SimResult:
    """Simulate ``cycle``; ``method`` is "dynamic" (driver PID, study §5) or "kinematic" (trace imposed).

    The truck starts at the cycle's first speed, in the schedule's launch gear (it upshifts from there)."""
    return _result(p, _run(p, cycle, driver, dt_s, method))


def simulate_columns(p: SimParams, cycle: DriveCycle, *, driver: Driver = Driver(), dt_s: float = 0.05,
                     method: str = "dynamic") -> dict[str, np.ndarray]:
    """:func:`simulate_cycle`'s trace as arrays (:func:`trace_columns`), without its tables or energy book."""
    return trace_columns(p, _run(p, cycle, driver, dt_s, method))


def _run(p: SimParams, cycle: DriveCycle, driver: Driver, dt_s: float, method: str,
         state: np.ndarray | None = None) -> np.ndarray:
    """The kernel's output rows; a kinematic run fills ``state`` (one row per step, :func:`state_rows`) with its
    per-step engine state when given."""
    target = target_trace(cycle, dt_s)
    stride = _stride(dt_s)
    scalars = pack_scalars(p, driver, dt_s, initial_speed_kph=float(cycle.speed_kph[0]))
    if method == "dynamic":
        return K.run_dynamic(*kernel_args(p, scalars, target, stride))
    if method == "kinematic":
        return K.run_kinematic(*kernel_args(p, scalars, target, stride),
                               np.empty((0, K.N_STATE)) if state is None else state)
    raise ValueError(f"unknown method {method!r}")


#: the parameters that a kinematic run's fuel alone depends on: its trace is imposed and the fuel does not act back,
#: so its speeds, torques, shifts and energy book are the same for any value of these
KINEMATIC_FUEL_ONLY = frozenset({"overrun_fuel_cutoff", "fuel_cutoff_min_rpm", "fuel_cutoff_delay_s",
                                 "overrun_fuel_kgph"})


@dataclass(frozen=True, eq=False)
class KinematicRun:
    """A kinematic run kept with its per-step engine state, so that a parameter set that differs from its own
    only in ``KINEMATIC_FUEL_ONLY`` is fuelled again (:func:`refuelled_columns`) instead of solved again."""

    params: SimParams
    driver: Driver
    dt_s: float
    state: np.ndarray
    columns: dict

    def same_solve(self, p: SimParams) -> bool:
        """Whether ``p`` gives this run's solve: every field but the fuel-only ones (and the effects' labels, which
        the solvers never read) the same as this run's."""
        return p.same_but(self.params, KINEMATIC_FUEL_ONLY | {"effects"})


def kinematic_run(p: SimParams, cycle: DriveCycle, *, driver: Driver = Driver(), dt_s: float = 0.05) -> KinematicRun:
    """:func:`simulate_columns`'s kinematic run, its per-step state kept."""
    state = np.empty((state_rows(cycle, dt_s), K.N_STATE))
    raw = _run(p, cycle, driver, dt_s, "kinematic", state)
    raw.flags.writeable = False  # the columns' views of it are read-only too, as the refuelled copies share them
    state.flags.writeable = False
    return KinematicRun(p, driver, dt_s, state, trace_columns(p, raw))


def refuelled_columns(run: KinematicRun, p: SimParams, driver: Driver, dt_s: float) -> dict[str, np.ndarray] | None:
    """The kinematic run of ``p`` over ``run``'s cycle, bit for bit what :func:`simulate_columns` gives, when ``p``
    differs from ``run.params`` only in ``KINEMATIC_FUEL_ONLY`` (and driver and step are ``run``'s): only its fuel is
    computed again. None otherwise."""
    if driver != run.driver or dt_s != run.dt_s or not run.same_solve(p):
        return None
    n_out = run.columns["time_s"].size
    fuel_kgph, fuel_cum_g = np.empty(n_out), np.empty(n_out)
    K.kinematic_fuel(pack_scalars(p, driver, dt_s), np.ascontiguousarray(p.fuel_speed_rpm),
                     np.ascontiguousarray(p.fuel_torque_nm), np.ascontiguousarray(p.fuel_kgph), run.state, fuel_kgph,
                     fuel_cum_g, _stride(dt_s))
    return {**run.columns, **_fuel_columns(p, fuel_kgph, fuel_cum_g)}


def coastdown_trace(p: SimParams, *, start_kph: float, duration_s: float, dt_s: float = 0.05) -> SimResult:
    """Coast in neutral from ``start_kph`` (engine declutched: the vehicle's own mass and wheel inertia only)."""
    n = int(round(duration_s / dt_s)) + 1
    stride = _stride(dt_s)
    scalars = pack_scalars(p, Driver(), dt_s, neutral=True, initial_speed_kph=start_kph)
    raw = K.run_dynamic(*kernel_args(p, scalars, np.zeros(n), stride))
    return _result(p, raw)
