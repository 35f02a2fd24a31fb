"""Compiled solvers of the vehicle model (study §5): forward with a driver PID, and kinematic (backward).

One time-step loop per solver, compiled with numba; ``NUMBA_DISABLE_JIT=1`` runs the same code as plain Python
(the baseline of ``make bench``). Scalars travel in one float64 vector indexed by the ``S_*`` constants, the
tables as arrays; ``fmtvproc.sim.simulate`` packs them. Units inside: SI (m, s, kg, N, N·m, rad/s, W, J); speeds
in km/h and rpm only where the tables and schedules use them.

Driveline (engine side | coupling | output side):
  engine + gearbox input inertia J_in(g) | converter, slipping clutch, locked or open | vehicle mass + wheel
  inertia, through the gear ratio, transfer case, rear transfer case and axle, with efficiencies applied to the
  transmitted torque (divided by them when the wheels drive the engine).
Energy is booked per step with the mean speeds of the step, so every storage and loss term follows from its own
law and the balance closes to round-off (``energy_*`` channels).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fmtvproc.constants import KGPH_S_PER_G, KPH_PER_MPS

#: the decorator of the solvers' helpers: compiled without numba's reference counting, which they do not need
#: (they allocate nothing; a helper that did would fail to compile). With it, every array a helper takes costs an
#: atomic incref and decref per call, and the calls of a step made two thirds of a dynamic run's time
#: (``perf`` on FTP-72, 2026-12-25: 6.7 -> 2.4 ms a run, the traces bit-equal).
helper = njit(cache=True, _nrt=False)

# --- scalar slots ---------------------------------------------------------------------------------------------
# one name per slot of the scalar vector (``simulate.pack_scalars`` fills every one): numbered by their order here,
# so a new parameter is a new name at the end and two can never share a slot
(S_MASS, S_JWHEEL, S_RADIUS, S_AXLE, S_ETA_AXLE,
 S_F0, S_F1, S_F2M, S_F2A, S_BRAKE,
 S_JENG, S_IDLE, S_MAXRPM, S_TREF,
 S_AUTO, S_LAUNCH, S_TOP, S_SHIFT_S, S_INTERRUPT, S_CLUTCH_CAP, S_LAUNCH_RPM,
 S_LAP, S_START, S_WIND, S_ACC_W, S_LIMIT, S_LIMIT_BAND, S_CUTOFF, S_RRA, S_RRD,
 S_KP, S_KI, S_KD, S_LOOKAHEAD_S, S_DT, S_NEUTRAL, S_V0_KPH,
 S_LOCKUP_S, S_LOCKUP_HYST, S_GOV_BAND, S_G, S_SHIFT_LOAD,
 S_CUTOFF_RPM, S_CUTOFF_DELAY_S, S_OVERRUN_KGPH, S_SHIFT_DELAY_S, S_SHIFT_INERTIA) = range(47)
N_SCALARS = S_SHIFT_INERTIA + 1  # the last slot's number + 1

# --- output channels ------------------------------------------------------------------------------------------
(C_TIME, C_SPEED, C_TARGET, C_RPM, C_TORQUE, C_PEDAL, C_BRAKE, C_FUEL, C_GEAR, C_LOCKUP, C_MODE, C_DIST, C_GRADE,
 C_FWHEEL, C_LIMITED, C_FUELCUM, C_E_ENGINE, C_E_ACC, C_E_ROAD, C_E_GRADE, C_E_BRAKE, C_E_GEARBOX, C_E_AXLE,
 C_E_CONV, C_E_CLUTCH, C_E_SYNC, C_KE_VEH, C_KE_ENG, C_SHIFTING, C_FRICTION) = range(30)
N_CHANNELS = 30

# a kinematic run's per-step state (``run_kinematic``'s ``state``): engine speed [rad/s], brake torque [N·m], load,
# fuel rate [kg/h]
ST_WE, ST_TBRAKE, ST_EFF, ST_FUEL = range(4)
N_STATE = 4

# coupling modes
OPEN, CONVERTER, SLIP, LOCKED = 0, 1, 2, 3
RPM = 30.0 / math.pi  # rad/s -> rpm
# the kinematic solver's root searches: to 1e-9 rad/s (1e-8 rpm), at most this many steps
ROOT_TOL_RAD_S = 1e-9
ROOT_ITERATIONS = 100


@helper
def _interval(x, xs):
    """The interval ``lo`` with xs[lo] <= x < xs[lo + 1] (bisection), for xs[0] < x < xs[-1]."""
    lo, hi = 0, xs.size - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if xs[mid] <= x:
            lo = mid
        else:
            hi = mid
    return lo


@helper
def interp1(x, xs, ys):
    """Linear interpolation, held at the ends."""
    n = xs.size
    if x <= xs[0]:
        return ys[0]
    if x >= xs[n - 1]:
        return ys[n - 1]
    lo = _interval(x, xs)
    w = (x - xs[lo]) / (xs[lo + 1] - xs[lo])
    return ys[lo] + w * (ys[lo + 1] - ys[lo])


@helper
def interp2(x, xs, ys, zs):
    """:func:`interp1` of two tables on one grid, the interval searched once (the same values as two calls)."""
    n = xs.size
    if x <= xs[0]:
        return ys[0], zs[0]
    if x >= xs[n - 1]:
        return ys[n - 1], zs[n - 1]
    lo = _interval(x, xs)
    w = (x - xs[lo]) / (xs[lo + 1] - xs[lo])
    return ys[lo] + w * (ys[lo + 1] - ys[lo]), zs[lo] + w * (zs[lo + 1] - zs[lo])


@helper
def _cell(x, xs):
    """The grid cell ``i`` of ``x`` in xs[0] <= x <= xs[-1]: :func:`_interval`, the last cell at the end. (Where x
    is a node, the cell to its right: a bilinear weight of 0 there gives the value the cell to its left gives
    with a weight of 1, to the bit.)"""
    if x >= xs[xs.size - 2]:
        return xs.size - 2
    return _interval(x, xs)


@helper
def fuel_kgph(speed_rpm, torque_nm, fs, ft, table):
    """Bilinear fuel rate [kg/h] in the speed x brake-torque map, inputs clamped to the grid."""
    n = min(max(speed_rpm, fs[0]), fs[fs.size - 1])
    t = min(max(torque_nm, ft[0]), ft[ft.size - 1])
    i = _cell(n, fs)
    j = _cell(t, ft)
    u = (n - fs[i]) / (fs[i + 1] - fs[i])
    w = (t - ft[j]) / (ft[j + 1] - ft[j])
    return ((1 - u) * (1 - w) * table[i, j] + u * (1 - w) * table[i + 1, j] + (1 - u) * w * table[i, j + 1]
            + u * w * table[i + 1, j + 1])


@helper
def converter(we, wt, sr_tab, tr_tab, k_tab):
    """Torque converter law: pump torque [N·m] on the engine, turbine torque [N·m] on the gearbox, and the pump
    torque's slope d(T_p)/d(w_e) [N·m·s] for the implicit engine update. K = N_pump/sqrt(T_pump) [rpm/√(N·m)]."""
    if we <= 1e-6:
        return 0.0, 0.0, 0.0
    sr = wt / we
    if sr <= 1.0:
        k, tr = interp2(sr, sr_tab, k_tab, tr_tab)
        tp = (we * RPM / k) ** 2
        return tp, tr * tp, 2.0 * tp / we
    # overrun: the turbine drives the pump, coupling (torque ratio 1) at the reciprocal speed ratio
    k = interp1(1.0 / sr, sr_tab, k_tab)
    tt = -((wt * RPM / k) ** 2)
    return tt, tt, 0.0


