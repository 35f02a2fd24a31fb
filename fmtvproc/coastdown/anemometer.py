"""On-board anemometer calibration (SAE J2263; study §4.3, §4.5).

The wind sensor sits in the flow field the truck disturbs: it reads indicated = k_s · V_r for the relative air
speed and Y_ind = k_a · Y + b for the yaw. The free-stream relative wind of a sample follows from the vehicle
speed V, its heading h on the track (from lap distance) and the day's wind, blowing from φ with speed W:

    u = V + W cos(φ − h)   (head-wind component),   v = W sin(φ − h)   (cross component),
    V_r = √(u² + v²),   Y = atan2(v, u).

One least-squares fit estimates k_s, k_a, b (properties of the installation) and one wind vector per day, on
every sample driven at or above ``calibration_speed_min_kph``. The data are the coasts, and when the stage is
given the whole decoded tests ("sessions"), also the legs between them: preconditioning, return drives and the
curves. Opposite directions separate k_s from the along-track wind. On the straights the cross wind enters the
yaw only through the product k_a · W sin(φ − h), so the straights alone cannot separate k_a from the cross wind.
In the curves the heading sweeps through 180°, and the speed channel then reads the cross wind as well. The
station's vector mean is a prior on the cross-track component, with spread ``station_wind_sd_mps``. Without
curves and without a station wind the angle factor is not calibrated (it is kept at 1, and the notes say so).

What limits k_a is the gusts. The wind the truck meets differs from one vector per day by gusts of about 30 %
of the mean, and that difference can only be averaged down over the session's independent stretches.
Standard errors are therefore cluster-robust (sandwich) over blocks of ``calibration_block_s``, several gust
correlation times long. Each channel's weight is deflated by its AR(1) effective-sample factor (1 − ρ₁)/(1 + ρ₁),
so that the prior is not swamped by a false sample count.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from fmtvproc.coastdown.run import Calibration, RunInput
from fmtvproc.config.coastdown import CoastdownSettings
from fmtvproc.config.track import Track
from fmtvproc.constants import KPH_PER_MPS
from fmtvproc.errors import InputDataError, NoResultError

HEADING_BIN_DEG = 45.0  # heading coverage is counted in bins of this width, centred on 0, 45, ... deg
MIN_BIN_POINTS = 50  # 5 s of 10 Hz data: a heading bin with fewer points does not count as covered
SWEEP_OFF_AXIS_DEG = 30.0  # samples this far off the straights' axis are "curves": they observe the cross wind
MIN_SWEEP_POINTS = 200  # per day, the curve samples needed to take the cross wind from the data
#: [m/s] how far the wind fitted along the straights may differ from the station's (gusts, the station standing
#: apart) before it is reported, unless its own uncertainty is larger
ALONG_WIND_TOLERANCE_MPS = 1.0
#: angle factors a vane in a truck's flow field can have: its flow turns the wind's angle, it does not reverse it
#: (a negative factor) or scale it several-fold; outside this range the headings the fit was given are suspect
ANGLE_FACTOR_PLAUSIBLE = (0.3, 3.0)
TRIM_SD = 5.0  # samples whose residual lies beyond this many robust SDs (1.4826 MAD) are gross errors


@dataclass(frozen=True)
class DayWind:
    day: str
    wind_speed_mps: float  # fitted mean wind met on the samples
    wind_from_deg: float  # track frame: 0 = from straight ahead on A->B
    station_wind_speed_mps: float  # station vector mean (NaN when the data carry no station wind)
    station_wind_from_deg: float
    n_points: int
    points_per_heading: dict  # heading bin centre [deg] -> samples
    sweep_points: int  # samples off the straights' axis (curves)


@dataclass(frozen=True)
class CalibrationResult:
    calibration: Calibration
    speed_factor_se: float
    angle_factor_se: float
    angle_offset_se_deg: float
    angle_calibrated: bool
    days: list[DayWind]
    n_points: int
    n_blocks: int
    data: str  # "sessions" (whole decoded tests) or "runs" (the coasts only)
    notes: list = field(default_factory=list)


def _samples(item: RunInput, track: Track, settings: CoastdownSettings) -> dict | None:
    tb = item.table
    if "lap_distance_m" not in tb:
        raise InputDataError("no lap_distance_m, which the anemometer calibration needs for the heading",
                             path=item.name, hint="decode the test with its LapDAQ file, or set calibrate = false")
    v = tb["vehicle_speed_kph"].to_numpy(float)
    s = tb["wind_speed_rel_kph"].to_numpy(float)
    y = tb["wind_yaw_deg"].to_numpy(float)
    lap = tb["lap_distance_m"].to_numpy(float)
    t = tb["time_s"].to_numpy(float)
    ok = (np.isfinite(v) & np.isfinite(s) & np.isfinite(y) & np.isfinite(lap) & np.isfinite(t) & (s > 0)
          & (v >= settings.calibration_speed_min_kph) & (np.abs(y) < 90.0))
    if ok.sum() < 10:
        return None
    out = {"v": v[ok] / KPH_PER_MPS, "s": s[ok] / KPH_PER_MPS, "y": y[ok], "h": np.radians(track.heading_deg(lap[ok])),
           "block": np.floor((t[ok] - t[ok][0]) / settings.calibration_block_s).astype(np.int64)}
    if {"station_wind_speed_mps", "station_wind_dir_deg"} <= set(tb.columns):
        ws = tb["station_wind_speed_mps"].to_numpy(float)
        wd = np.radians(tb["station_wind_dir_deg"].to_numpy(float) - track.ab_compass_heading_deg)
        good = np.isfinite(ws) & np.isfinite(wd)
        if good.any():
            out["station"] = (ws[good] * np.sin(wd[good]), ws[good] * np.cos(wd[good]))
    return out


def _ar1_factor(r: np.ndarray, breaks: np.ndarray) -> float:
    """(1 − ρ₁)/(1 + ρ₁) of residuals r, lag-1 pairs not spanning a break between inputs."""
    a, b = r[:-1][~breaks], r[1:][~breaks]
    if a.size < 3 or np.std(a) == 0 or np.std(b) == 0:
        return 1.0
    rho = float(np.clip(np.corrcoef(a, b)[0, 1], 0.0, 0.999))
    return (1.0 - rho) / (1.0 + rho)


def _coverage(h: np.ndarray) -> tuple[dict, float, int]:
    """Samples per heading bin, the straights' axis [rad] (axial mean: A->B and C->D count alike) and the number
    of samples off that axis."""
    deg = np.degrees(h) % 360.0
    bins = np.round(deg / HEADING_BIN_DEG).astype(int) % int(round(360.0 / HEADING_BIN_DEG))
    counts = {f"{int(b * HEADING_BIN_DEG)}": int(n) for b, n in zip(*np.unique(bins, return_counts=True),
                                                                     strict=True)}
    axis = 0.5 * float(np.angle(np.mean(np.exp(2j * h))))
    off = np.abs(np.angle(np.exp(2j * (h - axis)))) / 2.0  # 0 .. pi/2 from the axis, either direction
    return counts, axis, int((off >= np.radians(SWEEP_OFF_AXIS_DEG)).sum())


def _opposite(counts: dict) -> bool:
    n = int(round(360.0 / HEADING_BIN_DEG))
    covered = {int(k) // int(HEADING_BIN_DEG) for k, c in counts.items() if c >= MIN_BIN_POINTS}
    return any((b + n // 2) % n in covered for b in covered)


@dataclass(frozen=True)
class _Fit:
    """What the calibration's model and its derivatives need of the pooled samples (``calibrate``)."""

    v_mps: np.ndarray  # the vehicle's speed
    sin_h: np.ndarray  # of its heading
    cos_h: np.ndarray
    day_index: np.ndarray  # each sample's day
    nd: int  # days
    angle: bool  # the angle factor is fitted
    prior: list  # days whose station wind is a prior on the cross-track wind
    cross: np.ndarray  # per day, the (east, north) unit vector across the straights
    onehot: np.ndarray  # sample x day
    station_wind_sd_mps: float


