"""The Newey-West long-run sum (``fmtvproc.hac``) against its definition summed lag by lag."""

from __future__ import annotations

import numpy as np
import pytest

from fmtvproc.hac import long_run_sum


def by_definition(u: np.ndarray, seg: np.ndarray, lags: int) -> np.ndarray:
    """U'U + Σ_l (1 - l/(L+1)) (C_l + C_l'), C_l over the pairs l apart with one segment id."""
    out = u.T @ u
    for lag in range(1, lags + 1):
        same = (seg[lag:] == seg[:-lag])[:, None]
        c = (u[lag:] * same).T @ u[:-lag]
        out += (1.0 - lag / (lags + 1.0)) * (c + c.T)
    return out


@pytest.mark.parametrize("n, k, lags, seg_len", [(20000, 1, 150, 300), (5000, 4, 150, 300), (3000, 3, 40, 25),
                                                 (800, 2, 150, 1000), (10, 2, 150, 3)])
def test_the_running_sums_give_the_lag_by_lag_sum(n, k, lags, seg_len):
    """Autocorrelated scores (a random walk plus noise), segments shorter and longer than the lags, and a lag
    window longer than the data: the two agree to 1e-12 of the sum's size (the running sums add a rounding of a
    few 1e-15 per segment)."""
    rng = np.random.default_rng(n + k)
    e = rng.standard_normal((n, k))
    u = 0.1 * np.cumsum(e, axis=0) + e
    seg = np.sort(rng.integers(0, max(n // seg_len, 1), n))
    want = by_definition(u, seg, lags)
    got = long_run_sum(u, seg, lags)
    assert np.max(np.abs(got - want)) <= 1e-12 * np.max(np.abs(want))
    assert np.allclose(got, got.T, rtol=0.0, atol=1e-12 * np.max(np.abs(want)))


def test_decreasing_segment_ids_are_refused():
    with pytest.raises(ValueError, match="must not decrease"):
        long_run_sum(np.ones((4, 1)), np.array([0, 1, 0, 1]), 2)
