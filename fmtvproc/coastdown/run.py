"""One coast-down run from release to rest, prepared for the fit in the study's order (study §4.5):

1. outliers: samples whose deceleration lies more than ``outlier_sigma`` standard deviations from a smooth
   polynomial in speed (a 3-sigma rule on the speed trace itself removes nothing: speed is smooth);
2. a centred moving average of speed, relative wind and yaw (the centring compensates the (n − 1)/2-sample lag
   of the causal filter), deceleration from the filtered speed;
3. extreme points: |yaw| above the limit, relative wind below 5 km/h (or, as the named option ``difference``,
   |V_r − V| above 5 km/h), speed outside 15-90 km/h.

Speeds stay in km/h only in names that say so; the deceleration is in m/s².
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from fmtvproc.config.coastdown import CoastdownSettings
from fmtvproc.constants import KPH_PER_MPS
from fmtvproc.errors import InputDataError

REQUIRED = ("time_s", "vehicle_speed_kph")
WIND = ("wind_speed_rel_kph", "wind_yaw_deg")
WEATHER = ("ambient_temp_c", "baro_kpa")


@dataclass(frozen=True)
class Calibration:
    """Anemometer factors: indicated speed = speed_factor × free stream; indicated yaw = angle_factor × yaw +
    angle_offset_deg (SAE J2263 calibration; identity when not calibrated)."""

    speed_factor: float = 1.0
    angle_factor: float = 1.0
    angle_offset_deg: float = 0.0

    def free_stream(self, indicated_kph, indicated_yaw_deg) -> tuple[np.ndarray, np.ndarray]:
        """Free-stream relative wind [km/h] and yaw [deg] from the indicated ones."""
        speed = np.asarray(indicated_kph, float) / self.speed_factor
        yaw = (np.asarray(indicated_yaw_deg, float) - self.angle_offset_deg) / self.angle_factor
        return speed, yaw


@dataclass(frozen=True)
class RunInput:
    """A run as read from its file, with where it came from."""

    name: str  # file name, the study's column 1
    test: str
    run: int
    day: str  # ISO date (or the test id when the run carries no date)
    table: pd.DataFrame


@dataclass(frozen=True)
class PreparedRun:
    """A run after the filter chain; ``valid`` marks the points that enter the fit."""

    source: RunInput
    time_s: np.ndarray
    speed_raw_kph: np.ndarray
    speed_kph: np.ndarray  # filtered
    decel_mps2: np.ndarray  # −dV/dt of the filtered speed
    rel_wind_kph: np.ndarray  # free stream (calibrated), filtered
    yaw_deg: np.ndarray  # free stream (calibrated), filtered
    grade_pct: np.ndarray
    lap_distance_m: np.ndarray | None
    temp_c: float  # mean over the run
    baro_kpa: float
    outlier: np.ndarray
    valid: np.ndarray
    counts: dict = field(default_factory=dict)  # step -> points left
    notes: list = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1] - self.time_s[0])


def check_channels(table: pd.DataFrame, name: str) -> None:
    """Raise a clear error when a run lacks a channel the analysis needs."""
    missing = [c for c in REQUIRED + WIND + WEATHER if c not in table.columns]
    if not missing:
        return
    hints = []
    if set(missing) & set(WIND):
        hints.append("the wind channels come from the LapDAQ file: decode the test with its lapdaq entry")
    if set(missing) & set(WEATHER):
        hints.append("air temperature and pressure come from the weather file: give the test its weather entry")
    if set(missing) & set(REQUIRED):
        hints.append("a run needs time_s and vehicle_speed_kph")
    raise InputDataError(f"run lacks channel(s) {', '.join(missing)}", path=name, hint="; ".join(hints))


def _centred_mean(x: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average of odd length n (edges where the window does not fit are NaN)."""
    out = np.full(x.size, np.nan)
    if x.size < n:
        return out
    kernel = np.ones(n) / n
    half = n // 2
    out[half:x.size - half] = np.convolve(x, kernel, mode="valid")
    return out


def _fill(x: np.ndarray, bad: np.ndarray, t: np.ndarray) -> np.ndarray:
    good = ~bad
    if good.sum() < 2:
        return np.full_like(x, np.nan)
    return np.where(bad, np.interp(t, t[good], x[good]), x)


