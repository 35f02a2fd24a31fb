"""The torque converter and the driveline from a campaign's drive-cycle tests (issue 22; study §5.2.2, Figure 20).

The study took its converter curve from "typical characteristics" (§5.2.2: Figure 20 is an approximate curve,
not tabulated), and the configs assume one. The campaign's own data hold the converter wherever the truck ran
unlocked: engine speed and torque, gear, lock-up state and vehicle speed at every launch and at every stand in
drive. This module reads them back.

Per 10 Hz sample in converter mode (lock-up off, in a gear held for ``SHIFT_GUARD_S`` either side, not within
``LOCKUP_GUARD_S`` before the lock-up engages, whose clutch slips):

- speed ratio SR = N_turbine / N_engine, the turbine speed from the vehicle speed through the wheel radius, the
  axle and the gear's ratio (wheel slip neglected);
- pump torque T_p = T_engine - J_engine dω/dt - T_parasitic: the engine's net torque as broadcast (SPN 513 - SPN
  514, of the reference torque), less what accelerates the engine, less the accessories' load. That load is read
  where the engine idles in neutral (any test of the campaign, coast-downs included: there the net torque is the
  accessories' alone) and carried to other speeds as a constant power; a campaign without neutral idle gets none,
  and says so (an accessory then reads as converter load: K at stall low by about half its share of the pump
  torque);
- capacity factor K = N_engine / √T_p [rpm/√(N·m)] (moving with the pedal pressed, or standing in drive, SR = 0);
- torque ratio TR = T_turbine / T_p, moving with the pedal pressed (no service brake), the turbine torque from
  the wheel force: (M_out + J_gearbox (i/r)²) a + road load + M g grade (the road taken as level unless the caller
  gives a grade, :func:`prepare`), through the gear and the axle with their efficiencies (the configs'); never
  below 1 in the curve (the stator freewheels above the coupling point). M_out, the output mass, comes from the
  campaign too (:func:`locked_mass`): the regression of the engine's wheel force on the acceleration in locked
  gears, so a payload the configs do not know does not turn into torque ratio.

The curve (:func:`fit_curve`) is a local linear regression at each node of ``SR_GRID`` (triangular kernel of
half-width ``BANDWIDTH_SR``, samples weighted by their pump torque, which makes it a ratio estimator: K and TR of
the summed torques), its standard error from a bootstrap over the events (a launch or a stand is one event:
samples within an event are not independent). A node is ``covered`` when at least ``MIN_NODE_SAMPLES`` samples
of ``MIN_NODE_EVENTS`` events lie within half a grid step of it; elsewhere the value is the configs' curve
scaled to meet the nearest covered node (``source`` says which), never an extrapolation of the fit.

The lock-up (:func:`lockup_speeds`): per gear, the vehicle speed where the lock-up clutch starts to engage, read as
the engine's last speed peak before the lock-up flag (the clutch pulls the engine down to the turbine), the flag's
own speed beside it. The driveline (:func:`steady_efficiency`): the efficiency that steady locked driving implies
(road load and grade over the engine's wheel-side force), per gear, against the configs' — a comparison; the model
keeps the configs' efficiencies.

Pure computation: tables and numbers in, tables out; no files, no printing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from fmtvproc.constants import KPH_PER_MPS
from fmtvproc.errors import NoResultError

#: [-] speed-ratio nodes of the fitted curve (the configs' curve ends at 0.98)
SR_GRID = np.round(np.concatenate((np.arange(0.0, 0.951, 0.05), [0.98])), 3)
#: [-] half-width of the triangular kernel of the local fit (1.5 grid steps: every sample informs two nodes)
BANDWIDTH_SR = 0.075
#: [-] a node is covered by the samples within half a grid step of it
COVER_HALF_WIDTH_SR = 0.025
MIN_NODE_SAMPLES = 10
MIN_NODE_EVENTS = 3
#: [s] samples this close before the lock-up flag are left out: the lock-up clutch slips while it engages (0.3 s in
#: the simulator, 0.3-0.6 s on the independent truck; a real lock-up clutch takes up to about a second)
LOCKUP_GUARD_S = 1.0
#: [s] the gear must be held this long either side of a sample (a shift's inertia and torque management)
SHIFT_GUARD_S = 1.0
#: [N·m] below this pump torque K = N/√T is dominated by the torque's resolution (1 % of the reference torque)
MIN_PUMP_TORQUE_NM = 50.0
#: [-] quasi-steady samples only: the engine's inertia torque at most this share of its torque (a fast run-up of the
#: engine is differenced from 10 Hz samples, and a torque broadcast a few ms off its speed would enter K and TR)
MAX_INERTIA_SHARE = 0.15
#: [%] the pedal counts as pressed (and the service brake as released) above this
MIN_PEDAL_PCT = 1.0
#: [km/h] moving above this; standing below ``STANDING_KPH``
MIN_MOVING_KPH = 0.5
STANDING_KPH = 0.05
#: [rad/s²] a stand counts for K only while the engine's speed is this steady
STANDING_MAX_ACCEL_RAD_S2 = 2.0
#: [s] window of the derivative of speeds (Savitzky-Golay, second order): 0.3 s, three 10 Hz samples (a central
#: difference); five samples (0.5 s) smear the engine's run-up at a launch and bias K and TR by up to 15 %
DERIVATIVE_WINDOW_S = 0.3
#: bootstrap resamples of the events for the curve's standard errors
BOOTSTRAP = 400
#: [-] standard deviation of the configs' driveline efficiency (as ``sim.assumptions.GEAR_EFFICIENCY_SD``: the
#: published efficiencies' systematic error); the torque ratio is read through it
EFFICIENCY_SD = 0.01
#: neutral-idle samples needed before their torque is taken as the accessories' load (10 s at 10 Hz)
MIN_NEUTRAL_SAMPLES = 100
#: [-] the climb the stage does not know (it takes the road as level, ``prepare``): σ of 1:400, the oval's curves
#: as the gap stage measures them (docs/gap.md: 1:347 on the sample's tuning seed, the independent truck's 1:380-460)
GRADE_SD = 0.0025
#: [s] the lock-up's engagement is looked for this long before the flag
LOCKUP_SEARCH_S = 1.5
#: [km/h], [%] locked samples for the output mass: moving above this, pedal above this
MASS_MIN_KPH = 5.0
MASS_MIN_PEDAL_PCT = 5.0
#: [km/h], [m/s²] steady driving for the implied efficiency
STEADY_MIN_KPH = 20.0
STEADY_MAX_ACCEL_MPS2 = 0.05
#: [s] steady for this long (locked, gear held, pedal pressed) before a sample counts
STEADY_HOLD_S = 5.0
G_MPS2 = 9.80665
RPM_PER_RAD_S = 30.0 / math.pi


@dataclass(frozen=True)
class Driveline:
    """What the converter's and the mass's equations need of the truck (configs and the road load)."""

    gear_ratio: np.ndarray  # per gear (index gear - 1)
    gear_efficiency: np.ndarray
    gear_inertia_kgm2: np.ndarray  # gearbox input side, per gear
    axle_ratio_total: float
    axle_efficiency: float  # transfer cases and axle
    rolling_radius_m: float
    wheel_inertia_kgm2: float
    engine_inertia_kgm2: float
    mass_kg: float  # the configs' test mass
    idle_speed_rpm: float
    road_load_f0_n: float
    road_load_f1_n_per_kph: float
    road_load_f2_n_per_kph2: float

    @property
    def n_gears(self) -> int:
        return int(self.gear_ratio.size)

    @classmethod
    def from_configs(cls, vehicle, transmission, engine, road_load_n: tuple[float, float, float]) -> Driveline:
        """From a vehicle, its gearbox and engine (``fmtvproc.config`` objects) and the road load (f0 [N],
        f1 [N/(km/h)], f2 [N/(km/h)²]) the coast-down gave."""
        return cls(
            gear_ratio=np.asarray(transmission.ratio, float),
            gear_efficiency=np.asarray(transmission.efficiency, float),
            gear_inertia_kgm2=np.asarray(transmission.inertia_kgm2, float),
            axle_ratio_total=float(vehicle.transfer_case_ratio * vehicle.rear_transfer_case_ratio
                                   * vehicle.axle_ratio_overall),
            axle_efficiency=float(vehicle.axle_efficiency * vehicle.transfer_case_efficiency),
            rolling_radius_m=vehicle.rolling_radius_m, wheel_inertia_kgm2=vehicle.rotating_inertia_kgm2,
            engine_inertia_kgm2=engine.inertia_kgm2, mass_kg=vehicle.test_mass_kg, idle_speed_rpm=engine.idle_speed_rpm,
            road_load_f0_n=float(road_load_n[0]), road_load_f1_n_per_kph=float(road_load_n[1]),
            road_load_f2_n_per_kph2=float(road_load_n[2]))

    @property
    def config_output_mass_kg(self) -> float:
        return self.mass_kg + self.wheel_inertia_kgm2 / self.rolling_radius_m**2

    def road_load_n(self, speed_kph: np.ndarray) -> np.ndarray:
        v = np.asarray(speed_kph, float)
        return self.road_load_f0_n + self.road_load_f1_n_per_kph * v + self.road_load_f2_n_per_kph2 * v * v


@dataclass(frozen=True)
class OutputMass:
    """The output mass (vehicle and wheel-end inertia as linear mass) the locked accelerations imply."""

    output_mass_kg: float
    se_kg: float
    n_samples: int
    config_output_mass_kg: float
    wheel_mass_kg: float  # the wheels' rotating inertia as linear mass (the configs')

    @property
    def mass_kg(self) -> float:
        """The vehicle's mass: the output mass less the wheels' rotating inertia."""
        return self.output_mass_kg - self.wheel_mass_kg


def _derivative(x: np.ndarray, dt_s: float) -> np.ndarray:
    n = int(round(DERIVATIVE_WINDOW_S / dt_s)) | 1
    if x.size < n or n < 3:
        return np.gradient(x, dt_s) if x.size > 1 else np.zeros_like(x)
    from scipy.signal import savgol_filter  # 0.8-1 s to import: only where a converter is fitted (docs/speed.md)

    return savgol_filter(x, n, 2, deriv=1, delta=dt_s, mode="interp")


def _held(flag: np.ndarray, before: int, after: int) -> np.ndarray:
    """True where ``flag`` holds for ``before`` samples before and ``after`` samples after (inclusive)."""
    f = flag.astype(np.int64)
    c = np.concatenate(([0], np.cumsum(f)))
    n = f.size
    i = np.arange(n)
    lo = np.clip(i - before, 0, n)
    hi = np.clip(i + after + 1, 0, n)
    return (c[hi] - c[lo]) == (hi - lo)


def _events(mask: np.ndarray) -> np.ndarray:
    """A run number for each True stretch of ``mask`` (-1 elsewhere)."""
    starts = mask & ~np.concatenate(([False], mask[:-1]))
    ev = np.cumsum(starts) - 1
    return np.where(mask, ev, -1)


@dataclass(frozen=True)
class Prepared:
    """One test's channels on its own time base, with what every estimator here needs."""

    time_s: np.ndarray
    speed_kph: np.ndarray
    accel_mps2: np.ndarray
    engine_rpm: np.ndarray
    engine_accel_rad_s2: np.ndarray
    torque_nm: np.ndarray  # the engine's net torque less the accessories' load
    pedal_pct: np.ndarray
    gear: np.ndarray
    held: np.ndarray  # gear held SHIFT_GUARD_S either side, in a gear
    locked: np.ndarray
    grade: np.ndarray  # rise per run
    dt_s: float