@helper
def _governor_spare(we, s, wot_n, wot_t, fr_n, fr_t):
    """:func:`engine_torque`'s torque to the driveline with the pedal released (the idle governor's alone), the
    same arithmetic without the slopes: what the idle-speed bisection evaluates thirty times a call."""
    n = we * RPM
    twot = interp1(n, wot_n, wot_t)
    tfr = interp1(n, fr_n, fr_t)
    span = twot + tfr
    gov = (s[S_IDLE] - n) / s[S_GOV_BAND]
    if gov >= 1.0:
        gov = 1.0
    eff = 0.0
    if gov > 0.0:
        eff = gov
    if n > s[S_MAXRPM] and eff > 0.0:
        eff = max(0.0, eff * (1.0 - (n - s[S_MAXRPM]) / 50.0))
    t_acc = s[S_ACC_W] / max(we, 10.0)
    return (eff * span - tfr) - t_acc


@helper
def engine_torque(we, pedal, s, wot_n, wot_t, fr_n, fr_t):
    """Engine torque to the driveline [N·m] after accessories, its brake torque [N·m], friction [N·m], effective
    pedal [0-1] (driver or idle governor), the governor's stiffness -dT/dw [N·m·s] (study §5.1 idle control) and
    the torque curve's own slope -dT/dw at fixed pedal [N·m·s] (for the semi-implicit engine update)."""
    n = we * RPM
    twot = interp1(n, wot_n, wot_t)
    tfr = interp1(n, fr_n, fr_t)
    span = twot + tfr
    gov = (s[S_IDLE] - n) / s[S_GOV_BAND]
    k_gov = 0.0
    if gov > 0.0:
        if gov >= 1.0:
            gov = 1.0
        else:
            k_gov = span / s[S_GOV_BAND] * RPM
    eff = pedal
    if gov > pedal:
        eff = gov
    else:
        k_gov = 0.0
    if n > s[S_MAXRPM] and eff > 0.0:  # high-idle governor: no fuel above the rated speed
        eff = max(0.0, eff * (1.0 - (n - s[S_MAXRPM]) / 50.0))
    t_acc = s[S_ACC_W] / max(we, 10.0)
    t_brake = eff * span - tfr
    d_wot = interp1(n + 1.0, wot_n, wot_t) - twot
    d_fr = interp1(n + 1.0, fr_n, fr_t) - tfr
    k_curve = -(eff * (d_wot + d_fr) - d_fr) * RPM
    return t_brake - t_acc, t_brake, tfr, eff, k_gov, k_curve


@helper
def fuel_rate(we, t_brake, eff, s, fs, ft, ftab, overrun_s):
    """Fuel rate [kg/h]: the map at (speed, brake torque) while fuelled; on overrun (``overrun_s`` [s] into it)
    zero with the cut-off on (study §5.1) above its engine speed and after its delay, otherwise the fuelled-overrun
    rate (the map's idle quantity unless given)."""
    n = we * RPM
    if eff <= 0.0:
        if s[S_CUTOFF] > 0.5 and n > s[S_CUTOFF_RPM] and overrun_s >= s[S_CUTOFF_DELAY_S]:
            return 0.0
        if s[S_OVERRUN_KGPH] >= 0.0:
            return s[S_OVERRUN_KGPH]
        return fuel_kgph(s[S_IDLE], 0.0, fs, ft, ftab)
    return fuel_kgph(n, max(t_brake, 0.0), fs, ft, ftab)


