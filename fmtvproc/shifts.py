"""Speed-based shift schedule from requested-shift events (study §4.4 "Allison shift schedule", §6.2, App. 2).

A shift is *requested* where the selected gear (ETC2 SPN 524) changes and differs from the current gear (SPN 523);
the shift itself completes later. The decoded request appears some time L after the true one (the wait for the
next ETC2 broadcast, the time-base sample, the logger), so the speed read at the sample is v_true + L·a with a
the vehicle's acceleration there: a naive reading is biased high on hard upshifts and low on braked downshifts.
L is not assumed: one least-squares fit over all events, v = v0(pair) + L·a, gives each pair's speed at zero
acceleration v0 (the schedule's speed) and the common latency L. Per pair the mean (the study's estimate after
the correction), median, standard deviation and count are reported, and the corrected shift speed is regressed
on % torque and pedal to test whether the schedule is speed-based (study §4.4 step 5).

The gearbox's timing, for the simulator (:func:`shift_timing`; issue 18: a truck's shifts are not the model's
instant ones):

- *Decode lag.* Where the truck upshifts in lock-up while accelerating, the engine speed rises until the ratio
  starts to change and falls after: its peak (refined by a parabola through the samples beside it) is where the
  shift began. The decoded request's lag behind that peak, averaged over those events, is the part of L that the
  logging adds.
- *Delay* = L - the decode lag (>= 0): how long the gearbox waits past its schedule's speed before it shifts (a
  shift controller's hold, or its clutch fill). The model shifts that long after passing the speed.
- *Duration*: the mean time (less the highest and lowest tenth) from the decoded request to the current gear
  (SPN 523) reading the new gear: the current gear is the one engaged, so it changes when the shift is done
  (J1939-71). Both ends are decoded the same way, so the logging's lag cancels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from fmtvproc.config.shift_schedule import order_problems
from fmtvproc.errors import InputDataError, NoResultError

#: a load slope counts when significant at this level *and* it moves the shift speed by more than
LOAD_P_VALUE = 0.01
#: short names of the load variables in the output columns (tq: actual % torque SPN 513, app: pedal SPN 91)
LOAD_NAMES = {"engine_torque_pct": "tq", "accel_pedal_pct": "app"}
LOAD_EFFECT_KPH = 1.0
#: [km/h per s] an upshift's engine-speed peak is read only where the truck accelerates at least this hard (the
#: peak is then sharp: the engine speed rises with the vehicle before the shift and falls through it)
ONSET_MIN_ACCEL_KPH_PER_S = 3.6
#: [s] the peak is looked for this far before the decoded request
ONSET_WINDOW_S = 0.8
#: [s] a shift is done once the current gear reads the new one within this long after the request
COMPLETION_WINDOW_S = 3.0
#: a timing needs this many events; fewer leave the model's own
MIN_TIMING_EVENTS = 10


@dataclass(frozen=True)
class ShiftTiming:
    """The gearbox's shift timing from the data (module docstring): decode lag, delay and duration [s], with the
    number of events each rests on."""

    decode_lag_s: float
    delay_s: float
    duration_s: float
    onset_events: int
    completion_events: int

    def as_dict(self) -> dict:
        return {"decode_lag_s": self.decode_lag_s, "delay_s": self.delay_s, "duration_s": self.duration_s,
                "onset_events": self.onset_events, "completion_events": self.completion_events}


@dataclass(frozen=True)
class ShiftAnalysis:
    latency_s: float  # decoded request after the true one, estimated from the data
    events: pd.DataFrame  # one row per requested shift
    table: pd.DataFrame  # one row per gear pair: direction, from_gear, to_gear, speed statistics, load slopes
    skipped: tuple[str, ...]  # pairs of the gearbox with no event, e.g. "up 1-2"
    order_problems: tuple[str, ...]
    speed_based: bool
    timing: ShiftTiming | None = None  # None: too few events to read it (the model keeps its own)


def request_events(table: pd.DataFrame, *, test_id: str = "", n_gears: int | None = None, path=None) -> pd.DataFrame:
    """Requested shifts of one decoded test: time, direction, gears, speed and acceleration at the decoded request,
    torque and pedal; for the timing (module docstring) the decoded request's lag behind the engine-speed peak
    (``onset_lag_s``, upshifts in lock-up accelerating hard; NaN elsewhere) and the time until the current gear is
    the new one (``completion_s``; NaN if not within ``COMPLETION_WINDOW_S``)."""
    for col in ("gear_selected", "gear_current", "vehicle_speed_kph"):
        if col not in table:
            raise InputDataError(f"no {col} channel", path=path,
                                 hint="the shift schedule needs ETC2 (PGN 61445) selected/current gear and CCVS")
    t = table["time_s"].to_numpy()
    sel = table["gear_selected"].to_numpy(dtype=float)
    cur = table["gear_current"].to_numpy(dtype=float)
    speed = table["vehicle_speed_kph"].to_numpy()
    prev = np.roll(sel, 1)
    change = np.flatnonzero((sel != prev) & np.isfinite(sel) & np.isfinite(prev) & (sel != cur))
    change = change[change > 0]
    # neutral (0) and Park/unknown (missing) are not gears: a request from or to them is not a schedule event
    a, b = prev[change], sel[change]
    keep = (a >= 1) & (b >= 1) & (np.abs(b - a) == 1)
    if n_gears is not None:
        beyond = (a > n_gears) | (b > n_gears)
        if beyond[keep].any():
            i = int(np.flatnonzero(keep & beyond)[0])
            raise InputDataError(f"gear {int(max(a[i], b[i]))} at {t[change[i]]:.1f} s is beyond the transmission's "
                                 f"1..{n_gears}", path=path, hint="check the transmission config of the vehicle")
    change, a, b = change[keep], a[keep], b[keep]
    accel = np.gradient(speed, t)  # [km/h per s]
    out = pd.DataFrame({"test": test_id, "time_s": t[change], "direction": np.where(b > a, "up", "down"),
                        "from_gear": a.astype(int), "to_gear": b.astype(int), "raw_speed_kph": speed[change],
                        "accel_kph_per_s": accel[change]})
    for col in ("engine_torque_pct", "accel_pedal_pct"):
        out[col] = table[col].to_numpy()[change] if col in table else np.nan
    out["onset_lag_s"] = _onset_lags(table, change, b > a, accel[change])
    out["completion_s"] = _completions(t, cur, change, b)
    out = out[np.isfinite(out["raw_speed_kph"]) & np.isfinite(out["accel_kph_per_s"])]
    return out.reset_index(drop=True)


def _onset_lags(table: pd.DataFrame, change: np.ndarray, up: np.ndarray, accel: np.ndarray) -> np.ndarray:
    """Per request: its time less the engine-speed peak before it (a parabola through the peak and its neighbours), for
    upshifts from lock-up (where a lock-up channel is logged) accelerating hard; NaN elsewhere."""
    out = np.full(change.size, np.nan)
    if "engine_speed_rpm" not in table:
        return out
    t = table["time_s"].to_numpy(float)
    rpm = table["engine_speed_rpm"].to_numpy(float)
    lock = table["tc_lockup"].to_numpy(float) if "tc_lockup" in table else np.ones(t.size)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    if not dt > 0:
        return out
    back = int(round(ONSET_WINDOW_S / dt))
    for k, (i, is_up, a) in enumerate(zip(change, up, accel, strict=True)):
        if not is_up or not a >= ONSET_MIN_ACCEL_KPH_PER_S or i - back - 1 < 0 or i + 2 > t.size:
            continue
        w = slice(i - back, i + 2)
        # in lock-up up to the request (a gearbox may open the lock-up clutch through the shift itself)
        if not np.all(lock[i - back:i] >= 0.5) or not np.isfinite(rpm[i - back - 1:i + 2]).all():
            continue
        j = i - back + int(np.argmax(rpm[w]))
        if j <= i - back or j >= i + 1:  # the peak at the window's edge: no peak inside it
            continue
        # a parabola through the peak and its neighbours (the logged engine speed is a sampled, smoothed kink; on
        # the independent truck's tuning seeds the parabola's vertex is 0.015 s nearer the true start than the
        # intersection of the lines on either side)
        y0, y1, y2 = rpm[j - 1], rpm[j], rpm[j + 1]
        den = y0 - 2.0 * y1 + y2
        frac = 0.5 * (y0 - y2) / den if den < 0 else 0.0
        out[k] = t[i] - (t[j] + frac * dt)
    return out


def _completions(t: np.ndarray, cur: np.ndarray, change: np.ndarray, to_gear: np.ndarray) -> np.ndarray:
    """Per request: the time until the current gear reads the new one (NaN if not within the window)."""
    out = np.full(change.size, np.nan)
    for k, (i, g) in enumerate(zip(change, to_gear, strict=True)):
        stop = int(np.searchsorted(t, t[i] + COMPLETION_WINDOW_S, side="right"))
        hit = np.flatnonzero(cur[i:stop] == g)
        if hit.size:
            out[k] = t[i + hit[0]] - t[i]
    return out


def _trimmed_mean(x: np.ndarray, share: float = 0.1) -> float:
    """The mean of ``x`` without its lowest and highest ``share`` (a sample's time is a 10 Hz step: the mean of many
    is finer than any one, the trim keeps a shift held up by a kickdown or a stop out)."""
    lo, hi = np.quantile(x, [share, 1.0 - share])
    return float(np.mean(x[(x >= lo) & (x <= hi)]))


def shift_timing(events: pd.DataFrame, latency_s: float) -> ShiftTiming | None:
    """The gearbox's decode lag, delay and duration (module docstring) from request events with ``onset_lag_s``
    and ``completion_s``; None when fewer than ``MIN_TIMING_EVENTS`` events give either."""
    onset = events["onset_lag_s"].to_numpy(float) if "onset_lag_s" in events else np.array([])
    done = events["completion_s"].to_numpy(float) if "completion_s" in events else np.array([])
    onset, done = onset[np.isfinite(onset)], done[np.isfinite(done)]
    if onset.size < MIN_TIMING_EVENTS or done.size < MIN_TIMING_EVENTS:
        return None
    lag = float(np.mean(onset))
    return ShiftTiming(decode_lag_s=lag, delay_s=max(latency_s - lag, 0.0), duration_s=float(_trimmed_mean(done)),
                       onset_events=int(onset.size), completion_events=int(done.size))


def correct_latency(events: pd.DataFrame) -> tuple[pd.DataFrame, float]:
    """Fit v = v0(pair) + L·a over all events; return the events with ``speed_kph`` = raw - L·a, and L [s]."""
    pairs = events["direction"] + " " + events["from_gear"].astype(str) + "-" + events["to_gear"].astype(str)
    dummies = pd.get_dummies(pairs, dtype=float)
    design = np.column_stack([dummies.to_numpy(), events["accel_kph_per_s"].to_numpy()])
    if np.linalg.matrix_rank(design) < design.shape[1]:  # no spread in acceleration: no latency to estimate
        latency = 0.0
    else:
        coef, *_ = np.linalg.lstsq(design, events["raw_speed_kph"].to_numpy(), rcond=None)
        latency = float(coef[-1])
    out = events.copy()
    out["speed_kph"] = out["raw_speed_kph"] - latency * out["accel_kph_per_s"]
    return out, latency


def _load_regression(group: pd.DataFrame) -> dict:
    """Per load variable, a straight-line fit of the corrected shift speed on it: slope [km/h per %], p-value, and
    the effect [km/h] over its 10-90 % range in these events (one variable at a time: torque and pedal are nearly
    collinear at a shift, a joint fit would split one effect into two large opposite slopes)."""
    from statsmodels.regression.linear_model import OLS  # statsmodels and scipy.stats: for this fit only
    from statsmodels.tools.tools import add_constant

    out = {}
    for col in ("engine_torque_pct", "accel_pedal_pct"):
        x = group[col].to_numpy(dtype=float)
        if len(group) < 5 or not np.isfinite(x).all() or np.std(x) == 0:
            continue
        fit = OLS(group["speed_kph"].to_numpy(), add_constant(x)).fit()
        name = LOAD_NAMES[col]
        out[f"slope_{name}_kph_per_pct"] = float(fit.params[1])
        out[f"p_value_{name}"] = float(fit.pvalues[1])
        out[f"effect_{name}_kph"] = float(abs(fit.params[1]) * (np.quantile(x, 0.9) - np.quantile(x, 0.1)))
    return out


def analyse(events: pd.DataFrame, *, n_gears: int) -> ShiftAnalysis:
    """Per-pair statistics, skipped pairs, the order check of the extracted schedule and the load test."""
    if events.empty:
        raise NoResultError("no requested shift in the tests", hint="give drive-cycle tests in which the truck shifts")
    events, latency = correct_latency(events)
    rows = []
    for (direction, a, b), group in events.groupby(["direction", "from_gear", "to_gear"], sort=True):
        v = group["speed_kph"]
        rows.append({"direction": direction, "from_gear": int(a), "to_gear": int(b), "speed_kph": float(v.mean()),
                     "median_kph": float(v.median()), "std_kph": float(v.std(ddof=1)) if len(v) > 1 else np.nan,
                     "count": int(len(v)), **_load_regression(group)})
    table = pd.DataFrame(rows)
    present = {(r["direction"], r["from_gear"], r["to_gear"]) for r in rows}
    skipped = [f"up {g}-{g + 1}" for g in range(1, n_gears) if ("up", g, g + 1) not in present]
    skipped += [f"down {g + 1}-{g}" for g in range(1, n_gears) if ("down", g + 1, g) not in present]
    up = {(r["from_gear"], r["to_gear"]): r["speed_kph"] for r in rows if r["direction"] == "up"}
    down = {(r["from_gear"], r["to_gear"]): r["speed_kph"] for r in rows if r["direction"] == "down"}
    load_bound = []
    for name in LOAD_NAMES.values():
        if f"p_value_{name}" in table:
            sig = (table[f"p_value_{name}"] < LOAD_P_VALUE) & (table[f"effect_{name}_kph"] > LOAD_EFFECT_KPH)
            load_bound.append(sig.fillna(False))
    speed_based = not (load_bound and bool(np.logical_or.reduce([s.to_numpy() for s in load_bound]).any()))
    return ShiftAnalysis(latency_s=latency, events=events, table=table, skipped=tuple(skipped),
                         order_problems=tuple(order_problems(up, down)), speed_based=speed_based,
                         timing=shift_timing(events, latency))


def schedule_arrays(table: pd.DataFrame, n_gears: int) -> tuple[np.ndarray, np.ndarray]:
    """Up/down speed arrays in the simulator's form (index = gear shifted out of - 1; inf / -inf: no shift)."""
    up = np.full(n_gears, np.inf)
    down = np.full(n_gears, -np.inf)
    for r in table.itertuples():
        if r.direction == "up":
            up[r.from_gear - 1] = r.speed_kph
        else:
            down[r.from_gear - 1] = r.speed_kph
    return up, down


