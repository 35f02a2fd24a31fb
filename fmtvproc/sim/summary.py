"""Result figures of a simulated trace: fuel, distance, fuel economy, and how well the driver followed the trace."""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.ndimage import maximum_filter1d, minimum_filter1d

from fmtvproc.config.fuel import Fuel
from fmtvproc.sim.simulate import EPA_SPEED_TOLERANCE_KPH, EPA_TIME_TOLERANCE_S, OUTPUT_PERIOD_S

#: [s] after full pedal the truck may still trail the trace while it recovers: such samples count as
#: power-limited too (assumed: a few seconds of the FTP-72's steepest accelerations)
POWER_LIMIT_RECOVERY_S = 3.0


def following(table: pd.DataFrame) -> dict:
    """EPA driver tolerance check (±2 mph within ±1 s of the schedule) on a 10 Hz trace.

    A sample violates the tolerance when its speed lies outside [min − 2 mph, max + 2 mph] of the target over
    ±1 s. Samples at full pedal, and up to ``POWER_LIMIT_RECOVERY_S`` after, are power-limited: the truck cannot
    follow there, and they are counted apart."""
    speed = table["vehicle_speed_kph"].to_numpy()
    target = table["target_speed_kph"].to_numpy()
    half = int(round(EPA_TIME_TOLERANCE_S / OUTPUT_PERIOD_S))
    lo = minimum_filter1d(target, 2 * half + 1, mode="nearest") - EPA_SPEED_TOLERANCE_KPH
    hi = maximum_filter1d(target, 2 * half + 1, mode="nearest") + EPA_SPEED_TOLERANCE_KPH
    outside = (speed < lo) | (speed > hi)
    limited = table["at_full_load"].to_numpy() > 0
    recover = int(round(POWER_LIMIT_RECOVERY_S / OUTPUT_PERIOD_S))
    limited_zone = maximum_filter1d(limited.astype(np.int8), recover + 1, origin=-(recover // 2), mode="constant") > 0
    err = speed - target
    time = table["time_s"].to_numpy()
    bad = outside & ~limited_zone
    return {
        "samples": int(speed.size),
        "outside_tolerance": int(outside.sum()),
        "outside_tolerance_not_power_limited": int(bad.sum()),
        "first_violation_s": float(time[bad][0]) if bad.any() else None,
        "power_limited_s": float(limited.sum() * OUTPUT_PERIOD_S),
        "max_abs_error_kph": float(np.abs(err).max()),
        "rms_error_kph": float(np.sqrt(np.mean(err**2))),
    }


def summarize(table: pd.DataFrame, fuel: Fuel) -> dict:
    """Fuel [g], distance [km], fuel economy [mi/gal] and the trace-following figures."""
    fuel_g = float(table["fuel_cum_g"].iloc[-1])
    distance_km = float(table["distance_m"].iloc[-1] / 1000.0)
    mpg = float(fuel.mpg(fuel_g, distance_km)) if fuel_g > 0 else float("nan")
    return {"fuel_g": fuel_g, "distance_km": distance_km, "fuel_economy_mpg": mpg, **following(table)}
