"""Newey-West sums with Bartlett weights within segments, compiled: the gap's standard errors under
autocorrelation (``fmtvproc.gap.hac_slope``, ``fmtvproc.gap_joint``).

For scores u (one row per sample) the long-run sum is U'U + Σ_{l=1..L} (1 - l/(L+1)) (C_l + C_l') with
C_l = Σ_t u_t ⊗ u_{t-l} over the pairs inside one segment. The weighted lags are carried as two running sums
(A_t = Σ_l u_{t-l}, B_t = Σ_l l·u_{t-l}, so Σ_l w_l u_{t-l} = A_t - B_t/(L+1)), each reset where a segment
starts: O(n k²) for n samples of k scores, where the sum lag by lag is O(n L k²) (L = 150 in the gap)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _weighted_cross(u, seg, lags):
    n, k = u.shape
    out = np.zeros((k, k))
    a = np.zeros(k)
    b = np.zeros(k)
    start = 0
    scale = 1.0 / (lags + 1.0)
    for t in range(n):
        if t > 0 and seg[t] != seg[t - 1]:
            start = t
            a[:] = 0.0
            b[:] = 0.0
        for i in range(k):
            ui = u[t, i]
            if ui != 0.0:
                for j in range(k):
                    out[i, j] += ui * (a[j] - b[j] * scale)
        old = t - lags  # the sample that leaves the window at the next step
        for j in range(k):
            drop = u[old, j] if old >= start else 0.0
            b[j] += a[j] + u[t, j] - (lags + 1.0) * drop
            a[j] += u[t, j] - drop
    return out


def long_run_sum(u: np.ndarray, segments: np.ndarray, lags: int) -> np.ndarray:
    """U'U + Σ_l w_l (C_l + C_l') (module docstring) of the scores ``u`` (n x k) [k x k]; ``segments``: one id per
    sample, a segment being a run of equal ids (the callers' ids never decrease)."""
    u = np.ascontiguousarray(u, dtype=np.float64)
    seg = np.ascontiguousarray(segments)
    if seg.size > 1 and np.any(seg[1:] < seg[:-1]):
        raise ValueError("segment ids must not decrease")
    c = _weighted_cross(u, seg, int(lags))
    return u.T @ u + c + c.T