def _unpack(x: np.ndarray, g: _Fit):
    """(k_s, k_a, b, the (east, north) wind per day) from the fit's vector."""
    ks, b = x[0], x[1]
    ka = x[2] if g.angle else 1.0
    w = x[3:].reshape(g.nd, 2) if g.angle else x[2:].reshape(g.nd, 2)
    return ks, ka, b, w


def _predict(x: np.ndarray, g: _Fit):
    """The anemometer's speed [m/s] and yaw [deg] the fit's vector predicts."""
    ks, ka, b, w = _unpack(x, g)
    we, wn = w[g.day_index, 0], w[g.day_index, 1]
    u = g.v_mps + wn * g.cos_h + we * g.sin_h
    vv = we * g.cos_h - wn * g.sin_h
    return ks * np.hypot(u, vv), ka * np.degrees(np.arctan2(vv, u)) + b


def _jacobian(x: np.ndarray, g: _Fit, weight: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Analytic derivatives of the calibration's residuals: columns k_s, b, (k_a), then (east, north) wind per
    day; rows the speed residuals, the yaw residuals, then the station's priors."""
    ks, ka, _, w = _unpack(x, g)
    we, wn = w[g.day_index, 0], w[g.day_index, 1]
    cos_h, sin_h, onehot, nd = g.cos_h, g.sin_h, g.onehot, g.nd
    u = g.v_mps + wn * cos_h + we * sin_h
    vv = we * cos_h - wn * sin_h
    rr = np.maximum(np.hypot(u, vv), 1e-9)
    ws, wy = weight[0] * keep, weight[1] * keep
    deg = np.degrees(1.0)
    # d|V_r|/d(we, wn) and dY/d(we, wn) through u and vv
    dr_we, dr_wn = (u * sin_h + vv * cos_h) / rr, (u * cos_h - vv * sin_h) / rr
    dy_we, dy_wn = (u * cos_h - vv * sin_h) / rr**2, (-u * sin_h - vv * cos_h) / rr**2
    cols_s = [-rr * ws, np.zeros_like(rr)]
    cols_y = [np.zeros_like(rr), -wy]
    if g.angle:
        cols_s.append(np.zeros_like(rr))
        cols_y.append(-deg * np.arctan2(vv, u) * wy)
    top = np.column_stack(cols_s)
    bottom = np.column_stack(cols_y)
    wind_s = np.empty((rr.size, 2 * nd))
    wind_y = np.empty((rr.size, 2 * nd))
    wind_s[:, 0::2] = onehot * (-ks * dr_we * ws)[:, None]
    wind_s[:, 1::2] = onehot * (-ks * dr_wn * ws)[:, None]
    wind_y[:, 0::2] = onehot * (-ka * deg * dy_we * wy)[:, None]
    wind_y[:, 1::2] = onehot * (-ka * deg * dy_wn * wy)[:, None]
    rows = [np.hstack([top, wind_s]), np.hstack([bottom, wind_y])]
    if g.prior:
        jp = np.zeros((len(g.prior), x.size))
        first = 3 if g.angle else 2
        for row, i in enumerate(g.prior):
            jp[row, first + 2 * i] = g.cross[i, 0] / g.station_wind_sd_mps
            jp[row, first + 2 * i + 1] = g.cross[i, 1] / g.station_wind_sd_mps
        rows.append(jp)
    return np.vstack(rows)


def _pooled(items: list[RunInput], track: Track, settings: CoastdownSettings, data: str) -> tuple:
    """The calibration's samples of every input pooled: (the days, each day's inputs' samples, the samples
    concatenated (``v``, ``s``, ``y``, ``h``), each sample's day, where one input ends and the next begins, the
    blocks numbered over all inputs so that an input's blocks never merge with another's)."""
    per_day: dict[str, list[dict]] = {}
    for item in items:
        smp = _samples(item, track, settings)
        if smp is not None:
            per_day.setdefault(item.day, []).append(smp)
    if not per_day:
        raise NoResultError(f"no {data[:-1]} has anemometer readings at or above "
                            f"{settings.calibration_speed_min_kph:g} km/h",
                            hint="check the wind channels, or set calibrate = false")
    days = sorted(per_day)
    parts = [s for d in days for s in per_day[d]]
    cat = {k: np.concatenate([s[k] for s in parts]) for k in ("v", "s", "y", "h")}
    day_index = np.concatenate([np.full(s["v"].size, i) for i, d in enumerate(days) for s in per_day[d]])
    source = np.concatenate([np.full(s["v"].size, j) for j, s in enumerate(parts)])
    breaks = np.diff(source) != 0
    offsets = np.cumsum([0] + [int(s["block"].max()) + 1 for s in parts[:-1]])
    block = np.concatenate([s["block"] + o for s, o in zip(parts, offsets, strict=True)])
    return days, per_day, cat, day_index, breaks, block


def _day_coverage(days: list[str], cat: dict, day_index: np.ndarray, settings: CoastdownSettings) -> dict:
    """Per day, the samples per heading, the straights' axis and the points on the curves; a day without data
    in opposite directions is refused."""
    coverage = {}
    for i, d in enumerate(days):
        counts, axis, sweep = _coverage(cat["h"][day_index == i])
        if not _opposite(counts):
            raise NoResultError(f"day {d}: the anemometer calibration needs data in opposite directions; the "
                                f"samples at or above {settings.calibration_speed_min_kph:g} km/h cover headings "
                                f"{', '.join(sorted(counts, key=int))} deg only",
                                hint="add runs from the other straight, or set calibrate = false")
        coverage[d] = (counts, axis, sweep)
    return coverage


def _day_winds(days: list[str], w: np.ndarray, se_wind: np.ndarray, station: list, axis: np.ndarray,
               coverage: dict, day_index: np.ndarray, notes: list[str]) -> list[DayWind]:
    """Each day's fitted wind beside the station's; a day whose wind along the straights disagrees with the
    station's beyond its uncertainty gets a note (``se_wind``: the (east, north) standard errors per day)."""
    day_out = []
    for i, d in enumerate(days):
        st = station[i]
        if st is not None:  # the along-track wind is the data's own: it must agree with the station's
            along = np.array([np.sin(axis[i]), np.cos(axis[i])])
            diff = float((w[i] - np.asarray(st)) @ along)
            se_along = float(np.hypot(se_wind[2 * i] * along[0], se_wind[2 * i + 1] * along[1]))
            allowed = max(3.0 * se_along, ALONG_WIND_TOLERANCE_MPS)
            if abs(diff) > allowed:
                notes.append(f"day {d}: the wind fitted along the straights differs from the station's by "
                             f"{diff:+.2f} m/s (more than {allowed:.2f} m/s): check the track's lap_direction "
                             "and ab_compass_heading_deg, and that the station stands by the track")
        counts, _, sweep = coverage[d]
        day_out.append(DayWind(day=d, wind_speed_mps=float(np.hypot(*w[i])),
                               wind_from_deg=float(np.degrees(np.arctan2(*w[i])) % 360),
                               station_wind_speed_mps=float(np.hypot(*st)) if st else float("nan"),
                               station_wind_from_deg=float(np.degrees(np.arctan2(*st)) % 360) if st else float("nan"),
                               n_points=int((day_index == i).sum()), points_per_heading=counts, sweep_points=sweep))
    return day_out


def calibrate(runs: list[RunInput], track: Track, settings: CoastdownSettings,
              sessions: list[RunInput] | None = None) -> CalibrationResult:
    """Fit k_s, k_a, b and each day's wind (module docstring) on the sessions when given, else on the runs."""
    items, data = (sessions, "sessions") if sessions else (runs, "runs")
    days, per_day, cat, day_index, breaks, block = _pooled(items, track, settings, data)
    coverage = _day_coverage(days, cat, day_index, settings)
    station = []
    for d in days:
        got = [s["station"] for s in per_day[d] if "station" in s]
        station.append((float(np.mean(np.concatenate([p[0] for p in got]))),
                        float(np.mean(np.concatenate([p[1] for p in got])))) if got else None)
    have_station = all(st is not None for st in station)
    swept = all(coverage[d][2] >= MIN_SWEEP_POINTS for d in days)
    angle = have_station or swept
    notes = []
    if not angle:
        notes.append("no curve data and no station wind: the angle factor is not calibrated (kept 1.0); give the "
                     "whole decoded tests, or decode with the weather file, to calibrate it")
    nd = len(days)
    axis = np.array([coverage[d][1] for d in days])
    cross = np.stack([np.cos(axis), -np.sin(axis)], axis=1)  # (east, north) unit vector across the straights
    sin_h, cos_h = np.sin(cat["h"]), np.cos(cat["h"])
    prior = [i for i, st in enumerate(station) if st is not None] if angle else []

    g = _Fit(v_mps=cat["v"], sin_h=sin_h, cos_h=cos_h, day_index=day_index, nd=nd, angle=angle, prior=prior,
             cross=cross, onehot=(day_index[:, None] == np.arange(nd)[None, :]).astype(float),
             station_wind_sd_mps=settings.station_wind_sd_mps)

    weight = np.array([1.0, 1.0])  # 1/residual scale (speed [m/s], yaw [deg]) x sqrt(deflation), set below
    keep = np.ones(cat["v"].size)  # 0 for samples trimmed as gross errors (a stuck vane, a wrong run)

    def residuals(x):
        ps, py = _predict(x, g)
        r = [(cat["s"] - ps) * weight[0] * keep, (cat["y"] - py) * weight[1] * keep]
        if prior:  # the cross-track wind from the station; the along-track wind is the data's own
            _, _, _, w = _unpack(x, g)
            dw = w[prior] - np.array([station[i] for i in prior])
            r.append((dw[:, 0] * cross[prior, 0] + dw[:, 1] * cross[prior, 1]) / settings.station_wind_sd_mps)
        return np.concatenate(r)

    def jacobian(x):
        return _jacobian(x, g, weight, keep)

    x0 = np.concatenate(([1.0, 0.0], [1.0] if angle else [],
                         np.ravel([st if st is not None else (0.0, 0.0) for st in station])))
    for rounds_left in (2, 1, 0):  # unit weights first; then trim gross errors, weigh by scale and autocorrelation
        sol = least_squares(residuals, x0, jac=jacobian)
        if not rounds_left:
            break
        x0 = sol.x
        ps, py = _predict(sol.x, g)
        rs, ry = cat["s"] - ps, cat["y"] - py
        robust = [1.4826 * float(np.median(np.abs(r - np.median(r)))) for r in (rs, ry)]
        keep = ((np.abs(rs - np.median(rs)) <= TRIM_SD * max(robust[0], 1e-6))
                & (np.abs(ry - np.median(ry)) <= TRIM_SD * max(robust[1], 1e-6))).astype(float)
        k = keep > 0
        scale = np.array([max(float(np.std(rs[k])), 1e-6), max(float(np.std(ry[k])), 1e-6)])
        defl = np.array([_ar1_factor(np.where(k, rs, 0.0), breaks), _ar1_factor(np.where(k, ry, 0.0), breaks)])
        weight = np.sqrt(defl) / scale
    trimmed = int((keep == 0).sum())
    if trimmed:
        notes.append(f"anemometer calibration: {trimmed} of {keep.size} samples beyond {TRIM_SD:g} robust standard "
                     "deviations of its fit left out")
    se = _cluster_se(sol.jac, sol.fun, block, cat["v"].size)
    ks, ka, b, w = _unpack(sol.x, g)
    first = 3 if angle else 2
    if angle and not ANGLE_FACTOR_PLAUSIBLE[0] <= ka <= ANGLE_FACTOR_PLAUSIBLE[1]:
        notes.append(f"the anemometer angle factor came out {ka:.4g} ± {se[2]:.2g}, outside "
                     f"{ANGLE_FACTOR_PLAUSIBLE[0]:g}-{ANGLE_FACTOR_PLAUSIBLE[1]:g}, which no vane gives: the headings "
                     "are likely wrong; check the track's [layout] lap_direction and ab_compass_heading_deg")
    day_out = _day_winds(days, w, se[first:], station, axis, coverage, day_index, notes)
    return CalibrationResult(calibration=Calibration(float(ks), float(ka), float(b)), speed_factor_se=float(se[0]),
                             angle_factor_se=float(se[2]) if angle else float("nan"),
                             angle_offset_se_deg=float(se[1]), angle_calibrated=angle, days=day_out,
                             n_points=int(cat["v"].size) - trimmed, n_blocks=int(np.unique(block).size), data=data,
                             notes=notes)


def _cluster_se(jac: np.ndarray, fun: np.ndarray, block: np.ndarray, n: int) -> np.ndarray:
    """Cluster-robust (sandwich) standard errors of a weighted least-squares fit whose first 2n residuals are
    the speed and yaw channels of n samples in ``block`` clusters and whose remaining ones are priors of unit
    variance: (J'J)⁻¹ (Σ_c g_c g_c' · G/(G − 1) + J_p'J_p) (J'J)⁻¹ with g_c the cluster's score J_c' r_c."""
    try:
        bread = np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        return np.full(jac.shape[1], np.nan)
    data_rows = np.concatenate([block, block])
    scores = jac[: 2 * n] * fun[: 2 * n, None]
    _, inverse = np.unique(data_rows, return_inverse=True)
    g = np.zeros((int(inverse.max()) + 1, jac.shape[1]))
    np.add.at(g, inverse, scores)
    n_clusters = g.shape[0]
    meat = g.T @ g * (n_clusters / max(n_clusters - 1, 1))
    jp = jac[2 * n:]
    meat = meat + jp.T @ jp
    cov = bread @ meat @ bread
    return np.sqrt(np.clip(np.diag(cov), 0.0, None))