@helper
def resistance(v, x, s, grade_d, grade_f):
    """Road load [N] (f0 + f1 V + f2 V², study §6.1, with the aero part on the relative wind and the tyre
    warm-up factor on f0 and f1), grade force [N] (study §4.2 D_g = M g dh/ds) and grade [fraction]."""
    vk = v * KPH_PER_MPS
    warm = 1.0 + s[S_RRA] * math.exp(-x / s[S_RRD]) if s[S_RRA] != 0.0 else 1.0  # (1.0 either way without it)
    vr = vk + s[S_WIND]
    f_rl = (s[S_F0] + s[S_F1] * vk) * warm + s[S_F2M] * vk * vk + s[S_F2A] * vr * abs(vr)
    pos = x + s[S_START]
    if s[S_LAP] > 0.0:
        pos = pos - s[S_LAP] * math.floor(pos / s[S_LAP])
    grade = interp1(pos, grade_d, grade_f)
    return f_rl, s[S_MASS] * s[S_G] * grade, grade


@helper
def _shift_logic(gear, shift_timer, wait_s, vk, s, up, down, load):
    """Speed-based schedule with the hysteresis of its up/down speeds; one shift at a time (study §4.4). A shift
    starts once its speed has been passed for ``S_SHIFT_DELAY_S`` (the gearbox's hold before it requests; 0: at
    once); ``wait_s`` [s] is how long it has been passed (up > 0, down < 0). A load-dependent schedule moves both
    speeds up by ``S_SHIFT_LOAD`` [km/h] x load (pedal, 0-1); 0 by default. Returns (gear, shift timer, wait,
    whether a shift started)."""
    if shift_timer > 0.0:
        return gear, shift_timer - s[S_DT], 0.0, False
    lift = s[S_SHIFT_LOAD] * load
    if gear < int(s[S_TOP]) and vk > up[gear - 1] + lift:
        wait_s = max(wait_s, 0.0) + s[S_DT]
        if wait_s >= s[S_SHIFT_DELAY_S]:
            return gear + 1, s[S_SHIFT_S], 0.0, True
        return gear, 0.0, wait_s, False
    if gear > int(s[S_LAUNCH]) and vk < down[gear - 1] + lift:
        wait_s = min(wait_s, 0.0) - s[S_DT]
        if -wait_s >= s[S_SHIFT_DELAY_S]:
            return gear - 1, s[S_SHIFT_S], 0.0, True
        return gear, 0.0, wait_s, False
    return gear, 0.0, 0.0, False


@helper
def _book(e, engine_j, t_acc, w_mean, f_rl, f_gr, f_brake, v_mean, t_c, t_p, win_mean, gear_eff, f_wheel,
          converter_mode, dt):
    """Add one step to the energy book [J], each term from its own law at the step's mean speeds: engine work,
    accessories, road load, grade, brakes, gearbox (efficiency on the transmitted torque), transfer case and
    axle, and the converter (pump - turbine power) or clutch (torque x slip) loss."""
    e[C_E_ENGINE] += engine_j
    e[C_E_ACC] += t_acc * w_mean * dt
    e[C_E_ROAD] += f_rl * v_mean * dt
    e[C_E_GRADE] += f_gr * v_mean * dt
    e[C_E_BRAKE] += f_brake * v_mean * dt
    p_in = t_c * win_mean
    p_gear_out = p_in * (gear_eff if t_c >= 0.0 else 1.0 / gear_eff)
    e[C_E_GEARBOX] += (p_in - p_gear_out) * dt
    e[C_E_AXLE] += (p_gear_out - f_wheel * v_mean) * dt
    if converter_mode:
        e[C_E_CONV] += (t_p * w_mean - t_c * win_mean) * dt
    else:
        e[C_E_CLUTCH] += t_p * (w_mean - win_mean) * dt


@helper
def _record(o, e, time_s, speed_kph, target_kph, rpm, torque_nm, friction_nm, pedal_pct, brake_n, fuel_kgph, gear,
            lockup, mode, dist_m, grade_pct, wheel_n, limited, shifting, fuel_cum_g, ke_vehicle_j, ke_engine_j):
    """Write one output sample (10 Hz row) of the solvers."""
    o[C_TIME], o[C_SPEED], o[C_TARGET], o[C_RPM] = time_s, speed_kph, target_kph, rpm
    o[C_TORQUE], o[C_FRICTION], o[C_PEDAL], o[C_BRAKE] = torque_nm, friction_nm, pedal_pct, brake_n
    o[C_FUEL], o[C_GEAR], o[C_LOCKUP], o[C_MODE] = fuel_kgph, gear, lockup, mode
    o[C_DIST], o[C_GRADE], o[C_FWHEEL], o[C_LIMITED] = dist_m, grade_pct, wheel_n, limited
    o[C_SHIFTING], o[C_FUELCUM] = shifting, fuel_cum_g
    for c in range(C_E_ENGINE, C_KE_VEH):
        o[c] = e[c]
    o[C_KE_VEH], o[C_KE_ENG] = ke_vehicle_j, ke_engine_j


