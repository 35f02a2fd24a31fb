"""The analytical check of study §6.1: each run's coast-down simulated with the fitted road load, timed over
a speed window every compared run covers (90→20 km/h by default), the same way for data and simulation.

Two simulations per run:
- ``analytical_s``: the fitted equation of motion at the run's own conditions — the day's K_m and air density,
  the relative wind the run met (its along- and cross-track components reconstructed from the calibrated
  anemometer, V_r cos Y − V and V_r sin Y, replayed in time) and the grade; RK4 at the data's 10 Hz;
- ``analytical_std_s``: the simulator's neutral coast-down (``fmtvproc.sim.coastdown_trace``) with the still-air
  standard road load, the study's "ideal environmental conditions".
"""

from __future__ import annotations

import math

import numba
import numpy as np

from fmtvproc.coastdown.fit import DayConditions, Fit, VehicleMass
from fmtvproc.coastdown.run import PreparedRun
from fmtvproc.constants import G_MPS2, KPH_PER_MPS


def window_time_s(time_s, speed_kph, hi_kph: float, lo_kph: float) -> float:
    """Time [s] from the first fall through ``hi_kph`` to the first fall through ``lo_kph`` after it (linear
    interpolation between samples); NaN when the trace does not cover the window."""
    t = np.asarray(time_s, float)
    v = np.asarray(speed_kph, float)
    ok = np.isfinite(v) & np.isfinite(t)
    t, v = t[ok], v[ok]

    def crossing(level, start):
        idx = np.flatnonzero((v[start:-1] >= level) & (v[start + 1:] < level))
        if idx.size == 0:
            return None, None
        i = start + int(idx[0])
        frac = (v[i] - level) / (v[i] - v[i + 1])
        return t[i] + frac * (t[i + 1] - t[i]), i
    if v.size < 2 or v[0] < hi_kph:
        return float("nan")
    t_hi, i = crossing(hi_kph, 0)
    if t_hi is None:
        return float("nan")
    t_lo, _ = crossing(lo_kph, i)
    return float("nan") if t_lo is None else float(t_lo - t_hi)


def covered_window(run: PreparedRun) -> tuple[float, float]:
    """Highest and lowest speed [km/h] of the run's raw trace."""
    v = run.speed_raw_kph[np.isfinite(run.speed_raw_kph)]
    return (float(v.max()), float(v.min())) if v.size else (float("nan"), float("nan"))


def drag_n(fit: Fit, cond: DayConditions, vehicle: VehicleMass, rho_kg_m3: float, v_mps, vr_mps, yaw_deg,
           grade_pct) -> tuple:
    """Mechanical, aerodynamic and gravitational drag [N] of the fitted equation of motion at test conditions."""
    p = fit.params
    mech = (p["A"] + p["B"] * v_mps + p.get("C", 0.0) * v_mps**2) / cond.k_m + p.get("f2_test", 0.0) * v_mps**2
    cd = sum(p.get(f"a{k}", 0.0) * np.asarray(yaw_deg, float) ** k for k in range(5))
    aero = 0.5 * rho_kg_m3 * vehicle.frontal_area_m2 * np.asarray(vr_mps, float) ** 2 * cd
    grav = vehicle.mass_kg * G_MPS2 * np.asarray(grade_pct, float) / 100.0
    return mech, aero, grav


