"""The truth coast-down: neutral, engine declutched, in gusting wind on the track's grade (study §4.2, §4.5).

M_e dv/dt = -(D_m + D_a + D_g) with the truth's own laws: D_m = (A + B V + C V²) / K_m(T) (mechanical drag at
the day's temperature, so that the J2263 correction K_m = 1 + 0.0081 (T - 20) restores it), D_a = 1/2 rho(T, p)
A Cd(Y) V_r² with Cd(Y) = cd0 (1 + g sin²Y), D_g = M g dh/ds. Integrated with classical RK4 at 0.05 s, sampled
at 10 Hz.
"""

from __future__ import annotations

import numpy as np

from fmtvproc.config.track import Track
from fmtvproc.constants import G_MPS2, KPH_PER_MPS, REFERENCE_TEMP_C
from fmtvproc.synth.environment import relative_wind
from fmtvproc.synth.truth import Day, Truth, air_density, cd_of_yaw

DT_S = 0.05
OUT_EVERY = 2  # 10 Hz


def mechanical_factor(temp_c: float) -> float:
    """SAE J2263 K_m = 1 + 0.0081 (T - 20) as the study writes it (§4.5)."""
    return 1.0 + 0.0081 * (temp_c - REFERENCE_TEMP_C)


def coast(truth: Truth, day: Day, track: Track, *, start_lap_m: float, start_kph: float, stop_kph: float,
          wind_mps, wind_from_deg) -> dict[str, np.ndarray]:
    """Coast from ``start_kph`` until ``stop_kph``; wind arrays are sampled at DT_S and long enough."""
    m = truth.test_mass_kg
    m_e = m + truth.wheel_inertia_kgm2 / 0.574**2
    rho = air_density(day.air_temp_c, day.baro_kpa)
    k_m = mechanical_factor(day.air_temp_c)

    def accel(v, x, i):
        vk = v * KPH_PER_MPS
        h = track.heading_deg(start_lap_m + x)
        vr, yaw = relative_wind(vk, h, wind_mps[i], wind_from_deg[i])
        d_m = (truth.mech_a_n + truth.mech_b_n_per_kph * vk + truth.mech_c_n_per_kph2 * vk * vk) / k_m
        d_a = 0.5 * rho * truth.frontal_area_m2 * cd_of_yaw(truth, yaw) * (vr / KPH_PER_MPS) ** 2
        d_g = m * G_MPS2 * float(track.grade_pct(start_lap_m + x)) / 100.0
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
