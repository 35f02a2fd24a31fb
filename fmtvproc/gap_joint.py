"""Competing effects on one measure fitted together (issue 18): which set of candidates explains the residual.

Payload, accessory power, head wind, rolling-resistance warm-up and grade all move the torque residual, with
different signatures (mass through m·a in accelerations and m·g·grade; accessories as constant power, so a
torque falling with engine speed; wind with the relative speed squared; warm-up decaying over distance; the
grade where the curves climb). Screened one at a time they are collinear enough that each soaks up the others'
part, and "wins the bootstrap against every other candidate" cannot be met by two effects at once. Here every
set of up to ``MAX_SET`` of them is fitted jointly by least squares on the pooled residual (each candidate's
sensitivity a column) and the sets are compared by held-out blocks:

- score of a set: the residual sum of squares on held-out blocks, ``FOLDS``-fold over the time blocks (each
  block in one fold), times ``1 + penalty`` per member (the complexity penalty: a member must lower the
  held-out error by more than that share);
- the chosen set's members must each be significant in the joint fit (|slope / HAC SE| >= z) and physically
  bounded at their joint amplitude, or the set is dropped for the best set without them;
- a block bootstrap repeats the choice on resampled blocks: a member's inclusion rate is how often the chosen
  set of a resample contains it, and its interval the resamples' 2.5-97.5 % percentiles of its joint amplitude.

The fits use per-block sums (SᵀS, Sᵀr, rᵀr), so a fold, a set or a resample costs a few small solves.
Pure computation.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

MAX_SET = 3
FOLDS = 5


@dataclass(frozen=True)
class JointChoice:
    members: tuple[int, ...]  # columns of the chosen set
    slopes: np.ndarray  # joint least-squares slopes of the members
    z: np.ndarray  # their HAC z
    inclusion: np.ndarray  # per column: share of bootstrap resamples whose chosen set contains it
    intervals: np.ndarray  # per member: 2.5 and 97.5 % bootstrap percentiles of its slope (members x 2)
    holdout_gain: float  # 1 - held-out SS of the set / held-out SS of the residual
    scores: dict  # set -> penalized held-out score


def block_sums(s: np.ndarray, r: np.ndarray, block: np.ndarray):
    """Per block: SᵀS (B x k x k), Sᵀr (B x k), rᵀr (B), and the block ids (sorted)."""
    ids, idx = np.unique(block, return_inverse=True)
    k = s.shape[1]
    g = np.zeros((ids.size, k, k))
    np.add.at(g, idx, s[:, :, None] * s[:, None, :])
    h = np.zeros((ids.size, k))
    np.add.at(h, idx, s * r[:, None])
    rr = np.bincount(idx, r * r, ids.size)
    return ids, g, h, rr


def _solve(g: np.ndarray, h: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.solve(g, h)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(g, h, rcond=None)[0]


def _score(members, g, h, rr, fold, weights) -> tuple[float, float]:
    """Held-out SS of a set (folds over the blocks, ``weights`` per block) and the held-out SS of r alone."""
    held, base = 0.0, 0.0
    cols = list(members)
    for f in range(FOLDS):
        test = fold == f
        w_tr = weights * ~test
        w_te = weights * test
        base += float(w_te @ rr)
        if not cols:
            held += float(w_te @ rr)
            continue
        gt = np.tensordot(w_tr, g, 1)[np.ix_(cols, cols)]
        ht = np.tensordot(w_tr, h, 1)[cols]
        if not np.all(np.isfinite(gt)) or np.linalg.det(gt) <= 0:
            return math.inf, base
        b = _solve(gt, ht)
        ge = np.tensordot(w_te, g, 1)[np.ix_(cols, cols)]
        he = np.tensordot(w_te, h, 1)[cols]
        held += float(w_te @ rr) - 2.0 * float(b @ he) + float(b @ ge @ b)
    return held, base


def _best(sets, g, h, rr, fold, weights, penalty) -> tuple[tuple, dict]:
    scores = {}
    for t in sets:
        held, _ = _score(t, g, h, rr, fold, weights)
        scores[t] = held * (1.0 + penalty) ** len(t)
    return min(scores, key=scores.get), scores


def _hac_z(s: np.ndarray, r: np.ndarray, block: np.ndarray, cols: list[int], lags: int) -> tuple[np.ndarray,
                                                                                                 np.ndarray]:
    """Joint slopes and their Newey-West z (Bartlett, ``lags`` samples within each block's contiguous run)."""
    x = s[:, cols]
    xtx = x.T @ x
    b = _solve(xtx, x.T @ r)
    u = x * (r - x @ b)[:, None]
    meat = u.T @ u
    for lag in range(1, lags + 1):
        same = (block[lag:] == block[:-lag])[:, None]
        c = (u[lag:] * same).T @ u[:-lag]
        meat += (1.0 - lag / (lags + 1.0)) * (c + c.T)
    inv = np.linalg.pinv(xtx)
    se = np.sqrt(np.maximum(np.diag(inv @ meat @ inv), 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        return b, np.where(se > 0, b / se, 0.0)


def choose(s: np.ndarray, r: np.ndarray, block: np.ndarray, *, allowed, z_min: float, lags: int,
           penalty: float, bootstrap: int, seed: int) -> JointChoice:
    """The set of columns of ``s`` (n x k sensitivities) that best explains ``r`` (module docstring).
    ``allowed(col, slope)`` says whether a column's joint slope is physically bounded."""
    k = s.shape[1]
    ids, g, h, rr = block_sums(s, r, block)
    fold = np.arange(ids.size) % FOLDS
    ones = np.ones(ids.size)
    cols = list(range(k))
    sets = [()] + [t for n in range(1, min(MAX_SET, k) + 1) for t in itertools.combinations(cols, n)]
    chosen, scores = _best(sets, g, h, rr, fold, ones, penalty)
    # every member significant and bounded in the joint fit, else the best set without the failing members
    while chosen:
        b, z = _hac_z(s, r, block, list(chosen), lags)
        bad = {c for c, bi, zi in zip(chosen, b, z, strict=True) if abs(zi) < z_min or not allowed(c, bi)}
        if not bad:
            break
        sets = [t for t in sets if not bad & set(t)]
        chosen = min(sets, key=scores.get)
    b, z = _hac_z(s, r, block, list(chosen), lags) if chosen else (np.array([]), np.array([]))
    held, base = _score(chosen, g, h, rr, fold, ones)
    rng = np.random.default_rng(seed)
    inclusion = np.zeros(k)
    draws = []
    for _ in range(bootstrap):
        w = np.bincount(rng.integers(0, ids.size, ids.size), minlength=ids.size).astype(float)
        pick, _ = _best(sets, g, h, rr, fold, w, penalty)
        for c in pick:
            inclusion[c] += 1.0
        if chosen:
            gt = np.tensordot(w, g, 1)[np.ix_(chosen, chosen)]
            draws.append(_solve(gt, np.tensordot(w, h, 1)[list(chosen)]))
    inclusion /= max(bootstrap, 1)
    intervals = np.percentile(np.array(draws), [2.5, 97.5], axis=0).T if draws else np.zeros((0, 2))
    return JointChoice(members=tuple(chosen), slopes=b, z=z, inclusion=inclusion, intervals=intervals,
                       holdout_gain=1.0 - held / base if base > 0 else 0.0, scores=scores)
