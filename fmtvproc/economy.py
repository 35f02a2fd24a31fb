"""Fuel economy per test and for the campaign (study §4.4 and §6.4).

Per test: fuel used [g] from the fuel-flow meter (LapDAQ, kg/h) and from the ECU's fuel rate (LFE, L/h x the
fuel's density), distance [km] from wheel speed, fuel economy [mi/gal] (US gallon). For the campaign: mean,
standard deviation (n - 1), coefficient of variation, Grubbs' two-sided outlier test, and the statistics without
the most extreme test (the study's "temporarily removed" 021709_0005: 6.38 mi/gal, 0.176, 2.76 %).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy.special import stdtrit

from fmtvproc.config.fuel import Fuel
from fmtvproc.constants import KGPH_S_PER_G
from fmtvproc.errors import InputDataError, NoResultError

GRUBBS_ALPHA = 0.05
#: the share of samples a channel may miss and still be integrated (bridged linearly); more is an error
MAX_MISSING = 0.05


def _channel(table: pd.DataFrame, column: str, t: np.ndarray, path) -> np.ndarray | None:
    """A channel to integrate: None when absent or empty, linear across short gaps (at most MAX_MISSING of the
    samples), an InputDataError when more is missing (a distance or fuel mass from half a channel is wrong)."""
    if column not in table:
        return None
    x = table[column].to_numpy(dtype=float)
    ok = np.isfinite(x)
    if not ok.any():
        return None
    if ok.all():
        return x
    if (~ok).mean() > MAX_MISSING:
        first = float(t[np.flatnonzero(~ok)[0]])
        raise InputDataError(f"{column} is missing in {100 * (~ok).mean():.0f} % of the samples (first at "
                             f"t = {first:.1f} s)", path=path,
                             hint=f"decode the whole test; at most {100 * MAX_MISSING:.0f} % may be bridged")
    return np.interp(t, t[ok], x[ok])


def economy_of_test(table: pd.DataFrame, fuel: Fuel, *, test_id: str, path=None) -> dict:
    """Fuel [g] (meter and ECU), distance [km] and mi/gal of one decoded test (trapezoidal integration)."""
    if "vehicle_speed_kph" not in table:
        raise InputDataError("no vehicle_speed_kph channel", path=path, hint="decode the test with its CAN log")
    t = table["time_s"].to_numpy(dtype=float)
    speed = _channel(table, "vehicle_speed_kph", t, path)
    if speed is None:
        raise InputDataError("vehicle_speed_kph holds no value", path=path, hint="decode the test with its CAN log")
    distance_km = float(np.trapezoid(speed, t) / 3600.0)
    out = {"test": test_id, "duration_s": float(t[-1] - t[0]), "distance_km": distance_km}
    meter = _channel(table, "fuel_flow_kgph", t, path)
    if meter is not None:
        out["fuel_meter_g"] = float(np.trapezoid(meter, t) / KGPH_S_PER_G)
    lph = _channel(table, "fuel_rate_lph", t, path)
    if lph is not None:
        out["fuel_ecu_g"] = float(np.trapezoid(lph, t) / KGPH_S_PER_G * fuel.density_kg_per_l)
    if "fuel_meter_g" not in out and "fuel_ecu_g" not in out:
        raise InputDataError("neither fuel_flow_kgph (meter) nor fuel_rate_lph (ECU) in the table", path=path,
                             hint="decode the test with its LapDAQ record or a log carrying LFE")
    fuel_g = out.get("fuel_meter_g", out.get("fuel_ecu_g"))
    out["fuel_g"] = fuel_g
    out["source"] = "meter" if "fuel_meter_g" in out else "ecu"
    out["fuel_economy_mpg"] = float(fuel.mpg(fuel_g, distance_km)) if fuel_g > 0 else math.nan
    return out


def grubbs(values: np.ndarray, alpha: float = GRUBBS_ALPHA) -> dict:
    """Grubbs' two-sided test for one outlier (ASTM E178): G = max|x - mean| / s against the critical value
    (n - 1)/sqrt(n) · sqrt(t² / (n - 2 + t²)), t the upper α/(2n) quantile of Student's t with n - 2 dof."""
    x = np.asarray(values, float)
    n = x.size
    if n < 3:
        return {"n": n, "statistic": math.nan, "critical": math.nan, "index": None, "outlier": False}
    s = x.std(ddof=1)
    i = int(np.argmax(np.abs(x - x.mean())))
    g = float(abs(x[i] - x.mean()) / s) if s > 0 else 0.0
    t = stdtrit(n - 2, 1 - alpha / (2 * n))  # the t quantile (scipy.stats.t.ppf calls it)
    critical = float((n - 1) / math.sqrt(n) * math.sqrt(t * t / (n - 2 + t * t)))
    return {"n": n, "statistic": g, "critical": critical, "index": i, "outlier": bool(g > critical), "alpha": alpha}


def describe(values) -> dict:
    x = np.asarray(values, float)
    mean = float(x.mean())
    std = float(x.std(ddof=1)) if x.size > 1 else math.nan
    return {"n": int(x.size), "mean_mpg": mean, "std_mpg": std, "cov_pct": 100.0 * std / mean,
            "min_mpg": float(x.min()), "max_mpg": float(x.max())}


def campaign_economy(rows: list[dict]) -> tuple[pd.DataFrame, dict]:
    """The per-test table and the campaign statistics with the outlier test and the leave-one-out figures."""
    if not rows:
        raise NoResultError("no drive-cycle test to evaluate", hint="decode the campaign's drive-cycle tests")
    table = pd.DataFrame(rows)
    mpg = table["fuel_economy_mpg"].to_numpy()
    summary = {"all": describe(mpg), "grubbs": grubbs(mpg)}
    g = summary["grubbs"]
    if g["index"] is not None:
        g["test"] = table["test"].iloc[g["index"]]
        summary["without_most_extreme"] = {"test": g["test"], **describe(np.delete(mpg, g["index"]))}
    return table, summary


def savings(base_fuel_g: float, new_fuel_g: float) -> dict:
    """A fuel saving in both bases: fuel-mass reduction [%] (the study's, Figure 44) and fuel-economy gain [%]."""
    return {"fuel_reduction_pct": 100.0 * (base_fuel_g - new_fuel_g) / base_fuel_g,
            "economy_gain_pct": 100.0 * (base_fuel_g / new_fuel_g - 1.0)}