def prepare(run: RunInput, settings: CoastdownSettings, calibration: Calibration) -> PreparedRun:
    """The study's filter chain on one run (module docstring); nothing is fitted here."""
    tb = run.table
    check_channels(tb, run.name)
    t = tb["time_s"].to_numpy(float)
    v_kph = tb["vehicle_speed_kph"].to_numpy(float)
    vr_kph, yaw = calibration.free_stream(tb["wind_speed_rel_kph"].to_numpy(float), tb["wind_yaw_deg"].to_numpy(float))
    grade = tb["grade_pct"].to_numpy(float) if "grade_pct" in tb else np.zeros(t.size)
    notes = []
    if "grade_pct" not in tb:
        notes.append("no grade_pct channel: level road assumed")
    temp = tb["ambient_temp_c"].to_numpy(float)
    baro = tb["baro_kpa"].to_numpy(float)
    finite = np.isfinite(t) & np.isfinite(v_kph) & np.isfinite(vr_kph) & np.isfinite(yaw) & np.isfinite(grade)
    counts = {"samples": int(t.size), "finite": int(finite.sum())}
    if finite.sum() < t.size:
        first = float(t[np.flatnonzero(~finite)[0]]) if np.isfinite(t[np.flatnonzero(~finite)[0]]) else float("nan")
        notes.append(f"{int(t.size - finite.sum())} sample(s) with missing values (first at t = {first:.1f} s) "
                     "left out")
    if not (np.isfinite(temp).any() and np.isfinite(baro).any()):
        raise InputDataError("ambient_temp_c or baro_kpa has no value", path=run.name,
                             hint="decode the test with its weather file")
    if np.isfinite(t).sum() > 1 and (np.diff(t[np.isfinite(t)]) <= 0).any():
        raise InputDataError("time_s does not increase", path=run.name, hint="give the run as decode wrote it")
    outlier = np.zeros(t.size, bool)
    if finite.sum() >= max(settings.outlier_poly_degree + 2, 5):
        tf = t[finite]
        vf = v_kph[finite] / KPH_PER_MPS
        accel = np.gradient(vf, tf)
        poly = np.polynomial.Polynomial.fit(vf, accel, settings.outlier_poly_degree)
        resid = accel - poly(vf)
        sd = float(np.std(resid))
        if sd > 0:
            outlier[np.flatnonzero(finite)] = np.abs(resid - resid.mean()) > settings.outlier_sigma * sd
    bad = ~finite | outlier
    counts["after outliers"] = int((~bad).sum())
    n = max(int(round(settings.moving_average_s / _step(t))), 1)
    n += 1 - n % 2  # odd: the centred window compensates the filter's lag exactly
    v_f = _centred_mean(_fill(v_kph, bad, t), n)
    vr_f = _centred_mean(_fill(vr_kph, bad, t), n)
    rad = np.radians(_fill(yaw, bad, t))
    yaw_f = np.degrees(np.arctan2(_centred_mean(np.sin(rad), n), _centred_mean(np.cos(rad), n)))  # on the circle
    decel = -np.gradient(v_f / KPH_PER_MPS, t) if t.size > 1 else np.full(t.size, np.nan)
    valid = ~bad & np.isfinite(v_f) & np.isfinite(decel) & np.isfinite(vr_f) & np.isfinite(yaw_f)
    counts["after filter edges"] = int(valid.sum())
    with np.errstate(invalid="ignore"):
        valid &= np.abs(yaw_f) <= settings.yaw_max_deg
        counts["after yaw"] = int(valid.sum())
        if settings.rel_wind_rule == "min_speed":
            valid &= vr_f >= settings.rel_wind_min_kph
        else:
            valid &= np.abs(vr_f - v_f) <= settings.rel_wind_difference_max_kph
        counts["after relative wind"] = int(valid.sum())
        valid &= (v_f >= settings.speed_min_kph) & (v_f <= settings.speed_max_kph)
        counts["after speed window"] = int(valid.sum())
    lap = tb["lap_distance_m"].to_numpy(float) if "lap_distance_m" in tb else None
    return PreparedRun(source=run, time_s=t, speed_raw_kph=v_kph, speed_kph=v_f, decel_mps2=decel, rel_wind_kph=vr_f,
                       yaw_deg=yaw_f, grade_pct=grade, lap_distance_m=lap, temp_c=float(np.nanmean(temp)),
                       baro_kpa=float(np.nanmean(baro)), outlier=outlier, valid=valid, counts=counts, notes=notes)


def _step(t: np.ndarray) -> float:
    d = np.diff(t[np.isfinite(t)])
    return float(np.median(d)) if d.size else 0.1
