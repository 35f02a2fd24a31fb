"""Where a drive-cycle test's cycle starts in its log, and whether the truck followed the cycle (issue 18).

A test's log starts when the logger starts: the truck idles, is positioned or preconditioned before the driver's
trace begins, and stands after it ends. The cycle's t = 0 is in no channel. It is found from the data: the
shift of the cycle against the measured speed that minimises their mean squared difference over the cycle
(the sums by FFT cross-correlation, every shift at the 0.1 s grid, then a parabola through the best three
for the fraction of a sample). A human driver follows the trace a few tenths of a second late; the offset
found includes that reaction, which is what the comparison wants (the truck's own timing of the cycle).

How well it follows: on the aligned window, the speed RMSE and the share of samples inside the EPA driver's
tolerance (±2 mph of the trace within ±1 s, 40 CFR 86.115-78). A test below ``FOLLOWS_MIN_PCT`` does not follow
its cycle (a wrong cycle named, an aborted or interrupted test) and is never compared against a run over the
cycle.

Pure computation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import fft
from scipy.ndimage import maximum_filter1d, minimum_filter1d

from fmtvproc.constants import KPH_PER_MPH

#: [s] the grid the alignment works on (decoded tables' time base, docs/contract.md §4)
GRID_S = 0.1
#: [km/h], [s] EPA driver tolerance (40 CFR 86.115-78)
TOLERANCE_KPH = 2.0 * KPH_PER_MPH
TOLERANCE_S = 1.0
#: [%] a test follows its cycle when this share of its aligned samples is inside the tolerance; set from the
#: emulator's drivers (99-100 %) and a 78 km/h limiter on the FTP-72 (93-96 %) against another cycle's trace
#: (below 40 %)
FOLLOWS_MIN_PCT = 85.0
#: [-] the cycle must lie in the log for at least this share of its length
MIN_OVERLAP = 0.9


@dataclass(frozen=True)
class Alignment:
    offset_s: float  # log time at which the cycle's t = 0 falls
    speed_rmse_kph: float  # measured − cycle on the aligned window
    within_tolerance_pct: float
    overlap_pct: float  # share of the cycle inside the log
    follows: bool

    def as_dict(self) -> dict:
        return {"cycle_offset_s": self.offset_s, "cycle_speed_rmse_kph": self.speed_rmse_kph,
                "cycle_within_tolerance_pct": self.within_tolerance_pct, "cycle_overlap_pct": self.overlap_pct,
                "follows_cycle": self.follows}


def _on_grid(time_s: np.ndarray, speed_kph: np.ndarray) -> tuple[float, np.ndarray]:
    t = np.asarray(time_s, float)
    v = np.asarray(speed_kph, float)
    ok = np.isfinite(t) & np.isfinite(v)
    t, v = t[ok], v[ok]
    t0 = float(t[0])
    grid = t0 + np.arange(int(math.floor((t[-1] - t0) / GRID_S + 1e-9)) + 1) * GRID_S
    return t0, np.interp(grid, t, v)


def _convolve_valid(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.convolve(a, b, "valid")`` (``a`` the longer) by FFT, the steps of ``scipy.signal.fftconvolve``
    (bit-identical to it), without importing scipy.signal."""
    full = a.size + b.size - 1
    size = fft.next_fast_len(full, True)
    out = fft.irfft(fft.rfft(a, size) * fft.rfft(b, size), size)[:full]
    valid = a.size - b.size + 1
    start = (full - valid) // 2
    return out[start:start + valid].copy()


def align(time_s, speed_kph, cycle_time_s, cycle_speed_kph, *, max_offset_s: float | None = None) -> Alignment:
    """The cycle's start in the log (module docstring). ``max_offset_s`` bounds the search (default: the whole
    log); shifts may be negative by up to 10 % of the cycle (a log that started late)."""
    t0, v = _on_grid(time_s, speed_kph)
    c_t = np.arange(int(math.floor(float(cycle_time_s[-1]) / GRID_S + 1e-9)) + 1) * GRID_S
    c = np.interp(c_t, cycle_time_s, cycle_speed_kph)
    n, m = c.size, v.size
    pad = int((1.0 - MIN_OVERLAP) * n)
    # v extended by `pad` zeros-with-mask-0 on both sides: shifts from -pad to m - n + pad
    vm = np.concatenate([np.zeros(pad), v, np.zeros(pad + n)])
    mask = np.concatenate([np.zeros(pad), np.ones(m), np.zeros(pad + n)])
    rev = c[::-1]
    cross = _convolve_valid(vm, rev)  # sum v c at each shift
    cc = _convolve_valid(mask, rev * rev)  # sum over overlap of c²
    window = np.ones(n)
    vv = _convolve_valid(vm * vm, window)
    count = _convolve_valid(mask, window)
    count = np.round(count)
    with np.errstate(invalid="ignore", divide="ignore"):
        ssd = (vv - 2.0 * cross + cc) / count
    shifts = np.arange(ssd.size) - pad
    ok = count >= MIN_OVERLAP * n
    if max_offset_s is not None:
        ok &= shifts * GRID_S <= max_offset_s
    if not ok.any():
        return Alignment(math.nan, math.nan, 0.0, 100.0 * m / n, False)
    ssd = np.where(ok, ssd, np.inf)
    k = int(np.argmin(ssd))
    frac = 0.0
    if 0 < k < ssd.size - 1 and np.isfinite(ssd[k - 1]) and np.isfinite(ssd[k + 1]):
        den = ssd[k - 1] - 2.0 * ssd[k] + ssd[k + 1]
        if den > 0:
            frac = float(np.clip(0.5 * (ssd[k - 1] - ssd[k + 1]) / den, -0.5, 0.5))
    offset = t0 + (shifts[k] + frac) * GRID_S
    return _quality(offset, t0, v, c, float(count[k]) / n)


def _quality(offset_s: float, t0: float, v: np.ndarray, c: np.ndarray, overlap: float) -> Alignment:
    t_cycle = t0 + np.arange(v.size) * GRID_S - offset_s
    inside = (t_cycle >= 0.0) & (t_cycle <= (c.size - 1) * GRID_S)
    trace = np.interp(t_cycle[inside], np.arange(c.size) * GRID_S, c)
    half = int(round(TOLERANCE_S / GRID_S))
    hi = maximum_filter1d(c, 2 * half + 1, mode="nearest") + TOLERANCE_KPH
    lo = minimum_filter1d(c, 2 * half + 1, mode="nearest") - TOLERANCE_KPH
    meas = v[inside]
    hi_t = np.interp(t_cycle[inside], np.arange(c.size) * GRID_S, hi)
    lo_t = np.interp(t_cycle[inside], np.arange(c.size) * GRID_S, lo)
    within = 100.0 * float(np.mean((meas <= hi_t) & (meas >= lo_t))) if meas.size else 0.0
    rmse = float(np.sqrt(np.mean((meas - trace) ** 2))) if meas.size else math.nan
    return Alignment(offset_s=float(offset_s), speed_rmse_kph=rmse, within_tolerance_pct=within,
                     overlap_pct=100.0 * overlap, follows=within >= FOLLOWS_MIN_PCT and overlap >= MIN_OVERLAP)