def prepare(table: pd.DataFrame, dl: Driveline, parasitic_w: float = 0.0, grade=None) -> Prepared:
    """A decoded test's channels for the estimators (module docstring); ``parasitic_w`` the accessories' power
    (:func:`parasitic_idle_power`), a torque of P/ω at every engine speed; ``grade``
    the road's rise per run at each sample (default level: the stage does not take the decoded ``grade_pct``,
    which is the track config's profile, whose 1:42 curves may be banking — configs/tracks/apg_oval.toml — while
    the gap stage measures the climb; a 1:400 climb is 2.5 % of a launch's force)."""
    t = table["time_s"].to_numpy(float)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.1
    v = table["vehicle_speed_kph"].to_numpy(float)
    ne = table["engine_speed_rpm"].to_numpy(float)
    g = table["gear_current"].to_numpy(float)
    gs = table["gear_selected"].to_numpy(float) if "gear_selected" in table else g
    ok = np.isfinite(v) & np.isfinite(ne) & np.isfinite(g)
    v, ne = np.where(ok, v, 0.0), np.where(ok, ne, 0.0)
    gi = np.where(ok & (g >= 1) & (g <= dl.n_gears), g, 0).astype(np.int64)
    in_gear = (gi >= 1) & (gi == np.where(np.isfinite(gs), gs, -1))
    k = int(round(SHIFT_GUARD_S / dt))
    same = in_gear & np.concatenate(([True], gi[1:] == gi[:-1]))
    held = _held(same, k, k) & in_gear
    lock = table["tc_lockup"].to_numpy(float)
    locked = np.where(np.isfinite(lock), lock, 0.0) > 0.5
    torque = table["engine_torque_nm"].to_numpy(float)
    w = ne / RPM_PER_RAD_S
    parasitic = parasitic_w / (np.maximum(ne, 0.5 * dl.idle_speed_rpm) / RPM_PER_RAD_S)
    grade = np.zeros_like(v) if grade is None else np.broadcast_to(np.asarray(grade, float), v.shape)
    return Prepared(
        time_s=t, speed_kph=v, accel_mps2=_derivative(v / KPH_PER_MPS, dt), engine_rpm=ne,
        engine_accel_rad_s2=_derivative(w, dt), torque_nm=torque - parasitic,
        pedal_pct=table["accel_pedal_pct"].to_numpy(float), gear=gi, held=held & ok, locked=locked,
        grade=np.where(np.isfinite(grade), grade, 0.0), dt_s=dt)


