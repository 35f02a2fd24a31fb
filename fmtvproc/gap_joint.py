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
  set of a resample contains it (a member included too rarely is dropped for the best set without it); its
  95 % interval spans the resamples' 2.5-97.5 % percentiles of its joint
  slope and the HAC normal interval;
- what the model is known not to hold exactly widens them (the caller's choice, ``refit`` and ``shift``): the
  members refitted beside nuisance columns, and moved by an input off by its stated uncertainty;
- a candidate with a nonlinear parameter (the distance over which cold tyres warm up, the wind's side) may come
  as several columns, one per value: they form a group, a set holds at most one column of a group, and the
  parameter is chosen with the set (fitted on its own, a candidate's best value soaks up its rivals' part); the
  sets that differ from the chosen one only in that value and score within the penalty's factor of it are its
  rivals (``rivals``), for the caller to widen the member's interval with.

The fits use per-block sums (SᵀS, Sᵀr, rᵀr), so a fold, a set or a resample costs a few small solves.
Pure computation.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from fmtvproc.hac import long_run_sum

MAX_SET = 3
FOLDS = 5


@dataclass(frozen=True)
class JointChoice:
    members: tuple[int, ...]  # columns of the chosen set
    slopes: np.ndarray  # joint least-squares slopes of the members
    z: np.ndarray  # their HAC z
    inclusion: np.ndarray  # per column: share of bootstrap resamples whose chosen set holds a column of its group
    intervals: np.ndarray  # per member: 2.5 and 97.5 % bootstrap percentiles of its slope (members x 2)
    holdout_gain: float  # 1 - held-out SS of the set / held-out SS of the residual
    scores: dict  # set -> penalized held-out score


def block_sums(s: np.ndarray, r: np.ndarray, block: np.ndarray):
    """Per block: SᵀS (B x k x k), Sᵀr (B x k), rᵀr (B), and the block ids (sorted)."""
    ids, idx = np.unique(block, return_inverse=True)
    order = np.argsort(idx, kind="stable")
    start = np.searchsorted(idx[order], np.arange(ids.size))  # every id has a sample: no empty segment
    so, ro = s[order], r[order]
    g = np.add.reduceat(so[:, :, None] * so[:, None, :], start, axis=0)
    h = np.add.reduceat(so * ro[:, None], start, axis=0)
    rr = np.add.reduceat(ro * ro, start)
    return ids, g, h, rr


def _solve(g: np.ndarray, h: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.solve(g, h)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(g, h, rcond=None)[0]


def _fold_sums(g, h, rr, fold, weights):
    """Weighted sums of the block sums per fold: (folds x k x k, folds x k, folds)."""
    gf = np.stack([np.tensordot(weights * (fold == f), g, 1) for f in range(FOLDS)])
    hf = np.stack([(weights * (fold == f)) @ h for f in range(FOLDS)])
    rf = np.array([(weights * (fold == f)) @ rr for f in range(FOLDS)])
    return gf, hf, rf


def _index(sets) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """The sets by size: (size, their positions in ``sets``, their columns (sets x size))."""
    by: dict[int, list[int]] = {}
    for i, t in enumerate(sets):
        by.setdefault(len(t), []).append(i)
    return [(n, np.array(pos), np.array([sets[i] for i in pos], dtype=int).reshape(len(pos), n))
            for n, pos in by.items()]


def _held_all(index, n_sets: int, sums, penalty: float) -> np.ndarray:
    """Every set's held-out sum of squares over the folds (each fold fitted on the others), times the penalty per
    member: the sets of a size at once, one batched solve over sets and folds; a singular set scores inf."""
    gf, hf, rf = sums
    base = float(rf.sum())
    out = np.empty(n_sets)
    for n, pos, idx in index:
        if n == 0:
            out[pos] = base
            continue
        gs = gf[:, idx[:, :, None], idx[:, None, :]]  # folds x sets x n x n
        hs = hf[:, idx]  # folds x sets x n
        gt = gs.sum(0)[None] - gs
        ht = hs.sum(0)[None] - hs
        try:
            b = np.linalg.solve(gt, ht[..., None])[..., 0]
        except np.linalg.LinAlgError:  # one singular set: each on its own
            b = np.full(hs.shape, np.nan)
            for k in range(pos.size):
                try:
                    b[:, k] = np.linalg.solve(gt[:, k], ht[:, k, :, None])[..., 0]
                except np.linalg.LinAlgError:
                    pass
        held = base - 2.0 * np.einsum("fsi,fsi->s", b, hs) + np.einsum("fsi,fsij,fsj->s", b, gs, b)
        out[pos] = np.where(np.all(np.isfinite(b), axis=(0, 2)), held, math.inf) * (1.0 + penalty) ** n
    return out


def _best(sets, sums, penalty) -> tuple[tuple, dict]:
    scores = _held_all(_index(sets), len(sets), sums, penalty)
    return sets[int(np.argmin(scores))], dict(zip(sets, scores.tolist(), strict=True))


def _hac_z(s: np.ndarray, r: np.ndarray, block: np.ndarray, cols: list[int], lags: int) -> tuple[np.ndarray,
                                                                                                 np.ndarray]:
    """Joint slopes and their Newey-West z (Bartlett, ``lags`` samples within each block's contiguous run)."""
    x = s[:, cols]
    xtx = x.T @ x
    b = _solve(xtx, x.T @ r)
    u = x * (r - x @ b)[:, None]
    meat = long_run_sum(u, block, lags)
    inv = np.linalg.pinv(xtx)
    se = np.sqrt(np.maximum(np.diag(inv @ meat @ inv), 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        return b, np.where(se > 0, b / se, 0.0)


def _significant(chosen, sets, scores, s, r, block, allowed, z_min, lags):
    """Every member significant and bounded in the joint fit, else the best set without the failing members."""
    while chosen:
        b, z = _hac_z(s, r, block, list(chosen), lags)
        bad = {c for c, bi, zi in zip(chosen, b, z, strict=True) if abs(zi) < z_min or not allowed(c, bi)}
        if not bad:
            break
        sets = [t for t in sets if not bad & set(t)]
        chosen = min(sets, key=scores.get)
    return chosen, sets


def _resample(ids, g, h, rr, fold, sets, penalty, chosen, bootstrap, seed, groups):
    """Bootstrap over blocks: each column's inclusion rate (of its group) in the chosen set, and the chosen
    members' slopes."""
    rng = np.random.default_rng(seed)
    inclusion = np.zeros(g.shape[1])
    draws = []
    index = _index(sets)
    for _ in range(bootstrap):
        w = np.bincount(rng.integers(0, ids.size, ids.size), minlength=ids.size).astype(float)
        pick = sets[int(np.argmin(_held_all(index, len(sets), _fold_sums(g, h, rr, fold, w), penalty)))]
        inclusion[np.isin(groups, groups[list(pick)])] += 1.0
        if chosen:
            gt = np.tensordot(w, g, 1)[np.ix_(chosen, chosen)]
            draws.append(_solve(gt, np.tensordot(w, h, 1)[list(chosen)]))
    return inclusion / max(bootstrap, 1), draws


def refit(s: np.ndarray, r: np.ndarray, block: np.ndarray, members: tuple[int, ...], nuisance: np.ndarray,
          lags: int) -> np.ndarray:
    """The members' 95 % HAC intervals (members x 2) when fitted beside the ``nuisance`` columns (n x q)."""
    x = np.column_stack([s[:, list(members)], nuisance])
    b, z = _hac_z(x, r, block, list(range(x.shape[1])), lags)
    return _hac_interval(b[:len(members)], z[:len(members)])


def _hac_interval(b: np.ndarray, z: np.ndarray) -> np.ndarray:
    """The 95 % normal intervals (k x 2) of slopes ``b`` whose HAC z are ``z``."""
    with np.errstate(divide="ignore", invalid="ignore"):
        half = np.where(z != 0, 1.96 * np.abs(b / z), 0.0)
    return np.column_stack([b - half, b + half])


def shift(s: np.ndarray, members: tuple[int, ...], column: np.ndarray) -> np.ndarray:
    """How far the members' joint slopes move when the residual moves by ``column`` (an input of the model
    off by its stated uncertainty)."""
    x = s[:, list(members)]
    return _solve(x.T @ x, x.T @ column)


def fitted(s: np.ndarray, r: np.ndarray, block: np.ndarray, members: tuple[int, ...], lags: int) -> JointChoice:
    """A given set fitted jointly: slopes, HAC z and normal 95 % intervals (no choice, no bootstrap)."""
    b, z = _hac_z(s, r, block, list(members), lags)
    return JointChoice(members=tuple(members), slopes=b, z=z, inclusion=np.zeros(s.shape[1]),
                       intervals=_hac_interval(b, z), holdout_gain=math.nan, scores={})


def rivals(ch: JointChoice, groups: np.ndarray, penalty: float) -> list[tuple[int, tuple[int, ...]]]:
    """The sets that differ from the chosen one only in the value of one member's nonlinear parameter (another
    column of its group) and that the held-out error cannot tell from it at the choice's own resolution (a score
    within the complexity penalty's factor): (the member's position, the set)."""
    groups = np.asarray(groups)
    if not ch.members or tuple(ch.members) not in ch.scores:
        return []
    limit = ch.scores[tuple(ch.members)] * (1.0 + penalty)
    out = []
    for i, c in enumerate(ch.members):
        for other in np.flatnonzero(groups == groups[c]):
            if other == c:
                continue
            t = tuple(sorted([*ch.members[:i], int(other), *ch.members[i + 1:]]))
            if ch.scores.get(t, math.inf) <= limit:
                out.append((i, t))
    return out


def choose(s: np.ndarray, r: np.ndarray, block: np.ndarray, *, allowed, z_min: float, lags: int,
           penalty: float, bootstrap: int, seed: int, inclusion_min: float = 0.0,
           groups: np.ndarray | None = None) -> JointChoice:
    """The set of columns of ``s`` (n x k sensitivities) that best explains ``r`` (module docstring).
    ``allowed(col, slope)`` says whether a column's joint slope is physically bounded; a member the bootstrap
    includes less often than ``inclusion_min`` is dropped (every column of its group), and the best set without
    it is taken. ``groups`` (k) names each column's candidate (default: one each); a set holds one column of a
    group at most."""
    k = s.shape[1]
    groups = np.arange(k) if groups is None else np.asarray(groups)
    ids, g, h, rr = block_sums(s, r, block)
    fold = np.arange(ids.size) % FOLDS
    cols = list(range(k))
    n_groups = np.unique(groups).size
    sets = [()] + [t for n in range(1, min(MAX_SET, n_groups) + 1) for t in itertools.combinations(cols, n)
                   if np.unique(groups[list(t)]).size == n]
    sums = _fold_sums(g, h, rr, fold, np.ones(ids.size))
    chosen, scores = _best(sets, sums, penalty)
    chosen, sets = _significant(chosen, sets, scores, s, r, block, allowed, z_min, lags)
    inclusion, draws = _resample(ids, g, h, rr, fold, sets, penalty, chosen, bootstrap, seed, groups)
    for _ in range(k):  # until every member is included often enough
        low = {int(groups[c]) for c in chosen if inclusion[c] < inclusion_min}
        if not low:
            break
        sets = [t for t in sets if not low & {int(groups[c]) for c in t}]
        chosen, sets = _significant(min(sets, key=scores.get), sets, scores, s, r, block, allowed, z_min, lags)
        inclusion, draws = _resample(ids, g, h, rr, fold, sets, penalty, chosen, bootstrap, seed, groups)
    b, z = _hac_z(s, r, block, list(chosen), lags) if chosen else (np.array([]), np.array([]))
    held, base = float(_held_all(_index([tuple(chosen)]), 1, sums, 0.0)[0]), float(sums[2].sum())
    intervals = np.zeros((len(chosen), 2))
    if chosen:
        # the wider of the bootstrap's percentiles and the HAC normal interval: with a few dozen blocks the
        # percentiles alone cover too little (tests/test_independent.py)
        intervals = _hac_interval(b, z)
        if draws:
            pct = np.percentile(np.array(draws), [2.5, 97.5], axis=0).T
            intervals[:, 0] = np.minimum(intervals[:, 0], pct[:, 0])
            intervals[:, 1] = np.maximum(intervals[:, 1], pct[:, 1])
    return JointChoice(members=tuple(chosen), slopes=b, z=z, inclusion=inclusion, intervals=intervals,
                       holdout_gain=1.0 - held / base if base > 0 else 0.0, scores=scores)
