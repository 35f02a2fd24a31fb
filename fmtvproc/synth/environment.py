"""Wind, track heading and the wind sensor of the emulator (study §4.3, §4.5; docs/contract.md §2 LapDAQ channels)."""

from __future__ import annotations

import math

import numpy as np

from fmtvproc.constants import KPH_PER_MPH, KPH_PER_MPS
from fmtvproc.synth.truth import Day, Truth

#: anemometer constant and threshold (study §4.3: 1.25 mph per Hz, threshold 1.2 mph)
MPH_PER_HZ = 1.25
THRESHOLD_MPH = 1.2
#: wind vane: 0-5 V over 0-355 deg, dead band of the remaining 5 deg (study §4.3, docs/contract.md §2)
VANE_SPAN_DEG = 355.0
VANE_FULL_V = 5.0


def wind_series(day: Day, n: int, dt_s: float, rng) -> tuple[np.ndarray, np.ndarray]:
    """Wind speed [m/s] and from-direction [deg] at n samples: the day's mean plus Ornstein-Uhlenbeck gusts."""
    a = math.exp(-dt_s / day.gust_time_s)
    b = math.sqrt(1.0 - a * a)
    gust = np.empty(n)
    wander = np.empty(n)
    g = w = 0.0
    noise = rng.normal(size=(n, 2))
    for i in range(n):
        g = a * g + b * day.gust_sd_mps * noise[i, 0]
        w = a * w + b * day.dir_sd_deg * noise[i, 1]
        gust[i], wander[i] = g, w
    return np.maximum(day.wind_speed_mps + gust, 0.0), np.mod(day.wind_from_deg + wander, 360.0)


def relative_wind(speed_kph, heading, wind_mps, wind_from_deg) -> tuple[np.ndarray, np.ndarray]:
    """Free-stream relative wind speed [km/h] and yaw [deg, (-180, 180]] seen by the moving vehicle.

    Yaw 0 is wind from straight ahead, positive clockwise seen from above (docs/contract.md §2)."""
    v = np.asarray(speed_kph, float) / KPH_PER_MPS
    hv = np.radians(heading)
    # air velocity (blowing towards from+180) minus vehicle velocity, in (east, north) of the track frame
    air = -np.asarray(wind_mps) * np.stack([np.sin(np.radians(wind_from_deg)), np.cos(np.radians(wind_from_deg))])
    veh = v * np.stack([np.sin(hv), np.cos(hv)])
    rel = air - veh
    speed = np.hypot(rel[0], rel[1]) * KPH_PER_MPS
    from_dir = np.degrees(np.arctan2(-rel[0], -rel[1]))
    yaw = np.mod(from_dir - np.degrees(hv) + 180.0, 360.0) - 180.0
    yaw = np.where(yaw == -180.0, 180.0, yaw)
    return speed, yaw


def wind_sensor(truth: Truth, rel_speed_kph, yaw_deg, rng) -> tuple[np.ndarray, np.ndarray]:
    """LapDAQ WindSpeed [Hz] and WindVane [V] from the free-stream relative wind, through the flow-field
    distortion at the mounting point (speed and angle factors), the sensor accuracy (1 mph / ±3 %, ±3 deg),
    the anemometer threshold and the vane's aft dead band."""
    mph = np.asarray(rel_speed_kph) * truth.anemometer_speed_factor / KPH_PER_MPH
    mph = mph * (1.0 + rng.normal(0, 0.01, mph.size)) + rng.normal(0, 0.3, mph.size)
    hz = np.where(mph >= THRESHOLD_MPH, mph / MPH_PER_HZ, 0.0)
    indicated_yaw = truth.anemometer_angle_factor * np.asarray(yaw_deg) + truth.anemometer_angle_offset_deg
    indicated_yaw = indicated_yaw + rng.normal(0, 1.0, indicated_yaw.size)
    vane = np.mod(indicated_yaw + truth.vane_offset_deg, 360.0)
    volts = np.where(vane <= VANE_SPAN_DEG, vane / VANE_SPAN_DEG * VANE_FULL_V, VANE_FULL_V)  # dead band: stuck
    return np.round(hz, 3), np.round(volts, 4)