@njit(cache=True, nogil=True)
def run_dynamic(s, wot_n, wot_t, fr_n, fr_t, fs, ft, ftab, g_ratio, g_eff, g_j, up, down, lockup, sr_tab, tr_tab,
                k_tab, grade_d, grade_f, target_kph, n_steps, stride):
    """Forward solver: a driver PID on the speed error [km/h] sets pedal [%] and brake (study §5, §6.3)."""
    dt = s[S_DT]
    r = s[S_RADIUS]
    m_out = s[S_MASS] + s[S_JWHEEL] / (r * r)
    n_out = (n_steps + stride - 1) // stride
    out = np.zeros((n_out, N_CHANNELS))
    la = int(round(s[S_LOOKAHEAD_S] / dt))
    v = s[S_V0_KPH] / 3.6
    x = 0.0
    neutral = s[S_NEUTRAL] > 0.5
    auto = s[S_AUTO] > 0.5
    gear = int(s[S_LAUNCH])
    we = s[S_IDLE] / RPM
    mode = CONVERTER if auto else OPEN
    if neutral:
        mode = OPEN
    shift_timer = 0.0
    shift_wait_s = 0.0
    lock_timer = 0.0
    integ = 0.0
    e_prev = 0.0
    fuel_cum = 0.0
    overrun_s = 0.0  # [s] time on overrun so far (the fuel cut-off's delay)
    alpha_prev = 0.0  # engine acceleration of the last step [rad/s²], for the mid-step torque prediction
    mode_prev = mode
    e = np.zeros(N_CHANNELS)  # cumulative energies [J] in the C_E_* slots
    for k in range(n_steps):
        vk = v * KPH_PER_MPS
        idx = max(min(k + la, n_steps - 1), 0)  # look-ahead (>0) or reaction delay (<0)
        vt = target_kph[idx]
        # --- driver ---------------------------------------------------------------------------------------
        pedal = 0.0
        brake = 0.0
        if not neutral:
            err = vt - vk
            u = s[S_KP] * err + s[S_KI] * integ + s[S_KD] * (err - e_prev) / dt
            if not ((u >= 100.0 and err > 0.0) or (u <= -100.0 and err < 0.0)):  # anti-windup
                integ += err * dt
            e_prev = err
            pedal = min(max(u / 100.0, 0.0), 1.0)
            brake = min(max(-u / 100.0, 0.0), 1.0)
            if vt <= 0.0 and vk < 1.0:  # stopped or stopping at the end of a phase: hold the brake
                pedal = 0.0
                brake = 1.0
                integ = 0.0
        if vk > s[S_LIMIT] - s[S_LIMIT_BAND]:  # road-speed limiter
            pedal = min(pedal, max(0.0, (s[S_LIMIT] - vk) / s[S_LIMIT_BAND]))
        # --- gearbox --------------------------------------------------------------------------------------
        shifting = False
        if not neutral:
            old_gear = gear
            gear, shift_timer, shift_wait_s, started = _shift_logic(gear, shift_timer, shift_wait_s, vk, s, up, down,
                                                                     pedal)
            shifting = shift_timer > 0.0
            if started:
                # the gearbox input inertia re-meshes: its kinetic energy change goes to the synchroniser/clutch
                e[C_E_SYNC] += 0.5 * (g_j[old_gear - 1] - g_j[gear - 1]) * we * we
        ratio = g_ratio[gear - 1] * s[S_AXLE]
        eta = g_eff[gear - 1] * s[S_ETA_AXLE]
        j_in = s[S_JENG] + g_j[gear - 1]
        w_in = ratio * v / r  # gearbox input speed [rad/s]
        # --- coupling mode --------------------------------------------------------------------------------
        if neutral:
            mode = OPEN
        elif auto:
            lock_speed = lockup[gear - 1]
            if mode == LOCKED or mode == SLIP:
                if vk < lock_speed - s[S_LOCKUP_HYST] or w_in * RPM < s[S_IDLE] - 2.0 * s[S_GOV_BAND]:
                    mode = CONVERTER
                elif shifting and mode == LOCKED:
                    mode = SLIP
                    lock_timer = shift_timer
            elif vk > lock_speed and w_in * RPM > s[S_IDLE] - s[S_GOV_BAND]:
                mode = SLIP
                lock_timer = s[S_LOCKUP_S]
        else:
            if shifting and s[S_INTERRUPT] > 0.5:
                mode = OPEN
                lock_timer = 0.0
            elif mode == LOCKED and w_in * RPM < s[S_IDLE] - 2.0 * s[S_GOV_BAND]:
                mode = OPEN
            elif mode == OPEN and (pedal > 0.0 or w_in * RPM > s[S_IDLE]):
                mode = SLIP
                lock_timer = s[S_LOCKUP_S]
        # --- engine command -------------------------------------------------------------------------------
        f_rl, f_gr, grade = resistance(v, x, s, grade_d, grade_f)
        launch = (not auto) and mode == SLIP and w_in * RPM < s[S_LAUNCH_RPM]
        ped_e = pedal
        if not auto and mode == OPEN and shifting:
            # AMT: the clutch is open and the ECU brings the engine to the new gear's speed by the end of the
            # shift (fuel only to speed it up: a falling engine is left to its friction)
            w_sync = max(w_in, s[S_IDLE] / RPM)
            n_now = we * RPM
            span_now = interp1(n_now, wot_n, wot_t) + interp1(n_now, fr_n, fr_t)
            t_need = j_in * (w_sync - we) / max(shift_timer, dt) + interp1(n_now, fr_n, fr_t) \
                + s[S_ACC_W] / max(we, 10.0)
            ped_e = min(max(t_need / span_now, 0.0), 1.0) if span_now > 0.0 else 0.0
        # engine torque at the predicted mid-step speed (second order in the step on a steep full-load curve);
        # only while the coupling mode is unchanged, so no shift or lock-up jump enters the prediction
        w_eval = we
        if mode == mode_prev and mode == LOCKED and not shifting:
            w_eval = we + min(max(0.5 * alpha_prev * dt, -10.0), 10.0)
        t_e, t_brake, t_fr, eff, k_gov, k_curve = engine_torque(w_eval, ped_e, s, wot_n, wot_t, fr_n, fr_t)
        f_brake = brake * s[S_BRAKE]
        # --- coupling torque and the step -----------------------------------------------------------------
        t_c = 0.0  # torque into the gearbox input [N·m]
        t_p = 0.0  # torque taken off the engine [N·m]
        we_new = we
        v_new = v
        f_ext = f_rl + f_gr + f_brake if v > 0.0 else f_gr
        locked_now = False
        if mode == SLIP or mode == LOCKED:
            # try the rigid solution: engine and input shaft end the step at the same speed
            for attempt in range(2):
                eta_s = eta if attempt == 0 else 1.0 / eta
                num = (we - w_in) / dt + t_e / j_in + ratio * f_ext / (r * m_out)
                t_lock = num / (1.0 / j_in + ratio * ratio * eta_s / (r * r * m_out))
                if (t_lock >= 0.0) == (attempt == 0):
                    break
            cap = s[S_CLUTCH_CAP]
            slip = we - w_in
            # slip after this step if the clutch passed the engine torque: a sign change means it closes now
            closing = (slip - dt * ratio * (t_e * ratio * eta / r - f_ext) / (r * m_out)) * slip <= 0.0
            can_lock = w_in * RPM >= s[S_IDLE] - s[S_GOV_BAND] and abs(t_lock) <= cap
            if mode == LOCKED or (can_lock and (lock_timer <= dt or closing or abs(slip) < 1.0)):
                t_c = t_lock
                mode = LOCKED
                locked_now = True
            else:
                if launch:
                    # AMT launch: the clutch is modulated to bring the engine to its launch speed, which rises
                    # with the pedal from idle to the clutch's launch speed; it passes the rest of the torque
                    w_tgt = (s[S_IDLE] + pedal * (s[S_LAUNCH_RPM] - s[S_IDLE])) / RPM
                    t_c = t_e + j_in * (we - w_tgt) / 0.2
                else:
                    t_c = t_e + j_in * slip / max(lock_timer, dt)
                if slip >= 0.0:
                    t_c = min(max(t_c, 0.0), cap)
                else:
                    t_c = max(min(t_c, 0.0), -cap)
                lock_timer -= dt
            t_p = t_c
        elif mode == CONVERTER:
            tp0, tt0, dtp = converter(we, w_in, sr_tab, tr_tab, k_tab)
            # trapezoidal in the pump law and the torque curve (second order), implicit in the governor (stiff)
            k_eng = k_gov + 0.5 * k_curve
            we_new = we + dt * (t_e - tp0) / (j_in + dt * (0.5 * dtp + k_eng))
            t_p = t_e - k_eng * (we_new - we) - j_in * (we_new - we) / dt
            t_c = tt0 * (t_p / tp0) if abs(tp0) > 1e-9 else 0.0
        # engine side
        k_eng = k_gov + 0.5 * k_curve
        if mode == CONVERTER:
            t_e = t_e - k_eng * (we_new - we)
        elif locked_now:
            pass
        else:
            we_new = we + dt * (t_e - t_p) / (j_in + dt * k_eng)
            t_e = t_e - k_eng * (we_new - we)
        # output side
        eta_s = eta if t_c >= 0.0 else 1.0 / eta
        f_wheel = t_c * ratio * eta_s / r
        if v > 0.0:
            v_new = v + dt * (f_wheel - f_ext) / m_out
            if v_new < 0.0:  # brakes and road load stop the truck within the step: they do no more than that
                f_brake = max(0.0, f_brake + v_new * m_out / dt)
                v_new = 0.0
        else:
            f_static = f_brake + s[S_F0]
            drive = f_wheel - f_gr
            if drive > f_static:
                v_new = dt * (drive - f_static) / m_out
                f_brake_eff = f_brake
            else:
                v_new = 0.0
                f_brake_eff = 0.0
            f_brake = f_brake_eff
            f_rl = s[S_F0] if v_new > 0.0 else 0.0
        if locked_now:
            we_new = ratio * v_new / r
        # --- energy book (mean speeds of the step) --------------------------------------------------------
        w_mean = 0.5 * (we + we_new)
        v_mean = 0.5 * (v + v_new)
        win_mean = ratio * v_mean / r
        t_acc = s[S_ACC_W] / max(we, 10.0)
        _book(e, (t_e + t_acc) * w_mean * dt, t_acc, w_mean, f_rl, f_gr, f_brake, v_mean, t_c, t_p, win_mean,
              g_eff[gear - 1], f_wheel, mode == CONVERTER, dt)
        overrun_s = overrun_s + dt if eff <= 0.0 else 0.0
        ff = fuel_rate(we, t_brake, eff, s, fs, ft, ftab, overrun_s)
        fuel_cum += ff / KGPH_S_PER_G * dt
        alpha_prev = (max(we_new, 1.0) - we) / dt
        mode_prev = mode
        v = v_new
        we = max(we_new, 1.0)
        x += v_mean * dt
        if (k + 1) % stride == 0 or k == 0:
            row = (k + 1) // stride if k > 0 else 0
            if row < n_out:
                # at full load: full pedal with the driveline transmitting (not an AMT shift's interruption)
                limited = pedal >= 0.999 and not neutral and mode != OPEN
                _record(out[row], e, (k + 1) * dt if k > 0 else 0.0, v * KPH_PER_MPS,
                        target_kph[min(k + 1, n_steps - 1)],
                        we * RPM, t_e + t_acc, t_fr, 100.0 * pedal, f_brake, ff, 0.0 if neutral else gear,
                        1.0 if (auto and mode == LOCKED) else 0.0, mode, x, 100.0 * grade, f_wheel,
                        1.0 if limited else 0.0, 1.0 if shifting else 0.0, fuel_cum, 0.5 * m_out * v * v,
                        0.5 * j_in * we * we)
    return out