def simulate_run(run: PreparedRun, fit: Fit, cond: DayConditions, vehicle: VehicleMass,
                 rho_kg_m3: float) -> tuple[np.ndarray, np.ndarray]:
    """Time [s] and speed [km/h] of the run re-simulated at its own conditions (module docstring)."""
    t = run.time_s
    ok = np.isfinite(run.speed_kph) & np.isfinite(run.rel_wind_kph) & np.isfinite(run.yaw_deg)
    tw = t[ok]  # the wind and grade as met, on the filtered samples (held at the ends)
    v_meas = run.speed_kph[ok] / KPH_PER_MPS
    vr = run.rel_wind_kph[ok] / KPH_PER_MPS
    yaw = np.radians(run.yaw_deg[ok])
    along = vr * np.cos(yaw) - v_meas  # head-wind component met by the truck [m/s]
    cross = vr * np.sin(yaw)
    dist_meas = np.concatenate(([0.0], np.cumsum(0.5 * (v_meas[1:] + v_meas[:-1]) * np.diff(tw))))
    grade = run.grade_pct[ok]
    raw = np.isfinite(run.speed_raw_kph) & np.isfinite(t)
    tt = t[raw]  # the simulation starts from the release, the raw trace's first sample, like the data

    p = fit.params
    coeffs = np.array([p.get(f"a{k}", 0.0) for k in range(5)])
    out = _rk4_coast(tt, tw, along, cross, dist_meas, grade, float(run.speed_raw_kph[raw][0]) / KPH_PER_MPS,
                     p["A"], p["B"], p.get("C", 0.0), p.get("f2_test", 0.0), coeffs, cond.k_m, rho_kg_m3,
                     vehicle.frontal_area_m2, vehicle.mass_kg, vehicle.effective_mass_kg)
    return tt, out * KPH_PER_MPS


@numba.njit(cache=True)
def _accel(time, v, x, tw, along, cross, dist, grade, a, b, c, f2_test, coeffs, k_m, rho, area, m, m_e):
    """dV/dt [m/s²] of the fitted equation of motion at test conditions (the loop body of ``simulate_run``)."""
    u = v + np.interp(time, tw, along)
    cr = np.interp(time, tw, cross)
    vr2 = u * u + cr * cr
    yaw = math.degrees(math.atan2(cr, u))
    cd = coeffs[0] + yaw * (coeffs[1] + yaw * (coeffs[2] + yaw * (coeffs[3] + yaw * coeffs[4])))
    mech = (a + b * v + c * v * v) / k_m + f2_test * v * v
    drag = mech + 0.5 * rho * area * vr2 * cd + m * G_MPS2 * np.interp(x, dist, grade) / 100.0
    return -drag / m_e


@numba.njit(cache=True)
def _rk4_coast(tt, tw, along, cross, dist, grade, v0, a, b, c, f2_test, coeffs, k_m, rho, area, m, m_e):
    """Speed [m/s] at the times ``tt`` of a coast from ``v0`` (classical RK4 on speed and distance)."""
    out = np.empty(tt.size)
    v, x = v0, 0.0
    out[0] = v
    args = (tw, along, cross, dist, grade, a, b, c, f2_test, coeffs, k_m, rho, area, m, m_e)
    for i in range(tt.size - 1):
        h = tt[i + 1] - tt[i]
        t0 = tt[i]
        k1 = _accel(t0, v, x, *args)
        k2 = _accel(t0 + h / 2, v + h / 2 * k1, x + h / 2 * v, *args)
        k3 = _accel(t0 + h / 2, v + h / 2 * k2, x + h / 2 * (v + h / 2 * k1), *args)
        k4 = _accel(t0 + h, v + h * k3, x + h * (v + h / 2 * k2), *args)
        x += h * (v + h / 6 * (k1 + k2 + k3))
        v = max(v + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), 0.0)
        out[i + 1] = v
    return out


def simulate_still_air(f0_n: float, f1_n_per_kph: float, f2_n_per_kph2: float, effective_mass_kg: float,
                       start_kph: float, duration_s: float, dt_s: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Time [s] and speed [km/h] of a level still-air coast at standard conditions, M_e dV/dt = −(f0 + f1 V + f2 V²)
    (V in km/h inside the road-load polynomial only): the same RK4 with no wind, no grade, K_m = 1 and the
    road load written in SI (f1 · 3.6, f2 · 3.6²) on the mechanical terms."""
    n = int(duration_s / dt_s) + 1
    tt = np.arange(n) * dt_s
    zero = np.zeros(2)
    times = np.array([0.0, max(duration_s, dt_s)])
    out = _rk4_coast(tt, times, zero, zero, times, zero, start_kph / KPH_PER_MPS, f0_n, f1_n_per_kph * KPH_PER_MPS,
                     f2_n_per_kph2 * KPH_PER_MPS**2, 0.0, np.zeros(5), 1.0, 0.0, 0.0, 0.0, effective_mass_kg)
    return tt, out * KPH_PER_MPS