def gear_agreement(params, table: pd.DataFrame, up: np.ndarray, down: np.ndarray) -> tuple[pd.DataFrame, float]:
    """Drive a decoded test's measured speed kinematically with a schedule; the measured and simulated gear per
    sample and the share of moving samples on which they agree (issue 8: >= 95 %; study Figure 29)."""
    from fmtvproc.config.cycle import DriveCycle
    from fmtvproc.sim.simulate import simulate_cycle

    t = table.dropna(subset=["vehicle_speed_kph", "gear_selected"])
    cycle = DriveCycle(name="measured", time_s=t["time_s"].to_numpy() - t["time_s"].iloc[0],
                       speed_kph=t["vehicle_speed_kph"].to_numpy(), path=None)
    sim = simulate_cycle(params.with_(up_kph=up, down_kph=down), cycle, method="kinematic", dt_s=0.05).table
    n = min(len(sim), len(t))
    out = pd.DataFrame({"time_s": t["time_s"].to_numpy()[:n],
                        "vehicle_speed_kph": t["vehicle_speed_kph"].to_numpy()[:n],
                        "measured_gear": t["gear_selected"].to_numpy()[:n],
                        "simulated_gear": sim["gear_selected"].to_numpy()[:n]})
    moving = out["vehicle_speed_kph"] > 0.5
    agree = float(np.mean(out["measured_gear"][moving] == out["simulated_gear"][moving])) if moving.any() else 0.0
    return out, agree