@helper
def _idle_spare(we, w_in, s, wot_n, wot_t, fr_n, fr_t, sr_tab, tr_tab, k_tab, loaded):
    """The governor's torque less friction, accessories and, when ``loaded``, the converter's pump torque at input
    speed ``w_in`` [N·m]: it falls with engine speed ``we`` [rad/s]."""
    spare = _governor_spare(we, s, wot_n, wot_t, fr_n, fr_t)
    if loaded:
        tp, _tt, _d = converter(we, w_in, sr_tab, tr_tab, k_tab)
        spare -= tp
    return spare


@helper
def _governed_idle(w_in, s, wot_n, wot_t, fr_n, fr_t, sr_tab, tr_tab, k_tab, loaded):
    """Engine speed [rad/s] where the idle governor (``engine_torque``'s proportional band) carries the engine's
    friction and accessories and, when ``loaded``, the converter's pump torque at input speed ``w_in``: the speed
    the dynamic solver settles at, so that both solvers idle alike (:func:`_falling_root` in the governor's band:
    the governor's torque falls and the load rises with engine speed)."""
    lo = max(s[S_IDLE] - s[S_GOV_BAND], 1.0) / RPM
    hi = s[S_IDLE] / RPM
    f_lo = _idle_spare(lo, w_in, s, wot_n, wot_t, fr_n, fr_t, sr_tab, tr_tab, k_tab, loaded)
    if f_lo <= 0.0:
        return lo
    f_hi = _idle_spare(hi, w_in, s, wot_n, wot_t, fr_n, fr_t, sr_tab, tr_tab, k_tab, loaded)
    if f_hi > 0.0:
        return hi
    side = 0
    for _ in range(ROOT_ITERATIONS):
        x = _falsi(lo, hi, f_lo, f_hi)
        fx = _idle_spare(x, w_in, s, wot_n, wot_t, fr_n, fr_t, sr_tab, tr_tab, k_tab, loaded)
        if fx > 0.0:
            lo, f_lo = x, fx
            if side == 1:
                f_hi *= 0.5
            side = 1
        else:
            hi, f_hi = x, fx
            if side == -1:
                f_lo *= 0.5
            side = -1
        if fx == 0.0:
            return x
        if hi - lo <= ROOT_TOL_RAD_S:
            break
    return 0.5 * (lo + hi)


