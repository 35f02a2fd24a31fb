"""Speed-based shift schedule from requested-shift events (study §4.4 "Allison shift schedule", §6.2, App. 2).

A shift is *requested* where the selected gear (ETC2 SPN 524) changes and differs from the current gear (SPN 523);
the shift itself completes later. The decoded request appears some time L after the true one (the wait for the
next ETC2 broadcast, the time-base sample, the logger), so the speed read at the sample is v_true + L·a with a
the vehicle's acceleration there: a naive reading is biased high on hard upshifts and low on braked downshifts.
L is not assumed: one least-squares fit over all events, v = v0(pair) + L·a, gives each pair's speed at zero
acceleration v0 (the schedule's speed) and the common latency L. Per pair the mean (the study's estimate after
the correction), median, standard deviation and count are reported, and the corrected shift speed is regressed
on % torque and pedal to test whether the schedule is speed-based (study §4.4 step 5).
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


@dataclass(frozen=True)
class ShiftAnalysis:
    latency_s: float  # decoded request after the true one, estimated from the data
    events: pd.DataFrame  # one row per requested shift
    table: pd.DataFrame  # one row per gear pair: direction, from_gear, to_gear, speed statistics, load slopes
    skipped: tuple[str, ...]  # pairs of the gearbox with no event, e.g. "up 1-2"
    order_problems: tuple[str, ...]
    speed_based: bool


def request_events(table: pd.DataFrame, *, test_id: str = "", n_gears: int | None = None, path=None) -> pd.DataFrame:
    """Requested shifts of one decoded test: time, direction, gears, speed and acceleration at the decoded request,
    torque and pedal."""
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
    out = out[np.isfinite(out["raw_speed_kph"]) & np.isfinite(out["accel_kph_per_s"])]
    return out.reset_index(drop=True)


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
                         order_problems=tuple(order_problems(up, down)), speed_based=speed_based)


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