def parasitic_idle_power(tables: list[pd.DataFrame], dl: Driveline) -> tuple[float, int]:
    """The engine's net power [W] where it idles in neutral (gear 0, idle speed ± 150 rpm, pedal released), the
    median over every such sample of ``tables``, and how many there were (0: none, power NaN)."""
    vals = []
    for t in tables:
        if not {"gear_current", "engine_speed_rpm", "engine_torque_nm"} <= set(t.columns):
            continue
        g = t["gear_current"].to_numpy(float)
        ne = t["engine_speed_rpm"].to_numpy(float)
        pedal = t["accel_pedal_pct"].to_numpy(float) if "accel_pedal_pct" in t else np.zeros_like(ne)
        m = (g == 0) & (np.abs(ne - dl.idle_speed_rpm) < 150.0) & (pedal < MIN_PEDAL_PCT)
        vals.append((t["engine_torque_nm"].to_numpy(float) * ne / RPM_PER_RAD_S)[m])
    v = np.concatenate(vals) if vals else np.array([])
    v = v[np.isfinite(v)]
    return (float(np.median(v)) if v.size else math.nan), int(v.size)


def _ratio(p: Prepared, dl: Driveline) -> np.ndarray:
    return np.where(p.gear >= 1, dl.gear_ratio[np.maximum(p.gear, 1) - 1], np.nan)