@helper
def _falsi(lo, hi, f_lo, f_hi):
    """The Illinois method's next point in [lo, hi] (where f changes sign), halfway where the secant leaves it."""
    x = (lo * f_hi - hi * f_lo) / (f_hi - f_lo) if f_hi != f_lo else 0.5 * (lo + hi)
    if not (lo < x < hi):
        x = 0.5 * (lo + hi)
    return x


@helper
def _quasi_static_converter(w_in, t_need, s, wot_n, wot_t, fr_n, fr_t, sr_tab, tr_tab, k_tab, w_stand):
    """Kinematic converter phase: (engine speed [rad/s], turbine torque [N·m]). The engine idles (at its governed
    speed under the converter's load; ``w_stand`` [rad/s] is that speed at rest, computed once per run) when the
    idling converter already passes the needed torque (it then passes its idle torque), else it sits at the speed
    where the converter passes ``t_need``."""
    _tp, tt_set, _d = converter(s[S_IDLE] / RPM, w_in, sr_tab, tr_tab, k_tab)
    if t_need <= tt_set:  # the governed speed is below the set speed, so it passes less: it may idle
        w_idle = w_stand if w_in <= 0.0 else _governed_idle(w_in, s, wot_n, wot_t, fr_n, fr_t, sr_tab, tr_tab, k_tab,
                                                              True)
        _tp, tt_idle, _d = converter(w_idle, w_in, sr_tab, tr_tab, k_tab)
        if t_need <= tt_idle:
            return w_idle, tt_idle
    return _converter_engine_speed(w_in, t_need, s, sr_tab, tr_tab, k_tab), t_need


@helper
def _converter_engine_speed(wt, tt_need, s, sr_tab, tr_tab, k_tab):
    """Engine speed [rad/s] at which the converter passes turbine torque ``tt_need`` at turbine speed ``wt``
    (turbine torque rises with engine speed at fixed turbine speed: the Illinois method on a bracket, to
    ``ROOT_TOL_RAD_S``; the bracket's end where the torque is not reached in it)."""
    lo = max(wt / sr_tab[sr_tab.size - 1], 1.0)
    hi = s[S_MAXRPM] * 1.2 / RPM
    f_lo = converter(lo, wt, sr_tab, tr_tab, k_tab)[1] - tt_need
    if f_lo >= 0.0:
        return lo
    f_hi = converter(hi, wt, sr_tab, tr_tab, k_tab)[1] - tt_need
    if f_hi < 0.0:
        return hi
    side = 0
    for _ in range(ROOT_ITERATIONS):
        x = _falsi(lo, hi, f_lo, f_hi)
        fx = converter(x, wt, sr_tab, tr_tab, k_tab)[1] - tt_need
        if fx < 0.0:
            lo, f_lo = x, fx
            if side == -1:
                f_hi *= 0.5
            side = -1
        else:
            hi, f_hi = x, fx
            if side == 1:
                f_lo *= 0.5
            side = 1
        if fx == 0.0:
            return x
        if hi - lo <= ROOT_TOL_RAD_S:
            break
    return 0.5 * (lo + hi)


