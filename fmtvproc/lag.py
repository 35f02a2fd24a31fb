"""The first-order lag of a sampled signal: the fuel flow meter's response (study §4.4), compiled.

One home for the meter model the fuel-map fit compensates (``fmtvproc.bsfc``) and the simulator applies to its
fuel trace (``fmtvproc.sim.simulate``). Its arithmetic is that of ``scipy.signal.lfilter([1 - a], [1, -a], x,
zi=[a x[0]])`` term for term (the results are bit-identical, as a test checks), without importing scipy.signal
(about 0.8 s of every command's start-up)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _lag(x: np.ndarray, a: float) -> np.ndarray:
    y = np.empty_like(x)
    b = 1.0 - a
    previous = x[0]
    for i in range(x.size):
        previous = b * x[i] + a * previous
        y[i] = previous
    return y


def first_order_lag(values, period_s: float, time_constant_s: float) -> np.ndarray:
    """y[i] = a y[i-1] + (1 - a) x[i] with a = exp(-period/tau): the exact discretization of a first-order lag of
    time constant ``time_constant_s`` [s] sampled every ``period_s`` [s], started settled (y[-1] = x[0]).
    A time constant <= 0 is no lag (a copy)."""
    x = np.array(values, dtype=np.float64)
    if time_constant_s <= 0.0 or x.size == 0:
        return x
    return _lag(x, math.exp(-period_s / time_constant_s))