def samples(p: Prepared, dl: Driveline, test: str = "") -> pd.DataFrame:
    """The converter-mode samples of one test (module docstring): speed ratio, engine speed, pump torque, what
    the turbine torque needs (acceleration, resistance without the mass's share, grade, gear) and the event."""
    n = p.time_s.size
    k_guard = int(round(LOCKUP_GUARD_S / p.dt_s))
    engage = np.zeros(n, bool)
    for i in np.flatnonzero(p.locked[1:] & ~p.locked[:-1]) + 1:
        engage[max(0, i - k_guard):i] = True
    ratio = _ratio(p, dl)
    w_turbine = p.speed_kph / KPH_PER_MPS / dl.rolling_radius_m * dl.axle_ratio_total * ratio
    sr = w_turbine * RPM_PER_RAD_S / np.maximum(p.engine_rpm, 1.0)
    pump = p.torque_nm - dl.engine_inertia_kgm2 * p.engine_accel_rad_s2
    inertia = dl.engine_inertia_kgm2 * np.abs(p.engine_accel_rad_s2)
    conv = p.held & ~p.locked & ~engage & np.isfinite(pump) & (pump >= MIN_PUMP_TORQUE_NM) & (p.engine_rpm > 0) \
        & (inertia <= MAX_INERTIA_SHARE * np.abs(p.torque_nm))
    moving = conv & (p.speed_kph >= MIN_MOVING_KPH) & (p.pedal_pct > MIN_PEDAL_PCT) & (sr < 1.0)
    standing = conv & (p.speed_kph <= STANDING_KPH) & (np.abs(p.engine_accel_rad_s2) < STANDING_MAX_ACCEL_RAD_S2)
    use = moving | standing
    ev = _events(moving)
    ev_stand = _events(standing)
    event = np.where(moving, ev, np.where(standing, ev_stand + (ev.max() + 1 if ev.size and ev.max() >= 0 else 0),
                                          -1))
    idx = np.flatnonzero(use)
    return pd.DataFrame({
        "test": test, "event": event[idx], "time_s": p.time_s[idx], "gear": p.gear[idx],
        "vehicle_speed_kph": p.speed_kph[idx], "engine_speed_rpm": p.engine_rpm[idx],
        "sr": np.where(standing[idx], 0.0, sr[idx]), "pump_torque_nm": pump[idx], "moving": moving[idx],
        "engine_torque_nm": p.torque_nm[idx],
        "accel_mps2": p.accel_mps2[idx], "road_load_n": dl.road_load_n(p.speed_kph[idx]), "grade": p.grade[idx],
        "gear_ratio": ratio[idx],
    })


def turbine_torque_nm(s: pd.DataFrame, dl: Driveline, output_mass_kg: float) -> np.ndarray:
    """The turbine torque the wheel force of the samples ``s`` implies with ``output_mass_kg`` (module docstring)."""
    ratio = s["gear_ratio"].to_numpy(float)
    gi = s["gear"].to_numpy(np.int64) - 1
    overall = ratio * dl.axle_ratio_total
    j_box = dl.gear_inertia_kgm2[gi] * (overall / dl.rolling_radius_m) ** 2
    mass = output_mass_kg - dl.wheel_inertia_kgm2 / dl.rolling_radius_m**2
    force = (output_mass_kg + j_box) * s["accel_mps2"].to_numpy(float) + s["road_load_n"].to_numpy(float) \
        + mass * G_MPS2 * s["grade"].to_numpy(float)
    eff = dl.gear_efficiency[gi] * dl.axle_efficiency
    wheel = force * dl.rolling_radius_m / overall
    return np.where(wheel >= 0.0, wheel / eff, wheel * eff)