@njit(cache=True, nogil=True)
def run_kinematic(s, wot_n, wot_t, fr_n, fr_t, fs, ft, ftab, g_ratio, g_eff, g_j, up, down, lockup, sr_tab, tr_tab,
                  k_tab, grade_d, grade_f, target_kph, n_steps, stride, state):
    """Backward solver: the trace is imposed and the engine must deliver (study §5 'kinematic method'). The
    converter phase is quasi-static (engine at the speed where the converter passes the needed torque); the
    engine-side inertia is accounted for through the change of its kinetic energy between steps.

    ``state`` (``n_steps`` x ``N_STATE`` or 0 rows: not kept) receives each step's engine speed, brake torque and
    load, what :func:`kinematic_fuel` needs to fuel the same run again under other fuel settings."""
    dt = s[S_DT]
    r = s[S_RADIUS]
    m_out = s[S_MASS] + s[S_JWHEEL] / (r * r)
    n_out = (n_steps + stride - 1) // stride
    out = np.zeros((n_out, N_CHANNELS))
    auto = s[S_AUTO] > 0.5
    gear = int(s[S_LAUNCH])
    shift_timer = 0.0
    shift_wait_s = 0.0
    we_prev = s[S_IDLE] / RPM
    ke_eng_prev = 0.5 * (s[S_JENG] + g_j[gear - 1]) * we_prev * we_prev
    x = 0.0
    fuel_cum = 0.0
    overrun_s = 0.0  # [s] time on overrun so far (the fuel cut-off's delay)
    e = np.zeros(N_CHANNELS)
    eff_prev = 0.0
    mode = CONVERTER if auto else OPEN
    slip_left_s = 0.0  # [s] lock-up clutch slip still to go
    slip_total_s = 0.0
    we_slip0 = -1.0  # [rad/s] engine speed where the slip began (< 0: the converter's at the step it began)
    ratio_from = 0.0  # overall ratio of the gear a shift leaves (0: the slip is a lock-up engagement)
    # the governed idle at rest in the converter and with the clutch open (the same at every step of a run)
    w_stand = _governed_idle(0.0, s, wot_n, wot_t, fr_n, fr_t, sr_tab, tr_tab, k_tab, True)
    w_open = _governed_idle(0.0, s, wot_n, wot_t, fr_n, fr_t, sr_tab, tr_tab, k_tab, False)
    we = s[S_IDLE] / RPM
    for k in range(n_steps):
        v = target_kph[k] / 3.6
        v_next = target_kph[min(k + 1, n_steps - 1)] / 3.6
        vk = v * KPH_PER_MPS
        a = (v_next - v) / dt
        v_mean = 0.5 * (v + v_next)
        gear_before = gear
        gear, shift_timer, shift_wait_s, started = _shift_logic(gear, shift_timer, shift_wait_s, vk, s, up, down,
                                                                 eff_prev)
        ratio = g_ratio[gear - 1] * s[S_AXLE]
        eta = g_eff[gear - 1] * s[S_ETA_AXLE]
        j_in = s[S_JENG] + g_j[gear - 1]
        w_in = ratio * v / r
        win_mean = ratio * v_mean / r
        f_rl, f_gr, grade = resistance(v, x, s, grade_d, grade_f)
        if v_mean <= 0.0:
            f_rl = 0.0
            f_gr = 0.0
        f_need = m_out * a + f_rl + f_gr
        if auto:
            # the dynamic solver's lock-up logic: unlock below the lock-up speed less the hysteresis; lock after
            # an engagement of S_LOCKUP_S; slip the lock-up clutch through a shift. While it slips the engine
            # moves linearly from the old gear's speed (a shift) or from the converter's (an engagement) to the input
            # shaft's speed.
            lock_speed = lockup[gear - 1]
            if mode == LOCKED or mode == SLIP:
                if vk < lock_speed - s[S_LOCKUP_HYST] or w_in * RPM < s[S_IDLE] - 2.0 * s[S_GOV_BAND]:
                    mode = CONVERTER
                    slip_left_s = 0.0
                elif started and mode == LOCKED:
                    mode = SLIP
                    slip_left_s = shift_timer
                    slip_total_s = shift_timer
                    we_slip0 = we  # the previous step's engine speed, in the old gear
                    ratio_from = g_ratio[gear_before - 1] * s[S_AXLE]
            elif vk > lock_speed and w_in * RPM > s[S_IDLE] - s[S_GOV_BAND]:
                mode = SLIP
                slip_left_s = s[S_LOCKUP_S]
                slip_total_s = s[S_LOCKUP_S]
                we_slip0 = -1.0  # from the converter's speed
                ratio_from = 0.0
            if mode == SLIP:
                slip_left_s -= dt
                if slip_left_s <= 0.0:
                    mode = LOCKED
        else:
            mode = LOCKED if w_in * RPM >= s[S_LAUNCH_RPM] or (w_in * RPM > s[S_IDLE] and a <= 0.0) else SLIP
            if mode == SLIP and f_need <= 0.0:
                mode = OPEN
        # torque at the gearbox input that the trace needs
        t_need = f_need * r / (ratio * (eta if f_need >= 0.0 else 1.0 / eta))
        if mode == LOCKED:
            we = w_in
            we_mean = win_mean
            t_c = t_need
        elif mode == CONVERTER:
            we, t_c = _quasi_static_converter(w_in, t_need, s, wot_n, wot_t, fr_n, fr_t, sr_tab, tr_tab, k_tab,
                                              w_stand)
            we_mean = we
        elif mode == SLIP and auto:  # lock-up clutch slipping: engagement or a shift
            if we_slip0 < 0.0:
                we_slip0, _t = _quasi_static_converter(w_in, t_need, s, wot_n, wot_t, fr_n, fr_t, sr_tab,
                                                       tr_tab, k_tab, w_stand)
            frac = min(max(slip_left_s / slip_total_s, 0.0), 1.0) if slip_total_s > 0.0 else 0.0
            # a power shift moves the engine from the old ratio's speed to the new one's as the clutches swap (both
            # turn with the vehicle); an engagement from the converter's speed at its start
            w_from = ratio_from * v / r if ratio_from > 0.0 else we_slip0
            we = w_in + (w_from - w_in) * frac
            we_mean = we
            t_c = t_need
        elif mode == SLIP:  # AMT launch: engine at launch speed, clutch slipping
            we = s[S_LAUNCH_RPM] / RPM
            we_mean = we
            t_c = t_need
        else:  # clutch open: the engine idles with its own friction and accessories only
            we = w_open
            we_mean = we
            t_c = 0.0
        if mode == CONVERTER:
            t_p, t_t, _d = converter(we, w_in, sr_tab, tr_tab, k_tab)
            t_c = t_t
        else:
            t_p = t_c
        # engine: what it must deliver, limited below by motoring (then the service brake takes the rest)
        n = we * RPM
        twot = interp1(n, wot_n, wot_t)
        tfr = interp1(n, fr_n, fr_t)
        t_acc = s[S_ACC_W] / max(we, 10.0)
        ke_eng = 0.5 * j_in * we * we
        t_inertia = (ke_eng - ke_eng_prev) / (we_mean * dt) if we_mean > 1.0 else 0.0
        t_min = -tfr - t_acc
        # a power upshift (pulling, to a lower ratio) releases the engine's inertia: the share S_SHIFT_INERTIA
        # reaches the output (the engine gives that much less), the rest the clutches take as heat
        shift_release = mode == SLIP and auto and ratio_from > ratio and t_inertia < 0.0 and t_p > 0.0
        t_passed = s[S_SHIFT_INERTIA] * t_inertia if shift_release else t_inertia
        t_e = t_p + t_passed
        if t_e < t_min and mode != CONVERTER:
            t_e = t_min
            t_c = t_e - t_passed
            t_p = t_c
        eta_s = eta if t_c >= 0.0 else 1.0 / eta
        f_wheel = t_c * ratio * eta_s / r
        f_brake = f_wheel - f_need if v_mean > 0.0 else 0.0
        if f_brake < 0.0:
            f_brake = 0.0
        limited = t_e + t_acc > twot + 1e-6
        span = twot + tfr
        eff = min(max((t_e + t_acc + tfr) / span, 0.0), 1.0) if span > 0.0 else 0.0
        eff_prev = eff
        t_brake = t_e + t_acc
        overrun_s = overrun_s + dt if eff <= 0.0 else 0.0
        ff = fuel_rate(we, t_brake, eff, s, fs, ft, ftab, overrun_s)
        fuel_cum += ff / KGPH_S_PER_G * dt
        if state.shape[0] > 0:
            state[k, ST_WE], state[k, ST_TBRAKE], state[k, ST_EFF], state[k, ST_FUEL] = we, t_brake, eff, ff
        # energy book
        _book(e, (t_e - t_inertia + t_acc) * we_mean * dt + (ke_eng - ke_eng_prev), t_acc, we_mean, f_rl, f_gr,
              f_brake, v_mean, t_c, t_p, win_mean, g_eff[gear - 1], f_wheel, mode == CONVERTER, dt)
        if shift_release:  # what the clutches took of the released inertia
            e[C_E_CLUTCH] += (t_e - t_inertia - t_p) * we_mean * dt
        ke_eng_prev = ke_eng
        # the wheel force that the trace needs is what the driveline and brakes give: the balance uses f_need
        # for the vehicle (m_out a = f_wheel - f_brake - f_rl - f_gr)
        x += v_mean * dt
        if (k + 1) % stride == 0 or k == 0:
            row = (k + 1) // stride if k > 0 else 0
            if row < n_out:
                speed = v_next * KPH_PER_MPS if k > 0 else v * KPH_PER_MPS
                # the engine speed at the recorded time, as the speed: a locked engine turns with the input
                # shaft at the step's end (the dynamic solver records its state there too)
                we_rec = we
                if k > 0 and mode == LOCKED:
                    we_rec = ratio * v_next / r
                _record(out[row], e, (k + 1) * dt if k > 0 else 0.0, speed, speed, we_rec * RPM, t_brake, tfr,
                        100.0 * eff, f_brake, ff, gear, 1.0 if (auto and mode == LOCKED) else 0.0, mode, x,
                        100.0 * grade, f_wheel, 1.0 if limited else 0.0, 1.0 if shift_timer > 0.0 else 0.0, fuel_cum,
                        0.5 * m_out * v_next * v_next, ke_eng)
    return out


