"""The truth coast-down: neutral, engine declutched, in gusting wind on the track's grade (study §4.2, §4.5).

M_e dv/dt = -(D_m + D_a + D_g) with the truth's own laws: D_m = (A + B V + C V²) / K_m(T) (mechanical drag at
the day's temperature, so that the J2263 correction K_m = 1 + 0.0081 (T - 20) restores it), D_a = 1/2 rho(T, p)
A Cd(Y) V_r² with Cd(Y) = cd0 (1 + g sin²Y), D_g = M g dh/ds. Integrated with classical RK4 at 0.05 s, sampled
at 10 Hz.
"""

from __future__ import annotations

from bisect import bisect_right

import numpy as np

from fmtvproc.config.track import Track
from fmtvproc.constants import G_MPS2, KPH_PER_MPS, REFERENCE_TEMP_C
from fmtvproc.synth.truth import Day, Truth, air_density, cd_of_yaw

DT_S = 0.05
OUT_EVERY = 2  # 10 Hz


def mechanical_factor(temp_c: float) -> float:
    """SAE J2263 K_m = 1 + 0.0081 (T - 20) as the study writes it (§4.5)."""
    return 1.0 + 0.0081 * (temp_c - REFERENCE_TEMP_C)


class _Lap:
    """The track's heading [deg] and grade [%] at one lap distance [m], and the wind seen at one step: the same
    operations as ``Track.heading_deg``, ``Track.grade_pct`` and ``environment.relative_wind`` on one sample, in
    the same order (so the same bits), without their per-call arrays. The coast's integrator calls them four
    times a step; ``tests/test_synth.py`` checks them against the array functions."""

    def __init__(self, track: Track) -> None:
        p = track.point_distance_m
        self.length_m, self.curve_m = track.lap_length_m, track.curve_length_m
        self.b_m, self.c_m, self.d_m = p["B"], p["C"], p["D"]
        self.turn = -1.0 if track.lap_direction == "counterclockwise" else 1.0
        distance, elevation = track.profile()
        self.vertices_m = [float(d) for d in distance]
        self.grade_pct_of = [float(g) for g in 100.0 * (np.diff(elevation) / np.diff(distance))]

    def heading_deg(self, lap_m):
        s = np.mod(lap_m, self.length_m)
        if self.b_m <= s < self.c_m:
            h = self.turn * 180.0 * (s - self.b_m) / self.curve_m
        elif self.c_m <= s < self.d_m:
            h = self.turn * 180.0
        elif s >= self.d_m:
            h = self.turn * (180.0 + 180.0 * (s - self.d_m) / self.curve_m)
        else:
            h = 0.0
        return np.mod(h, 360.0)

    def grade_pct(self, lap_m) -> float:
        s = np.mod(lap_m, self.length_m)
        segment = min(max(bisect_right(self.vertices_m, s) - 1, 0), len(self.grade_pct_of) - 1)
        return self.grade_pct_of[segment]

    @staticmethod
    def relative_wind(speed_kph, heading_deg, air_east_mps, air_north_mps):
        v = speed_kph / KPH_PER_MPS
        hv = np.radians(heading_deg)
        rel_e, rel_n = air_east_mps - v * np.sin(hv), air_north_mps - v * np.cos(hv)
        speed = np.hypot(rel_e, rel_n) * KPH_PER_MPS
        from_dir = np.degrees(np.arctan2(-rel_e, -rel_n))
        yaw = np.mod(from_dir - np.degrees(hv) + 180.0, 360.0) - 180.0
        return speed, (180.0 if yaw == -180.0 else yaw)


def coast(truth: Truth, day: Day, track: Track, *, start_lap_m: float, start_kph: float, stop_kph: float,
          wind_mps, wind_from_deg) -> dict[str, np.ndarray]:
    """Coast from ``start_kph`` until ``stop_kph``; wind arrays are sampled at DT_S and long enough."""
    m = truth.test_mass_kg
    m_e = m + truth.wheel_inertia_kgm2 / 0.574**2
    rho = air_density(day.air_temp_c, day.baro_kpa)
    k_m = mechanical_factor(day.air_temp_c)

    lap = _Lap(track)
    # the air's velocity (blowing towards from + 180) in (east, north) of the track frame, at every wind sample
    wind = np.asarray(wind_mps, float)
    air_east, air_north = -wind * np.sin(np.radians(wind_from_deg)), -wind * np.cos(np.radians(wind_from_deg))

    def accel(v, x, i):
        vk = v * KPH_PER_MPS
        vr, yaw = lap.relative_wind(vk, lap.heading_deg(start_lap_m + x), air_east[i], air_north[i])
        d_m = (truth.mech_a_n + truth.mech_b_n_per_kph * vk + truth.mech_c_n_per_kph2 * vk * vk) / k_m
        d_a = 0.5 * rho * truth.frontal_area_m2 * cd_of_yaw(truth, yaw) * (vr / KPH_PER_MPS) ** 2
        d_g = m * G_MPS2 * lap.grade_pct(start_lap_m + x) / 100.0
        return -(d_m + d_a + d_g) / m_e, float(vr), float(yaw)

    v, x = start_kph / KPH_PER_MPS, 0.0
    out = {"t": [], "v": [], "x": [], "vr": [], "yaw": []}
    i = 0
    while True:
        a1, vr, yaw = accel(v, x, i)
        if i % OUT_EVERY == 0:
            for key, val in (("t", i * DT_S), ("v", v * KPH_PER_MPS), ("x", x), ("vr", vr), ("yaw", yaw)):
                out[key].append(val)
        if v * KPH_PER_MPS <= stop_kph or i + 2 >= len(wind_mps):
            break
        a2, _, _ = accel(v + 0.5 * DT_S * a1, x + 0.5 * DT_S * v, i)
        a3, _, _ = accel(v + 0.5 * DT_S * a2, x + 0.5 * DT_S * (v + 0.5 * DT_S * a1), i)
        a4, _, _ = accel(v + DT_S * a3, x + DT_S * (v + 0.5 * DT_S * a2), i + 1)
        x += DT_S * (v + DT_S / 6.0 * (a1 + a2 + a3))
        v += DT_S / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
        i += 1
    return {k: np.asarray(val) for k, val in out.items()}