def locked_mass(prepared: list[Prepared], dl: Driveline) -> OutputMass:
    """The output mass from locked driving with the pedal pressed: the engine's force at the wheels less road load,
    grade (at the configs' mass) and the reflected engine and gearbox inertia, regressed on the acceleration with
    an intercept per gear (which takes up a constant error of torque or road load); the standard error from the
    tests as blocks (a bootstrap over 10 s blocks)."""
    xs, ys, gs, blocks = [], [], [], []
    b0 = 0
    for p in prepared:
        ratio = _ratio(p, dl)
        gi = np.maximum(p.gear, 1) - 1
        overall = ratio * dl.axle_ratio_total
        eff = dl.gear_efficiency[gi] * dl.axle_efficiency
        drive = p.torque_nm * overall / dl.rolling_radius_m
        drive = np.where(drive >= 0.0, drive * eff, drive / eff)
        j_ref = (dl.engine_inertia_kgm2 + dl.gear_inertia_kgm2[gi]) * (overall / dl.rolling_radius_m) ** 2
        y = drive - dl.road_load_n(p.speed_kph) - dl.mass_kg * G_MPS2 * p.grade - j_ref * p.accel_mps2
        m = p.held & _held(p.locked, int(round(SHIFT_GUARD_S / p.dt_s)), 0) & (p.speed_kph > MASS_MIN_KPH) \
            & (p.pedal_pct > MASS_MIN_PEDAL_PCT) & np.isfinite(y)
        idx = np.flatnonzero(m)
        xs.append(p.accel_mps2[idx])
        ys.append(y[idx])
        gs.append(p.gear[idx])
        blk = (p.time_s[idx] // 10.0).astype(np.int64)
        blocks.append(b0 + blk)
        b0 += int(blk.max()) + 1 if blk.size else 0
    x, y, g, blk = (np.concatenate(a) for a in (xs, ys, gs, blocks))
    gears = np.unique(g)
    if x.size < 50 or gears.size == 0 or np.ptp(x) < 0.2:
        raise NoResultError(f"{x.size} locked samples with the pedal pressed: too few (or too little acceleration) "
                            "for the output mass", hint="give drive-cycle tests with accelerations in locked gears")
    design = np.column_stack([x, *((g == k).astype(float) for k in gears)])
    coef = np.linalg.lstsq(design, y, rcond=None)[0]
    _, inv = np.unique(blk, return_inverse=True)
    rng = np.random.default_rng(22)
    nb = inv.max() + 1
    est = []
    # per block sufficient statistics of the normal equations, so a resample is a weighted sum
    xtx = np.zeros((nb, design.shape[1], design.shape[1]))
    xty = np.zeros((nb, design.shape[1]))
    np.add.at(xtx, inv, design[:, :, None] * design[:, None, :])
    np.add.at(xty, inv, design * y[:, None])
    for _ in range(200):
        w = np.bincount(rng.integers(0, nb, nb), minlength=nb).astype(float)
        a = np.tensordot(w, xtx, 1)
        b = w @ xty
        try:
            est.append(np.linalg.solve(a, b)[0])
        except np.linalg.LinAlgError:
            continue
    return OutputMass(output_mass_kg=float(coef[0]), se_kg=float(np.std(est, ddof=1)), n_samples=int(x.size),
                      config_output_mass_kg=dl.config_output_mass_kg,
                      wheel_mass_kg=dl.wheel_inertia_kgm2 / dl.rolling_radius_m**2)


@dataclass(frozen=True)
class ConfigCurve:
    """The configs' converter curve (the fallback where the data do not reach)."""

    sr: np.ndarray
    torque_ratio: np.ndarray
    k_factor_rpm_per_sqrt_nm: np.ndarray

    def k_at(self, sr) -> np.ndarray:
        return np.interp(sr, self.sr, self.k_factor_rpm_per_sqrt_nm)

    def tr_at(self, sr) -> np.ndarray:
        return np.interp(sr, self.sr, self.torque_ratio)


def _node_stats(sr: np.ndarray, y: np.ndarray, weight: np.ndarray, cluster: np.ndarray, n_clusters: int,
                nodes: np.ndarray) -> np.ndarray:
    """Per cluster and node the weighted sums of the local linear fit: Σw, Σw d, Σw d², Σw y, Σw d y (d = sr - node)."""
    d = sr[:, None] - nodes[None, :]
    w = np.maximum(1.0 - np.abs(d) / BANDWIDTH_SR, 0.0) * weight[:, None]
    parts = np.stack([w, w * d, w * d * d, w * y[:, None], w * d * y[:, None]], axis=-1)
    out = np.zeros((n_clusters, nodes.size, 5))
    np.add.at(out, cluster, parts)
    return out


def _local_linear(s: np.ndarray) -> np.ndarray:
    """The fit's value at its node from the sums ``s`` (..., 5); the slope is held near zero where the samples have
    no spread in speed ratio (a ridge of 0.01² in SR), NaN where there is no weight."""
    s0, s1, s2, t0, t1 = np.moveaxis(s, -1, 0)
    s2r = s2 + 1e-4 * s0
    det = s0 * s2r - s1 * s1
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(s0 > 0, (s2r * t0 - s1 * t1) / det, np.nan)


def _curve(sr, y, weight, cluster, rng) -> tuple[np.ndarray, ...]:
    """Value, bootstrap standard error, samples, events and mean pump torque near each node of ``SR_GRID``."""
    _, cl = np.unique(cluster, return_inverse=True)
    nc = int(cl.max()) + 1 if cl.size else 0
    if nc == 0:
        z, zi = np.full(SR_GRID.size, np.nan), np.zeros(SR_GRID.size, int)
        return z, z, zi, zi, z
    stats = _node_stats(sr, y, weight, cl, nc, SR_GRID)
    value = _local_linear(stats.sum(axis=0))
    counts = rng.multinomial(nc, np.full(nc, 1.0 / nc), size=BOOTSTRAP).astype(float)
    boot = _local_linear(np.einsum("bc,cnk->bnk", counts, stats))
    finite = np.isfinite(boot).sum(axis=0)
    se = np.full(SR_GRID.size, np.nan)
    ok = finite > 1
    se[ok] = np.nanstd(boot[:, ok], axis=0, ddof=1)
    near = np.abs(sr[:, None] - SR_GRID[None, :]) <= COVER_HALF_WIDTH_SR + 1e-9
    n_samples = near.sum(axis=0)
    n_events = np.array([np.unique(cl[near[:, j]]).size for j in range(SR_GRID.size)])
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_pump = (near * weight[:, None]).sum(axis=0) / near.sum(axis=0)
    return value, se, n_samples, n_events, mean_pump


def _node_mean(sr: np.ndarray, values: np.ndarray) -> np.ndarray:
    """The mean of ``values`` over the samples within half a grid step of each node (NaN where none)."""
    near = np.abs(sr[:, None] - SR_GRID[None, :]) <= COVER_HALF_WIDTH_SR + 1e-9
    with np.errstate(invalid="ignore", divide="ignore"):
        return (near * values[:, None]).sum(axis=0) / near.sum(axis=0)


def _fill(value: np.ndarray, covered: np.ndarray, config: np.ndarray, *, toward_one: bool
          ) -> tuple[np.ndarray, np.ndarray]:
    """Covered nodes keep the fit; nodes between covered ones are interpolated; nodes beyond take the configs'
    curve scaled to the nearest covered node (for the torque ratio its excess over 1, so coupling stays at 1)."""
    out = np.asarray(config, float).copy()
    source = np.full(value.size, "config", dtype=object)
    idx = np.flatnonzero(covered)
    if idx.size == 0:
        return out, source
    out[idx] = value[idx]
    source[idx] = "fitted"
    inner = np.arange(idx[0], idx[-1] + 1)
    gap = inner[~covered[inner]]
    out[gap] = np.interp(SR_GRID[gap], SR_GRID[idx], value[idx])
    source[gap] = "interpolated"
    for edge, side in ((idx[0], np.arange(0, idx[0])), (idx[-1], np.arange(idx[-1] + 1, value.size))):
        if side.size == 0:
            continue
        if toward_one:
            c_excess = config[edge] - 1.0
            if abs(c_excess) > 0.02:
                out[side] = 1.0 + (config[side] - 1.0) * (value[edge] - 1.0) / c_excess
            else:
                out[side] = config[side] + (value[edge] - config[edge])
            out[side] = np.maximum(out[side], 1.0) if value[edge] >= 1.0 else out[side]
        else:
            out[side] = config[side] * value[edge] / config[edge]
        source[side] = "config shape"
    return out, source


def fit_curve(s: pd.DataFrame, dl: Driveline, mass: OutputMass, config: ConfigCurve, *, torque_step_nm: float,
              seed: int = 22) -> pd.DataFrame:
    """K(SR) and TR(SR) at the nodes of ``SR_GRID`` from the converter samples ``s`` of every test
    (:func:`samples`), with standard errors, coverage and where each value comes from (module docstring).

    The standard error holds, beside the bootstrap over the events, what repeats in every event and so does not
    average out: the torque's resolution ``torque_step_nm`` (1 % of the reference torque: σ = step/√12 of the
    rounding, shared by every sample of a node, as a launch's torques sit on the same few steps; the friction
    reading's rounding is the same at every stand and launch of a speed), and for the torque ratio the output
    mass's standard error, the configs' driveline efficiency (σ ``EFFICIENCY_SD``) and the road's climb, taken as
    level (σ ``GRADE_SD``)."""
    if s.empty:
        raise NoResultError("no sample in converter mode (lock-up off, in gear, pump torque above "
                            f"{MIN_PUMP_TORQUE_NM:g} N·m)", hint="give drive-cycle tests of a truck with a torque "
                                                                "converter, with launches and stands in drive")
    rng = np.random.default_rng(seed)
    cluster = pd.factorize(s["test"].astype(str) + "/" + s["event"].astype(str))[0]
    sr = s["sr"].to_numpy(float)
    pump = s["pump_torque_nm"].to_numpy(float)
    k = s["engine_speed_rpm"].to_numpy(float) / np.sqrt(pump)
    k_val, k_boot, k_n, k_ev, k_tp = _curve(sr, k, pump, cluster, rng)
    mv = s["moving"].to_numpy(bool)
    tr = turbine_torque_nm(s, dl, mass.output_mass_kg) / pump
    tr_val, tr_boot, tr_n, tr_ev, tr_tp = _curve(sr[mv], tr[mv], pump[mv], cluster[mv], rng)
    res = torque_step_nm / math.sqrt(12.0)
    # the road's climb, taken as level: a force of M g GRADE_SD against the wheel force of each sample
    wheel = np.abs(turbine_torque_nm(s, dl, mass.output_mass_kg)) * s["gear_ratio"].to_numpy(float) \
        * dl.axle_ratio_total / dl.rolling_radius_m
    climb = mass.mass_kg * G_MPS2 * GRADE_SD / np.maximum(wheel, 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        k_se = np.hypot(k_boot, 0.5 * k_val * res / k_tp)
        tr_rel = np.sqrt((res / tr_tp) ** 2 + EFFICIENCY_SD**2
                         + (mass.se_kg / mass.output_mass_kg) ** 2 + _node_mean(sr[mv], climb[mv]) ** 2)
        tr_se = np.hypot(tr_boot, tr_val * tr_rel)
    k_cov = (k_n >= MIN_NODE_SAMPLES) & (k_ev >= MIN_NODE_EVENTS) & np.isfinite(k_val)
    tr_cov = (tr_n >= MIN_NODE_SAMPLES) & (tr_ev >= MIN_NODE_EVENTS) & np.isfinite(tr_val)
    k_out, k_src = _fill(k_val, k_cov, config.k_at(SR_GRID), toward_one=False)
    tr_out, tr_src = _fill(tr_val, tr_cov, config.tr_at(SR_GRID), toward_one=True)
    # a converter multiplies torque or passes it (its stator freewheels above the coupling point): never below 1
    tr_out = np.maximum(tr_out, 1.0)
    return pd.DataFrame({
        "sr": SR_GRID, "k_factor_rpm_per_sqrt_nm": k_out,
        "k_factor_se_rpm_per_sqrt_nm": np.where(k_cov, k_se, np.nan), "tr": tr_out,
        "tr_se": np.where(tr_cov, tr_se, np.nan), "covered_k": k_cov, "covered_tr": tr_cov,
        "covered": k_cov & tr_cov, "n_k": k_n, "n_tr": tr_n, "events_k": k_ev, "events_tr": tr_ev,
        "source_k": k_src.astype(str), "source_tr": tr_src.astype(str),
        "config_k_factor_rpm_per_sqrt_nm": config.k_at(SR_GRID), "config_tr": config.tr_at(SR_GRID),
    })


def lockup_speeds(prepared: list[Prepared], n_gears: int) -> pd.DataFrame:
    """Per gear: where the lock-up engages (the engine's last speed peak, a sample followed by a drop, within
    ``LOCKUP_SEARCH_S`` before the flag, module docstring) and where the flag rises, mean and standard error over
    the lock-ups, and where it drops out again (the unlock speed, decelerating)."""
    rows = {g: {"engage": [], "flag": [], "unlock": []} for g in range(1, n_gears + 1)}
    for p in prepared:
        k = int(round(LOCKUP_SEARCH_S / p.dt_s))
        for i in np.flatnonzero(p.locked[1:] & ~p.locked[:-1]) + 1:
            g = int(p.gear[i])
            if g < 1 or not p.held[max(i - 1, 0)] or p.speed_kph[i] < MIN_MOVING_KPH:
                continue
            lo = max(0, i - k)
            seg = p.engine_rpm[lo:i + 1]
            # the last local peak (followed by a drop) before the flag; none visible: the flag's own sample
            peaks = np.flatnonzero((seg[1:-1] >= seg[:-2]) & (seg[1:-1] > seg[2:])) + 1
            j = lo + (int(peaks[-1]) if peaks.size else seg.size - 1)
            rows[g]["engage"].append(p.speed_kph[j])
            rows[g]["flag"].append(p.speed_kph[i])
        for i in np.flatnonzero(~p.locked[1:] & p.locked[:-1]) + 1:
            g = int(p.gear[i])
            if g >= 1 and p.held[i] and p.speed_kph[i] >= MIN_MOVING_KPH:
                rows[g]["unlock"].append(p.speed_kph[i])
    out = []
    for g, r in rows.items():
        e, f, u = (np.asarray(r[key], float) for key in ("engage", "flag", "unlock"))
        out.append({"gear": g, "lockup_kph": float(np.mean(e)) if e.size else math.nan,
                    "lockup_se_kph": float(np.std(e, ddof=1) / math.sqrt(e.size)) if e.size > 1 else math.nan,
                    "lockup_flag_kph": float(np.mean(f)) if f.size else math.nan, "n_lockups": int(e.size),
                    "unlock_kph": float(np.median(u)) if u.size else math.nan, "n_unlocks": int(u.size)})
    return pd.DataFrame(out)


def steady_efficiency(prepared: list[Prepared], dl: Driveline, output_mass_kg: float) -> pd.DataFrame:
    """Per gear, the driveline efficiency steady locked driving implies: (road load + grade + inertia) over the
    engine's force at the wheels before losses, summed over the steady samples, against the configs' gear × axle
    efficiency (module docstring: a comparison; wind and an unknown engine load enter it)."""
    need, have = {}, {}
    for p in prepared:
        k = int(round(STEADY_HOLD_S / p.dt_s))
        steady = p.held & _held(p.locked & (p.pedal_pct > MIN_PEDAL_PCT), k, 0) & (p.speed_kph > STEADY_MIN_KPH) \
            & (np.abs(p.accel_mps2) < STEADY_MAX_ACCEL_MPS2)
        overall = _ratio(p, dl) * dl.axle_ratio_total
        mass = output_mass_kg - dl.wheel_inertia_kgm2 / dl.rolling_radius_m**2
        f_need = dl.road_load_n(p.speed_kph) + mass * G_MPS2 * p.grade + output_mass_kg * p.accel_mps2
        f_have = p.torque_nm * overall / dl.rolling_radius_m
        for g in np.unique(p.gear[steady]):
            m = steady & (p.gear == g)
            need[g] = need.get(g, 0.0) + float(np.sum(f_need[m]))
            have[g] = have.get(g, 0.0) + float(np.sum(f_have[m]))
            have[(g, "n")] = have.get((g, "n"), 0) + int(m.sum())
    rows = []
    for g in range(1, dl.n_gears + 1):
        n = int(have.get((g, "n"), 0))
        eff = need[g] / have[g] if n and have[g] > 0 else math.nan
        rows.append({"gear": g, "efficiency_implied": eff, "n_steady": n,
                     "efficiency_config": float(dl.gear_efficiency[g - 1] * dl.axle_efficiency)})
    return pd.DataFrame(rows)


#: [-] a test whose engine, standing in drive, carries this much more (or less) than the campaign's — its K at
#: stall off the median over the tests by more than this — has a load of its own (an accessory, a fault) and is
#: left out of the curve (the torque's resolution alone moves K at stall by about 2 %)
STANDING_OUTLIER_SHARE = 0.05


def standing_outliers(s: pd.DataFrame) -> dict[str, float]:
    """The tests whose K standing in drive differs from the median over the tests by more than
    ``STANDING_OUTLIER_SHARE`` (a load of their own), with their K relative to that median; none with fewer than
    three tests to compare."""
    stand = s[~s["moving"]]
    if stand.empty:
        return {}
    k = (stand["engine_speed_rpm"] / np.sqrt(stand["pump_torque_nm"])).groupby(stand["test"]).median()
    if k.size < 3:
        return {}
    rel = k / float(k.median())
    return {str(t): float(r) for t, r in rel.items() if abs(r - 1.0) > STANDING_OUTLIER_SHARE}


@dataclass(frozen=True)
class ConverterResult:
    """What the stage writes: the curve, per gear the lock-up and the implied efficiency, and how it was read."""

    curve: pd.DataFrame
    driveline: pd.DataFrame
    mass: OutputMass
    samples: pd.DataFrame  # the converter samples the curve was fitted on, with their k and tr
    parasitic_w: float  # the accessories' power taken off the pump (0: none known)
    parasitic_source: str  # "neutral idle" or "none"
    neutral_samples: int
    left_out: dict  # test -> why it is not in the curve


def analyse(cycles: list[tuple[str, pd.DataFrame]], others: list[pd.DataFrame], dl: Driveline, config: ConfigCurve,
            *, torque_step_nm: float, config_lockup_kph: float) -> ConverterResult:
    """The converter stage on a campaign's drive-cycle tests ``cycles`` (test id, decoded table); ``others`` are its
    other decoded tests (coast-downs), read only for the engine idling in neutral (module docstring)."""
    neutral_w, n_neutral = parasitic_idle_power([t for _, t in cycles] + list(others), dl)
    if n_neutral >= MIN_NEUTRAL_SAMPLES:
        par_w, source = neutral_w, "neutral idle"
    else:
        par_w, source = 0.0, "none"
    prepared = [prepare(t, dl, par_w) for _, t in cycles]
    mass = locked_mass(prepared, dl)
    s = pd.concat([samples(p, dl, tid) for p, (tid, _) in zip(prepared, cycles, strict=True)], ignore_index=True)
    outliers = standing_outliers(s)
    s = s[~s["test"].isin(outliers)].reset_index(drop=True)
    curve = fit_curve(s, dl, mass, config, torque_step_nm=torque_step_nm)
    driveline = lockup_speeds(prepared, dl.n_gears).merge(steady_efficiency(prepared, dl, mass.output_mass_kg),
                                                          on="gear")
    driveline["config_lockup_kph"] = config_lockup_kph
    s = s.assign(k=s["engine_speed_rpm"] / np.sqrt(s["pump_torque_nm"]),
                 tr=turbine_torque_nm(s, dl, mass.output_mass_kg) / s["pump_torque_nm"])
    why = {t: f"K standing in drive {100 * (r - 1):+.1f} % off the other tests' (a load of its own)"
           for t, r in outliers.items()}
    return ConverterResult(curve=curve, driveline=driveline, mass=mass, samples=s, parasitic_w=par_w,
                           parasitic_source=source, neutral_samples=n_neutral, left_out=why)
