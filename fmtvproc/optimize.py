"""Fuel-optimal speed-based shift schedules: the optimizer of study §7.1 on our simulator.

Study §7.1: "the program systematically varies the shift schedule one gear at a time over the possible range of
values. This range is constrained by the neighboring up and down shift points and min and max vehicle speeds in
the specific gear. [...] It does not replace the initial value with the newly found optimized value." After a
pass over every point all are replaced at once (the study's "gear independence" assumption) and the pass is
repeated "until points converge"; the study's Allison converged in three iterations.

Here:

- The cost is the cycle fuel [g] of the forward solver (study §5 "solve forward") with the model's driver. A
  candidate under which the truck falls behind the trace (distance more than ``follow_tol_pct`` short of the start
  schedule's: an early upshift that lugs, a late one that runs into the governor) is infeasible, not cheap.
- The range of a point: its neighbours (upshift speeds rise with gear, downshift speeds rise with gear, each
  downshift ``min_gap_kph`` below the upshift of its pair) and the engine speed: no point may put the engine
  above its governed speed in the gear it leaves or enters, and a downshift may not wait until the engine is
  below ``min_downshift_rpm`` in the gear it leaves (study §7.3 "downshifts limited to 750-rpm").
- Each range is swept on a grid of at most ``max_candidates`` speeds; when that grid is coarser than
  ``step_kph`` the best point is refined at ``step_kph``. Among speeds within ``tie_tol_g`` of the best the one
  nearest the current value wins, so a flat cost does not make a point wander.
- Every point is replaced at once after a pass, as in the study. Where the moves interact so that the new
  schedule saves nothing (or the truck falls behind), they are added one at a time, largest gain first, each
  kept only if it saves fuel on the schedule built so far: each iteration saves fuel.
- Converged: a pass in which no single point saves more than ``converge_fuel_g``. A flat point (fuel within
  ``flat_tol_g`` of its best over at least half of its range, study Figure 35's 0.5-1.0 g) is flagged.
- Runs are independent: they go to a thread pool (the compiled solver releases the GIL).

Pure computation: no files, no printing.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import pandas as pd

from fmtvproc.config.cycle import DriveCycle
from fmtvproc.errors import UsageError
from fmtvproc.fdr import nv_rpm_per_kph
from fmtvproc.sim import kernel as K
from fmtvproc.sim.params import SimParams
from fmtvproc.sim.schedule import Schedule, ShiftPoint
from fmtvproc.sim.simulate import Driver, _stride, kernel_args, pack_scalars, target_trace


@dataclass(frozen=True)
class OptimizerSettings:
    """Settings of the §7.1 optimizer (module docstring). Speeds [km/h], engine speeds [rpm], fuel [g]."""

    step_kph: float = 0.25
    max_candidates: int = 21
    min_gap_kph: float = 1.0
    min_downshift_rpm: float = 750.0
    max_engine_rpm: float | None = None  # None: the engine's governed (maximum) speed
    follow_tol_pct: float = 0.2
    tie_tol_g: float = 0.05
    flat_tol_g: float = 1.0
    converge_fuel_g: float = 1.0
    max_iterations: int = 8

    def __post_init__(self):
        for name in ("step_kph", "min_gap_kph", "min_downshift_rpm", "follow_tol_pct", "flat_tol_g",
                     "converge_fuel_g"):
            if not getattr(self, name) > 0:
                raise UsageError(f"optimizer setting {name} must be > 0, got {getattr(self, name)!r}",
                                 hint="give a positive number")
        if self.max_candidates < 3 or self.max_iterations < 1:
            raise UsageError("optimizer needs max_candidates >= 3 and max_iterations >= 1",
                             hint="give at least 3 candidates per point and 1 iteration")


def _nv(p: SimParams, gear: int) -> float:
    return float(nv_rpm_per_kph(p.overall_ratio(gear), p.rolling_radius_m))


def point_bounds(point: ShiftPoint, sched: Schedule, p: SimParams, settings: OptimizerSettings) -> tuple[float, float]:
    """The speed range [km/h] a point may take with the other points held (module docstring)."""
    gap = settings.min_gap_kph
    rpm_max = settings.max_engine_rpm or p.max_speed_rpm
    g = point.from_gear
    up, down = sched.up_kph, sched.down_kph
    lo, hi = [settings.step_kph], []
    if point.direction == "up":
        lo.append(down[g] + gap)                       # the downshift of the same pair, out of g+1
        if g > sched.launch_gear:
            lo.append(up[g - 2] + gap)                 # the upshift into g
        if g + 1 < sched.top_gear:
            hi.append(up[g] - gap)                     # the upshift out of g+1
        hi.append(rpm_max / _nv(p, g))
    else:
        lo.append(settings.min_downshift_rpm / _nv(p, g))
        if g - 1 > sched.launch_gear:
            lo.append(down[g - 2] + gap)               # the downshift out of g-1
        hi.append(up[g - 2] - gap)                     # the upshift of the same pair, into g
        if g < sched.top_gear:
            hi.append(down[g] - gap)                   # the downshift out of g+1
        hi.append(rpm_max / _nv(p, g - 1))
    return max(lo), min(hi)


def repair(sched: Schedule, p: SimParams, settings: OptimizerSettings) -> Schedule:
    """The nearest ordered schedule: going up the gears, each downshift at least ``min_downshift_rpm`` in the
    gear it leaves and ``min_gap_kph`` above the one below, each upshift ``min_gap_kph`` above its pair's
    downshift and above the upshift below. Points are only raised."""
    up, down = sched.up_kph.copy(), sched.down_kph.copy()
    gap = settings.min_gap_kph
    prev_up, prev_down = -np.inf, -np.inf
    for g in range(sched.launch_gear, sched.top_gear):
        d = max(down[g], settings.min_downshift_rpm / _nv(p, g + 1), prev_down + gap)
        u = max(up[g - 1], d + gap, prev_up + gap)
        down[g], up[g - 1] = d, u
        prev_up, prev_down = u, d
    return Schedule(up, down, sched.launch_gear, sched.top_gear)


def interpolated_schedule(source_p: SimParams, source: Schedule, target_p: SimParams, gears: tuple[int, int],
                          settings: OptimizerSettings = OptimizerSettings()) -> Schedule:
    """A start schedule for another gearbox from a measured one (study §7.1: "interpolated & extrapolated
    versions of the Allison experimentally derived shift schedule").

    Each shift speed [km/h] is taken as a function of the overall ratio of the gear shifted out of: linear in
    log(speed) against log(ratio) between the source's points, and beyond them at the engine speed of the
    nearest source point (constant rpm). Up- and downshifts separately; then ``repair`` orders the result."""
    first, last = gears
    if not (1 <= first < last <= target_p.gear_ratio.size):
        raise UsageError(f"gears {first}-{last} are not a range of the {target_p.gear_ratio.size}-speed gearbox",
                         hint="give the lowest and highest gear to use, e.g. 5 12")
    n = target_p.gear_ratio.size

    def law(points: Sequence[ShiftPoint]):
        ratio = np.array([source_p.overall_ratio(pt.from_gear) for pt in points])
        speed = np.array([source.speed(pt) for pt in points])
        order = np.argsort(ratio)
        lr, lv = np.log(ratio[order]), np.log(speed[order])

        def speed_at(r):
            x = math.log(r)
            if x <= lr[0]:
                return math.exp(lv[0] + lr[0] - x)   # constant rpm: V ∝ 1/ratio
            if x >= lr[-1]:
                return math.exp(lv[-1] + lr[-1] - x)
            return math.exp(float(np.interp(x, lr, lv)))
        return speed_at

    src_points = source.points()
    up_law = law([pt for pt in src_points if pt.direction == "up"])
    down_law = law([pt for pt in src_points if pt.direction == "down"])
    up, down = np.full(n, np.inf), np.full(n, -np.inf)
    for g in range(first, last):
        up[g - 1] = up_law(target_p.overall_ratio(g))
        down[g] = down_law(target_p.overall_ratio(g + 1))
    return repair(Schedule(up, down, first, last), target_p, settings)


class CycleFuel:
    """Cycle fuel [g] and distance [m] of one vehicle model under a schedule (forward solver, the model's
    driver). ``many`` runs schedules on ``workers`` threads."""

    def __init__(self, p: SimParams, cycle: DriveCycle, driver: Driver, dt_s: float, *, workers: int = 2):
        self.p, self.cycle, self.driver, self.dt_s = p, cycle, driver, dt_s
        self._target = target_trace(cycle, dt_s)
        self._stride = _stride(dt_s)
        self.workers = max(1, int(workers))
        self.runs = 0

    def run(self, sched: Schedule) -> tuple[float, float]:
        """(fuel [g], distance [m]) over the cycle."""
        p = sched.apply(self.p)
        scalars = pack_scalars(p, self.driver, self.dt_s, initial_speed_kph=float(self.cycle.speed_kph[0]))
        raw = K.run_dynamic(*kernel_args(p, scalars, self._target, self._stride))
        return float(raw[-1, K.C_FUELCUM]), float(raw[-1, K.C_DIST])

    def many(self, scheds: Sequence[Schedule]) -> list[tuple[float, float]]:
        """(fuel [g], distance [m]) of each schedule."""
        if self.workers > 1 and len(scheds) > 1:
            with ThreadPoolExecutor(self.workers) as pool:
                results = list(pool.map(self.run, scheds))
        else:
            results = [self.run(s) for s in scheds]
        self.runs += len(scheds)
        return results


@dataclass(frozen=True, eq=False)
class OptimizationResult:
    """What the optimizer found: the schedule, its fuel, one row per iteration (``iterations``), one row per
    iteration and point (``points``: range, best speed, flatness) and every evaluated speed (``curves``)."""

    start: Schedule
    schedule: Schedule
    fuel_start_g: float
    fuel_g: float
    converged: bool
    iterations: pd.DataFrame
    points: pd.DataFrame
    curves: pd.DataFrame
    runs: int

    @property
    def n_iterations(self) -> int:
        return int(len(self.iterations))

    def summary(self) -> dict:
        return {"fuel_start_g": self.fuel_start_g, "fuel_g": self.fuel_g,
                "saving_pct": 100.0 * (1.0 - self.fuel_g / self.fuel_start_g), "iterations": self.n_iterations,
                "converged": self.converged, "runs": self.runs}


def _grid(lo: float, hi: float, current: float, settings: OptimizerSettings) -> np.ndarray:
    n = min(settings.max_candidates, int(math.floor((hi - lo) / settings.step_kph + 1e-9)) + 1)
    grid = np.linspace(lo, hi, max(n, 2)) if hi > lo else np.array([lo])
    if lo <= current <= hi:
        grid = np.append(grid, current)
    # rounded for readable tables, but never outside the range (a bound is rarely a round number)
    return np.unique(np.clip(np.round(grid, 4), lo, hi))


def _choose(point: ShiftPoint, speeds: np.ndarray, fuels: np.ndarray, current: float,
            settings: OptimizerSettings) -> int:
    """The speed to take: an upshift's best (within ``tie_tol_g``, the one nearest its current value); a
    downshift's lowest speed within ``flat_tol_g`` of its best, which leaves its upshift the most room (two flat
    neighbours would otherwise pin each other where they started)."""
    best = np.min(fuels)
    if point.direction == "down":
        return int(np.flatnonzero(fuels <= best + settings.flat_tol_g)[0])
    near = np.flatnonzero(fuels <= best + settings.tie_tol_g)
    return int(near[np.argmin(np.abs(speeds[near] - current))])


def _sweep(current: Schedule, points: list, fuels_of: Callable, p, settings: OptimizerSettings
           ) -> tuple[dict, dict]:
    """One pass's sweep: every point over the speeds its bounds allow on a coarse grid, then refined to the
    finest step around its best; (bounds per point, fuel per point and speed) with the others at ``current``."""
    cands: dict[ShiftPoint, np.ndarray] = {}
    bounds = {}
    for pt in points:
        lo, hi = point_bounds(pt, current, p, settings)
        bounds[pt] = (lo, hi)
        cands[pt] = _grid(lo, hi, current.speed(pt), settings) if hi >= lo else np.array([current.speed(pt)])
    evaluated: dict[ShiftPoint, dict[float, float]] = {pt: {} for pt in points}
    _run_batch(fuels_of, current, cands, evaluated)
    refine = {}
    for pt in points:
        speeds = np.array(sorted(evaluated[pt]))
        fuels = np.array([evaluated[pt][v] for v in speeds])
        if speeds.size < 2 or not np.isfinite(fuels).any():
            continue
        step = float(np.min(np.diff(speeds)))
        if step > settings.step_kph * 1.5:
            b = speeds[_choose(pt, speeds, fuels, current.speed(pt), settings)]
            lo, hi = bounds[pt]
            fine = np.arange(b - step, b + step + 1e-9, settings.step_kph)
            refine[pt] = np.unique(np.clip(np.round(fine[(fine >= lo) & (fine <= hi)], 4), lo, hi))
    _run_batch(fuels_of, current, refine, evaluated)
    return bounds, evaluated


def _replace(current: Schedule, fuel_cur: float, new: dict, gains: dict, fuels_of: Callable, p,
             settings: OptimizerSettings) -> tuple[Schedule, float, str]:
    """The pass's new schedule and its fuel, and how it was made: the study replaces every point at once (where
    that breaks the order, the largest gains first); where that saves no fuel, the moves are added one at a
    time."""
    candidate = current.with_speeds(new)
    if not _ordered(candidate, p, settings):
        candidate = current
        for pt in sorted(gains, key=gains.get, reverse=True):
            lo, hi = point_bounds(pt, candidate, p, settings)
            if lo <= new[pt] <= hi:
                candidate = candidate.with_speeds({pt: new[pt]})
    fuel_new = fuels_of([candidate])[0]
    if fuel_new < fuel_cur:
        return candidate, fuel_new, "all"
    # the moves interact (the study's gear independence fails): add them one at a time, largest gain first, each
    # kept only if the schedule it makes saves fuel and stays drivable (one run per move)
    candidate, fuel_new, kept = current, fuel_cur, []
    for pt in sorted((q for q in gains if gains[q] > 0), key=gains.get, reverse=True):
        trial = candidate.with_speeds({pt: new[pt]})
        if not _ordered(trial, p, settings):
            continue
        f = fuels_of([trial])[0]
        if f < fuel_new:
            candidate, fuel_new = trial, f
            kept.append(pt.label)
    return candidate, fuel_new, f"one by one ({len(kept)} kept)"


def optimize(evaluator: CycleFuel, start: Schedule, settings: OptimizerSettings = OptimizerSettings(),
             progress: Callable[[str], None] | None = None) -> OptimizationResult:
    """Study §7.1's optimizer from ``start`` (module docstring)."""
    p = evaluator.p
    runs0 = evaluator.runs
    start = repair(start, p, settings)  # a start below the 750-rpm downshift limit is raised to it first
    current = start
    fuel_cur, distance_start = evaluator.many([current])[0]
    min_distance = distance_start * (1.0 - settings.follow_tol_pct / 100.0)

    def fuels_of(scheds):  # inf where the truck falls behind the start schedule's distance
        return [f if d >= min_distance else math.inf for f, d in evaluator.many(scheds)]

    fuel_start = fuel_cur
    best_sched, best_fuel = current, fuel_cur
    it_rows, pt_rows, curve_rows = [], [], []
    converged = False
    for iteration in range(1, settings.max_iterations + 1):
        points = current.points()
        bounds, evaluated = _sweep(current, points, fuels_of, p, settings)
        new, gains = {}, {}
        max_gain = 0.0
        for pt in points:
            speeds = np.array(sorted(evaluated[pt]))
            fuels = np.array([evaluated[pt][v] for v in speeds])
            cur_v = current.speed(pt)
            finite = np.isfinite(fuels)
            lo, hi = bounds[pt]
            row = {"iteration": iteration, "event": pt.label, "direction": pt.direction, "from_gear": pt.from_gear,
                   "to_gear": pt.to_gear, "start_kph": cur_v, "lo_kph": lo, "hi_kph": hi,
                   "candidates": int(speeds.size), "infeasible": int((~finite).sum())}
            for v, f in zip(speeds, fuels, strict=True):
                curve_rows.append({"iteration": iteration, "event": pt.label, "speed_kph": float(v),
                                   "fuel_g": float(f) if math.isfinite(f) else np.nan})
            if not finite.any():
                row.update({"best_kph": cur_v, "fuel_best_g": np.nan, "gain_g": 0.0, "flat_lo_kph": np.nan,
                            "flat_hi_kph": np.nan, "flat": False})
                pt_rows.append(row)
                continue
            k = _choose(pt, np.where(finite, speeds, np.inf), np.where(finite, fuels, np.inf), cur_v, settings)
            gain = fuel_cur - fuels[k]  # the point at its current value is the current schedule
            band = speeds[finite & (fuels <= np.min(fuels[finite]) + settings.flat_tol_g)]
            width = hi - lo if hi > lo else 0.0
            row.update({"best_kph": float(speeds[k]), "fuel_best_g": float(fuels[k]), "gain_g": float(gain),
                        "flat_lo_kph": float(band.min()), "flat_hi_kph": float(band.max()),
                        "flat": bool(width > 0 and band.max() - band.min() >= 0.5 * width)})
            pt_rows.append(row)
            new[pt], gains[pt] = float(speeds[k]), float(gain)
            max_gain = max(max_gain, gain)
        if max_gain < settings.converge_fuel_g:
            converged = True
            it_rows.append({"iteration": iteration, "fuel_g": fuel_cur, "max_gain_g": max_gain,
                            "max_change_kph": 0.0, "runs": evaluator.runs - runs0, "replaced": "none"})
            if progress:
                progress(f"iteration {iteration}: converged, no point saves {settings.converge_fuel_g} g")
            break
        candidate, fuel_new, step = _replace(current, fuel_cur, new, gains, fuels_of, p, settings)
        change = max(abs(candidate.speed(pt) - current.speed(pt)) for pt in points)
        it_rows.append({"iteration": iteration, "fuel_g": fuel_new, "max_gain_g": max_gain, "max_change_kph": change,
                        "runs": evaluator.runs - runs0, "replaced": step})
        if progress:
            progress(f"iteration {iteration}: {fuel_new:.2f} g (best single move {max_gain:.2f} g, "
                     f"largest change {change:.2f} km/h)")
        current, fuel_cur = candidate, fuel_new
        if fuel_new < best_fuel:
            best_sched, best_fuel = candidate, fuel_new
    return OptimizationResult(start=start, schedule=best_sched, fuel_start_g=fuel_start, fuel_g=best_fuel,
                              converged=converged, iterations=pd.DataFrame(it_rows), points=pd.DataFrame(pt_rows),
                              curves=pd.DataFrame(curve_rows), runs=evaluator.runs - runs0)


def _run_batch(fuels_of, current: Schedule, wanted: dict, evaluated: dict) -> None:
    """Evaluate every (point, speed) of ``wanted`` not yet in ``evaluated``, one point moved at a time."""
    jobs = [(pt, v) for pt, speeds in wanted.items() for v in speeds if v not in evaluated[pt]]
    fuels = fuels_of([current.with_speeds({pt: v}) for pt, v in jobs])
    for (pt, v), f in zip(jobs, fuels, strict=True):
        evaluated[pt][v] = f


def _ordered(sched: Schedule, p: SimParams, settings: OptimizerSettings) -> bool:
    for pt in sched.points():
        lo, hi = point_bounds(pt, sched, p, settings)
        if not lo - 1e-6 <= sched.speed(pt) <= hi + 1e-6:
            return False
    return True
