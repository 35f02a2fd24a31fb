"""Split a continuous coast-down recording into runs (study §4.5): neutral, pedal released, from the release
speed down to 15 km/h or below."""

from __future__ import annotations

import numpy as np
import pandas as pd

END_SPEED_KPH = 15.0
MIN_RELEASE_KPH = 30.0
PEDAL_RELEASED_PCT = 0.5


def split_runs(table: pd.DataFrame) -> list[pd.DataFrame]:
    """Runs of a decoded coast-down table, in time order, each from release to the first sample <= 15 km/h."""
    needed = {"vehicle_speed_kph", "gear_selected", "accel_pedal_pct"}
    if not needed <= set(table.columns):
        return []
    speed = table["vehicle_speed_kph"].to_numpy()
    coasting = ((table["gear_selected"].to_numpy() == 0) & (table["accel_pedal_pct"].to_numpy() <= PEDAL_RELEASED_PCT)
                & np.isfinite(speed))
    runs = []
    edges = np.flatnonzero(np.diff(np.concatenate(([0], coasting.astype(np.int8), [0]))))
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        if speed[start] < MIN_RELEASE_KPH:
            continue
        below = np.flatnonzero(speed[start:stop] <= END_SPEED_KPH)
        if below.size == 0:
            continue
        end = start + int(below[0]) + 1
        run = table.iloc[start:end].copy()
        run["time_s"] = run["time_s"] - run["time_s"].iloc[0]
        runs.append(run.reset_index(drop=True))
    return runs
