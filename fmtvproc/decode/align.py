"""The common time base (docs/contract.md §4): resampling, and the CAN-to-LapDAQ clock offset (docs/contract.md §2).

Continuous channels are interpolated, states held; a channel reads missing where its source is silent for more
than ``max_gap_s``. The clock offset is found by matching CCVS wheel speed to d(LapDist)/dt: the shift that
minimises their mean squared difference over ±``search_s``, refined to 5 ms.
"""

from __future__ import annotations

import numpy as np


def time_base(end_s: float, period_s: float = 0.1) -> np.ndarray:
    """[s] 0, period, ... up to ``end_s``."""
    n = int(np.floor(end_s / period_s + 1e-9)) + 1
    return np.round(np.arange(n) * period_s, 9)


def resample(grid_s: np.ndarray, t_s: np.ndarray, values: np.ndarray, *, state: bool, max_gap_s: float):
    """Values of one channel at the grid: linear (continuous) or last value (state); NaN across gaps."""
    t_s = np.asarray(t_s, float)
    values = np.asarray(values, float)
    out = np.full(grid_s.shape, np.nan)
    if t_s.size == 0:
        return out
    order = np.argsort(t_s, kind="stable")
    t_s, values = t_s[order], values[order]
    idx = np.searchsorted(t_s, grid_s, side="right") - 1
    inside = (idx >= 0) & (grid_s <= t_s[-1] + max_gap_s)
    prev = np.clip(idx, 0, t_s.size - 1)
    nxt = np.clip(idx + 1, 0, t_s.size - 1)
    gap = np.where(idx + 1 < t_s.size, t_s[nxt] - t_s[prev], 0.0)
    ok = inside & (grid_s - t_s[prev] <= max_gap_s) & ((gap <= max_gap_s) | (grid_s - t_s[prev] <= 1e-9))
    if state:
        out[ok] = values[prev[ok]]
    else:
        out[ok] = np.interp(grid_s[ok], t_s, values)
    return out


def _smooth(x: np.ndarray, n: int = 5) -> np.ndarray:
    kernel = np.ones(n) / n
    return np.convolve(np.nan_to_num(x), kernel, mode="same")


def estimate_offset_s(can_t_s, can_speed_kph, lap_t_s, lap_speed_kph, *, search_s: float = 5.0) -> tuple[float, float]:
    """Clock offset δ [s] (CAN time = LapDAQ time + δ) and the rms speed mismatch [km/h] at δ."""
    can_t_s = np.asarray(can_t_s, float)
    can_v = np.asarray(can_speed_kph, float)
    ok = np.isfinite(can_v)
    can_t_s, can_v = can_t_s[ok], can_v[ok]
    lap_t_s = np.asarray(lap_t_s, float)
    lap_v = _smooth(np.asarray(lap_speed_kph, float))
    if can_t_s.size < 50:
        return 0.0, float("nan")
    # compare only where both records are, less the search range at either end
    lo = max(lap_t_s[0], can_t_s.min()) + search_s
    hi = min(lap_t_s[-1], can_t_s.max()) - search_s
    inner = (lap_t_s > lo) & (lap_t_s < hi)
    t, ref = lap_t_s[inner], lap_v[inner]
    if t.size < 50 or can_t_s.size < 50:
        return 0.0, float("nan")

    def cost(lag):
        return float(np.mean((np.interp(t + lag, can_t_s, can_v) - ref) ** 2))

    coarse = np.arange(-search_s, search_s + 1e-9, 0.1)
    costs = np.array([cost(lag) for lag in coarse])
    best = coarse[int(np.argmin(costs))]
    fine = np.arange(best - 0.1, best + 0.1 + 1e-9, 0.005)
    costs = np.array([cost(lag) for lag in fine])
    best = float(fine[int(np.argmin(costs))])
    return best, float(np.sqrt(costs.min()))