@njit(cache=True, nogil=True)
def kinematic_fuel(s, fs, ft, ftab, state, fuel_kgph, fuel_cum_g, stride):
    """Fuel a kinematic run again: ``fuel_kgph`` and ``fuel_cum_g`` (one value per output sample) get the fuel rate
    and cumulative fuel that :func:`run_kinematic` would record under the fuel settings of ``s`` (cut-off, its
    speed and delay, the fuelled-overrun rate), from the run's per-step ``state``. Nothing else of the run depends
    on them (the trace is imposed and the fuel does not act back), and the arithmetic is the solver's in its order,
    so the values are a new run's bit for bit. A fuelled step's rate is the map's whatever those settings are: the
    run's own is taken."""
    dt = s[S_DT]
    n_out = fuel_kgph.size
    fuel_cum = 0.0
    overrun_s = 0.0
    for k in range(state.shape[0]):
        eff = state[k, ST_EFF]
        overrun_s = overrun_s + dt if eff <= 0.0 else 0.0
        ff = state[k, ST_FUEL] if eff > 0.0 else fuel_rate(state[k, ST_WE], state[k, ST_TBRAKE], eff, s, fs, ft, ftab,
                                                             overrun_s)
        fuel_cum += ff / KGPH_S_PER_G * dt
        if (k + 1) % stride == 0 or k == 0:
            row = (k + 1) // stride if k > 0 else 0
            if row < n_out:
                fuel_kgph[row] = ff
                fuel_cum_g[row] = fuel_cum
