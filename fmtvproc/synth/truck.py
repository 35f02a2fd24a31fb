"""The independent truth truck: a heavy truck's own forward physics, written apart from the analysis simulator.

``fmtvproc.sim`` is the analysis model; every estimator and the gap stage read the world through it. A truth
made by that simulator (the shipped sample's, ``synth.hidden``'s) agrees with the model in form, so it cannot
show what happens on a truck that is not the model (issue 18). This truck shares no code with ``fmtvproc.sim``
and differs from it in form wherever a real truck would:

- engine: indicated torque from pedal or an idle governor of its own, friction of a quadratic form, fuel from an
  indicated efficiency with an exponential part-load loss (neither the nine-term polynomial nor a Willans line);
  overrun fuel cut-off only above an engine-speed threshold and after a delay, fuelled overrun below it at an
  idle quantity per revolution;
- converter: a capacity factor K(SR) = K_stall / sqrt(1 - (SR/SR_c)^p) and a linear torque ratio, lock-up per
  gear at speeds of its own, engaged over a slipping clutch;
- gearbox: speed-based shifts that wait ``shift_delay_s`` after the threshold, take ``shift_s`` with the
  engine's torque above its losses cut to ``shift_torque_frac`` (the gearbox's torque management) and the engine
  slipping between the two ratios;
- road: rolling resistance scaling with the carried mass and with temperature as exp(-k (T - 20)), aero drag
  with yaw Cd(Y) = Cd0 (1 + g sin²Y) in the day's gusting wind on the oval's headings, the oval's grade;
- a driver with feed-forward and a reaction delay, service brakes, a road-speed limiter of its own form.

Units SI inside the loop (m, s, kg, N, N·m, rad/s, W); speeds in km/h and rpm where tables use them. Pure
computation: ``drive`` returns a 10 Hz table of the truck's true channels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
from numba import njit

from fmtvproc.constants import KPH_PER_MPS

#: [m/s²] standard gravity
G_MPS2 = 9.80665
#: [J/kg] lower heating value of the diesel (configs/fuels/df2.toml: 42.8 MJ/kg)
LHV_J_PER_KG = 42.8e6
#: [s] the truck's integration step and the output period
STEP_S = 0.01
OUTPUT_S = 0.1
RAD_S_PER_RPM = math.pi / 30.0


@dataclass(frozen=True)
class Truck:
    """Every physical parameter of the truth truck (one campaign); arrays are per gear (index gear - 1)."""

    # vehicle
    mass_kg: float
    wheel_inertia_kgm2: float
    rolling_radius_m: float
    axle_ratio: float
    axle_efficiency: float
    brake_capacity_n: float
    # road load at 20 °C: rolling A + B V (scaled with mass and temperature), mechanical C V², aero with yaw
    rolling_a_n: float
    rolling_b_n_per_kph: float
    mech_c_n_per_kph2: float
    rolling_temp_coeff_per_c: float  # rolling and mechanical drag x exp(-k (T - 20))
    frontal_area_m2: float
    cd_zero_yaw: float
    cd_yaw_gain: float
    # engine
    engine_inertia_kgm2: float
    idle_speed_rpm: float
    max_speed_rpm: float
    reference_torque_nm: float
    wot_speed_rpm: np.ndarray
    wot_torque_nm: np.ndarray  # brake torque at full load
    friction_nm: tuple[float, float, float]  # c0 + c1 (N/1000) + c2 (N/1000)²
    eta_peak: float
    eta_speed_curvature: float  # loss of efficiency per ((N - 1300)/1000)²
    eta_part_load: float  # loss at zero indicated torque, fading as exp(-T/T0)
    eta_part_load_torque_nm: float  # T0
    overrun_fuel_kgph_at_idle: float  # fuelled overrun: this at idle speed, per revolution above
    fuel_cutoff: bool
    fuel_cutoff_min_rpm: float
    fuel_cutoff_delay_s: float
    fuel_meter_lag_s: float
    # gearbox and converter
    gear_ratio: np.ndarray
    gear_efficiency: np.ndarray
    gearbox_inertia_kgm2: np.ndarray  # per gear, input side
    launch_gear: int
    up_kph: np.ndarray  # out of gear g (inf: none)
    down_kph: np.ndarray  # out of gear g (-inf: none)
    shift_delay_s: float
    shift_s: float
    shift_torque_frac: float
    lockup_kph: np.ndarray  # lock-up above this speed in gear g (0: always, inf: never)
    lockup_hysteresis_kph: float
    lockup_engage_s: float
    k_stall_rpm_per_sqrt_nm: float
    k_shape: float
    coupling_speed_ratio: float
    stall_torque_ratio: float
    # driver
    speed_limit_kph: float = math.inf
    speed_limit_band_kph: float = 3.0
    # effects a campaign may hide (neutral values off)
    accessory_w: float = 0.0
    payload_kg: float = 0.0
    head_wind_mps: float = 0.0  # along the direction of travel, as on a road
    rolling_warmup: float = 0.0  # rolling A, B x (1 + w / (1 + x / d)), x the distance driven in the test
    rolling_warmup_m: float = 2000.0
    drag_brake_n: float = 0.0  # a dragging brake (a test's own fault)
    speed_loss_nm_per_krpm2: float = 0.0  # an engine-speed loss no model term has: c (N/1000)²


@dataclass(frozen=True)
class Conditions:
    """One test's world: weather, wind series on the truck's time steps, track, start position, driver."""

    temp_c: float
    baro_kpa: float
    wind_x_mps: np.ndarray  # wind velocity (where it blows to) in the track frame, per step
    wind_y_mps: np.ndarray
    lap_length_m: float
    lap_heading_rad: np.ndarray  # per metre of lap
    lap_grade: np.ndarray  # rise per run, per metre of lap
    start_lap_m: float
    driver_kp_pct_per_kph: float
    driver_ki_pct_per_kph_s: float
    driver_ff_pct_per_mps2: float
    driver_reaction_s: float
    rolling_factor: float = 1.0  # the test's own tyre state


@njit(cache=True, _nrt=False)  # no reference counting: fmtvproc.sim.kernel.helper says why
def _interp(x, xs, ys):
    if x <= xs[0]:
        return ys[0]
    n = xs.size
    if x >= xs[n - 1]:
        return ys[n - 1]
    i = np.searchsorted(xs, x) - 1
    return ys[i] + (ys[i + 1] - ys[i]) * (x - xs[i]) / (xs[i + 1] - xs[i])


@njit(cache=True, _nrt=False)  # no reference counting: fmtvproc.sim.kernel.helper says why
def _eta(rpm, t_ind, peak, curv, part, part_t):
    dn = (rpm - 1300.0) / 1000.0
    return peak * (1.0 - curv * dn * dn) * (1.0 - part * math.exp(-max(t_ind, 0.0) / part_t))


@njit(cache=True, _nrt=False)  # no reference counting: fmtvproc.sim.kernel.helper says why
def _governor(rpm, idle, load):
    """The idle governor's indicated torque [N·m] at ``rpm`` against the engine's own ``load`` (friction,
    accessories, losses): it carries the load below idle + 150 rpm and pushes up below idle + 20."""
    if rpm >= idle + 150.0:
        return 0.0
    return load * min(1.0, (idle + 150.0 - rpm) / 150.0) + 4.0 * max(idle + 20.0 - rpm, 0.0)


@njit(cache=True)
def _idle_loop(n, stride, dt, j_eng, idle, fr0, fr1, fr2, acc_w, loss_c, eta_peak, eta_curv, eta_part, eta_part_t):
    out = np.zeros((n // stride + 1, 4))
    we = idle * RAD_S_PER_RPM
    k_out = 0
    for i in range(n):
        rpm = we / RAD_S_PER_RPM
        t_fr = fr0 + fr1 * rpm / 1000.0 + fr2 * (rpm / 1000.0) ** 2
        t_acc = acc_w / max(we, 1.0)
        t_loss = loss_c * (rpm / 1000.0) ** 2
        t_ind = _governor(rpm, idle, t_fr + t_acc + t_loss)
        fuel = t_ind * we / (_eta(rpm, t_ind, eta_peak, eta_curv, eta_part, eta_part_t) * LHV_J_PER_KG) * 3600.0
        we += (t_ind - t_fr - t_acc - t_loss) / j_eng * dt
        if i % stride == 0:
            out[k_out, 0] = we / RAD_S_PER_RPM
            out[k_out, 1] = t_ind
            out[k_out, 2] = t_fr
            out[k_out, 3] = fuel
            k_out += 1
    return out[:k_out]


def idle_in_neutral(truck: Truck, duration_s: float) -> pd.DataFrame:
    """The truck standing in neutral with its engine idling for ``duration_s`` (as in a coast-down, which coasts in
    neutral): a 10 Hz table of the true channels of ``drive`` (the converter's turbine spins free: no load on the
    engine but its own friction, accessories and losses)."""
    n = int(round(duration_s / STEP_S))
    fr = truck.friction_nm
    o = _idle_loop(n, int(round(OUTPUT_S / STEP_S)), STEP_S, truck.engine_inertia_kgm2, truck.idle_speed_rpm, fr[0],
                   fr[1], fr[2], truck.accessory_w, truck.speed_loss_nm_per_krpm2, truck.eta_peak,
                   truck.eta_speed_curvature, truck.eta_part_load, truck.eta_part_load_torque_nm)
    k = len(o)
    zeros = np.zeros(k)
    table = pd.DataFrame({
        "time_s": np.round(np.arange(k) * OUTPUT_S, 6), "vehicle_speed_kph": zeros, "engine_speed_rpm": o[:, 0],
        "indicated_torque_nm": o[:, 1], "friction_torque_nm": o[:, 2], "accel_pedal_pct": zeros,
        "brake_force_n": zeros, "fuel_kgph": o[:, 3], "gear_selected": np.zeros(k, np.int64),
        "gear_current": np.zeros(k, np.int64), "tc_lockup": np.zeros(k, np.int64), "distance_m": zeros,
        "grade": zeros, "coupling_mode": np.zeros(k, np.int64)})
    return table


@njit(cache=True)
def _loop(target_kph, stride, dt, mass, j_wheel, radius, axle, eta_axle, brake_cap, roll_a, roll_b, mech_c,
          roll_factor, aero_k, cd_gain, wind_x, wind_y, lap_len, lap_heading, lap_grade, x0, head_wind,
          warm_amp, warm_m, drag_n, j_eng, idle, max_rpm, wot_n, wot_t, fr0, fr1, fr2, eta_peak, eta_curv,
          eta_part, eta_part_t, overrun_idle_kgph, cutoff, cutoff_rpm, cutoff_delay, acc_w, loss_c, ratios, effs,
          j_gbox, launch, up, down, shift_delay, shift_s, shift_frac, lockup, lock_hyst, engage_s, k_stall,
          k_shape, sr_c, tr_stall, kp, ki, kff, limit, limit_band):
    n = target_kph.size
    out = np.zeros((n // stride + 1, 13))
    top = ratios.size
    v = 0.0
    x = x0
    we = idle * RAD_S_PER_RPM
    g = launch
    gsel = launch
    shift_left = 0.0
    up_t = 0.0
    dn_t = 0.0
    locked = False
    engage_t = 0.0
    overrun_t = 0.0
    integ = 0.0
    k_out = 0
    for i in range(n):
        vk = v * KPH_PER_MPS
        tgt = target_kph[i]
        a_tgt = (target_kph[min(i + 1, n - 1)] - tgt) / dt / KPH_PER_MPS
        # --- driver
        if tgt <= 0.0 and vk < 1.0:
            pedal = 0.0
            brake = 0.5 * brake_cap
            integ = 0.0
        else:
            e = tgt - vk
            u = kp * e + ki * integ + kff * a_tgt
            if (u > 0.0 and u < 100.0) or (u >= 100.0 and e < 0.0) or (u <= 0.0 and e > 0.0):
                integ += e * dt
            pedal = min(max(u, 0.0), 100.0)
            brake = min(max(-u - 2.0, 0.0), 100.0) / 100.0 * brake_cap
        pedal *= min(max((limit - vk) / limit_band, 0.0), 1.0)
        # --- gear choice: speed thresholds held for shift_delay
        if shift_left <= 0.0:
            g = gsel
            up_t = up_t + dt if (gsel < top and vk > up[gsel - 1]) else 0.0
            dn_t = dn_t + dt if (gsel > launch and vk < down[gsel - 1]) else 0.0
            if up_t >= shift_delay:
                gsel += 1
                shift_left = shift_s
                up_t = 0.0
            elif dn_t >= shift_delay:
                gsel -= 1
                shift_left = shift_s
                dn_t = 0.0
        frac = 1.0 - shift_left / shift_s if shift_left > 0.0 else 1.0
        ratio = ratios[g - 1] + (ratios[gsel - 1] - ratios[g - 1]) * frac
        eff = effs[g - 1] if frac < 0.5 else effs[gsel - 1]
        w_in = v / radius * axle * ratio
        # --- lock-up per gear, with hysteresis, engaged over a slipping clutch
        want = vk >= lockup[gsel - 1] or (locked and vk >= lockup[gsel - 1] - lock_hyst)
        if not want:
            locked = False
            engage_t = 0.0
        elif not locked and shift_left <= 0.0:
            engage_t += dt
            if engage_t >= engage_s:
                locked = True
        rpm = we / RAD_S_PER_RPM
        t_fr = fr0 + fr1 * rpm / 1000.0 + fr2 * (rpm / 1000.0) ** 2
        t_acc = acc_w / max(we, 1.0)
        t_loss = loss_c * (rpm / 1000.0) ** 2
        t_wot = _interp(rpm, wot_n, wot_t)
        # --- engine: pedal or idle governor; overrun with a threshold and a delay for the cut-off
        gov = _governor(rpm, idle, t_fr + t_acc + t_loss)
        t_ind = max(pedal / 100.0 * (t_wot + t_fr), gov)
        fuel = 0.0
        if pedal <= 0.0 and gov <= 0.0:
            overrun_t += dt
            if cutoff and rpm > cutoff_rpm and overrun_t >= cutoff_delay:
                t_ind = 0.0
            else:
                fuel = overrun_idle_kgph * rpm / idle
                eta = _eta(rpm, 0.0, eta_peak, eta_curv, eta_part, eta_part_t)
                t_ind = fuel / 3600.0 * LHV_J_PER_KG * eta / max(we, 1.0)
        else:
            overrun_t = 0.0
        if rpm >= max_rpm:
            t_ind = min(t_ind, t_fr + t_acc + t_loss)
        t_ind = min(t_ind, t_wot + t_fr)
        if shift_left > 0.0 and t_ind > t_fr + t_acc + t_loss:
            # torque management: the gearbox asks the engine for less torque through the shift
            t_ind = t_fr + t_acc + t_loss + (t_ind - t_fr - t_acc - t_loss) * shift_frac
        if fuel <= 0.0 and t_ind > 0.0:
            fuel = t_ind * we / (_eta(rpm, t_ind, eta_peak, eta_curv, eta_part, eta_part_t) * LHV_J_PER_KG) * 3600.0
        t_net = t_ind - t_fr - t_acc - t_loss  # at the flywheel
        # --- coupling
        mode = 3 if locked else 1
        j_out = mass + j_wheel / radius**2
        if locked:
            t_in = t_net
            j_out += (j_eng + j_gbox[gsel - 1]) * (ratio * axle / radius) ** 2
        else:
            sr = w_in / max(we, 1.0)
            if sr < 1.0:
                k = k_stall / math.sqrt(max(1.0 - (min(sr, sr_c) / sr_c) ** k_shape, 0.004))
                if sr > sr_c:
                    k = k * (1.0 + 40.0 * (sr - sr_c))
                t_pump = (rpm / k) ** 2
                tr = tr_stall + (1.0 - tr_stall) * min(sr / sr_c, 1.0)
            else:
                t_pump = -2.0 * (w_in - we) / RAD_S_PER_RPM
                tr = 1.0
            t_clutch = 0.0
            if engage_t > 0.0:
                t_clutch = min(engage_t / engage_s, 1.0) * 60.0 * (we - w_in)
            t_in = tr * t_pump + t_clutch
            we += (t_net - t_pump - t_clutch) / j_eng * dt
            we = max(we, 300.0 * RAD_S_PER_RPM)
            j_out += j_gbox[gsel - 1] * (ratio * axle / radius) ** 2
        f_wheel = t_in * ratio * axle / radius
        f_wheel = f_wheel * eff * eta_axle if f_wheel >= 0.0 else f_wheel / (eff * eta_axle)
        # --- road
        lap = x - math.floor(x / lap_len) * lap_len
        j = min(int(lap), lap_heading.size - 1)
        hx, hy = math.cos(lap_heading[j]), math.sin(lap_heading[j])
        along = v + head_wind - (wind_x[i] * hx + wind_y[i] * hy)
        cross = -(wind_x[i] * -hy + wind_y[i] * hx)
        vr2 = along * along + cross * cross
        sin_y = cross / math.sqrt(vr2) if vr2 > 1e-6 else 0.0
        f_aero = aero_k * (1.0 + cd_gain * sin_y * sin_y) * vr2 * (1.0 if along >= 0.0 else -1.0)
        warm = 1.0 + warm_amp / (1.0 + (x - x0) / warm_m)  # over the distance driven, not the lap position
        f_roll = (roll_a + roll_b * vk) * warm * roll_factor + mech_c * vk * vk
        f_drive = f_wheel - f_aero - mass * G_MPS2 * lap_grade[j]
        f_resist = f_roll + brake + drag_n
        if v <= 0.01 and f_drive <= f_resist:  # standing: brakes and tyres hold what the driveline pushes
            v = 0.0
        else:
            v = max(v + (f_drive - f_resist) / j_out * dt, 0.0)
        x += v * dt
        if locked:
            w_new = v / radius * axle * ratio
            we = max(w_new, 300.0 * RAD_S_PER_RPM)
        if shift_left > 0.0:
            shift_left -= dt
            if shift_left <= 0.0:
                shift_left = 0.0
                g = gsel
        if i % stride == 0:
            o = out[k_out]
            o[0] = v * KPH_PER_MPS
            o[1] = we / RAD_S_PER_RPM
            o[2] = t_ind
            o[3] = t_fr
            o[4] = pedal
            o[5] = brake
            o[6] = fuel
            o[7] = gsel
            o[8] = g
            o[9] = 1.0 if locked else 0.0
            o[10] = x
            o[11] = lap_grade[j]
            o[12] = mode
            k_out += 1
    return out[:k_out]


def target_trace(cycle_time_s: np.ndarray, cycle_speed_kph: np.ndarray, idle_before_s: float,
                 idle_after_s: float, reaction_s: float) -> np.ndarray:
    """The speed the driver aims at on the truck's steps: standing for ``idle_before_s``, the cycle seen
    ``reaction_s`` late, standing for ``idle_after_s``."""
    total = idle_before_s + float(cycle_time_s[-1]) + idle_after_s
    t = np.arange(0.0, total + 1e-9, STEP_S)
    return np.interp(t - idle_before_s - reaction_s, cycle_time_s, cycle_speed_kph, left=0.0, right=0.0)


def drive(truck: Truck, cond: Conditions, target_kph: np.ndarray) -> pd.DataFrame:
    """The truck driven over ``target_kph`` (one value per ``STEP_S``): a 10 Hz table of its true channels
    (speed, engine speed, indicated and friction torque, pedal, brake force, fuel rate, gears, lock-up,
    distance, grade, coupling mode 1 converter / 3 locked)."""
    rho = cond.baro_kpa * 1000.0 / (287.05 * (cond.temp_c + 273.15))
    temp_factor = math.exp(-truck.rolling_temp_coeff_per_c * (cond.temp_c - 20.0))
    mass = truck.mass_kg + truck.payload_kg
    mass_factor = mass / truck.mass_kg
    n_steps = target_kph.size
    if cond.wind_x_mps.size < n_steps:
        raise ValueError(f"wind series has {cond.wind_x_mps.size} steps, the target {n_steps}")
    fr = truck.friction_nm
    o = _loop(
        np.ascontiguousarray(target_kph, float), int(round(OUTPUT_S / STEP_S)), STEP_S, mass,
        truck.wheel_inertia_kgm2, truck.rolling_radius_m, truck.axle_ratio, truck.axle_efficiency,
        truck.brake_capacity_n, truck.rolling_a_n * temp_factor * mass_factor,
        truck.rolling_b_n_per_kph * temp_factor * mass_factor, truck.mech_c_n_per_kph2 * temp_factor,
        cond.rolling_factor, 0.5 * rho * truck.frontal_area_m2 * truck.cd_zero_yaw, truck.cd_yaw_gain,
        cond.wind_x_mps, cond.wind_y_mps, cond.lap_length_m, cond.lap_heading_rad, cond.lap_grade,
        cond.start_lap_m, truck.head_wind_mps, truck.rolling_warmup, truck.rolling_warmup_m, truck.drag_brake_n,
        truck.engine_inertia_kgm2, truck.idle_speed_rpm, truck.max_speed_rpm,
        np.asarray(truck.wot_speed_rpm, float), np.asarray(truck.wot_torque_nm, float), fr[0], fr[1], fr[2],
        truck.eta_peak, truck.eta_speed_curvature, truck.eta_part_load, truck.eta_part_load_torque_nm,
        truck.overrun_fuel_kgph_at_idle, truck.fuel_cutoff, truck.fuel_cutoff_min_rpm, truck.fuel_cutoff_delay_s,
        truck.accessory_w, truck.speed_loss_nm_per_krpm2, np.asarray(truck.gear_ratio, float),
        np.asarray(truck.gear_efficiency, float), np.asarray(truck.gearbox_inertia_kgm2, float), int(truck.launch_gear),
        np.asarray(truck.up_kph, float), np.asarray(truck.down_kph, float), truck.shift_delay_s, truck.shift_s,
        truck.shift_torque_frac, np.asarray(truck.lockup_kph, float), truck.lockup_hysteresis_kph,
        truck.lockup_engage_s, truck.k_stall_rpm_per_sqrt_nm, truck.k_shape, truck.coupling_speed_ratio,
        truck.stall_torque_ratio, cond.driver_kp_pct_per_kph, cond.driver_ki_pct_per_kph_s,
        cond.driver_ff_pct_per_mps2, truck.speed_limit_kph if math.isfinite(truck.speed_limit_kph) else 1e9,
        truck.speed_limit_band_kph)
    cols = ["vehicle_speed_kph", "engine_speed_rpm", "indicated_torque_nm", "friction_torque_nm",
            "accel_pedal_pct", "brake_force_n", "fuel_kgph", "gear_selected", "gear_current", "tc_lockup",
            "distance_m", "grade", "coupling_mode"]
    table = pd.DataFrame(o, columns=cols)
    table.insert(0, "time_s", np.round(np.arange(len(table)) * OUTPUT_S, 6))
    table["distance_m"] -= cond.start_lap_m
    for c in ("gear_selected", "gear_current", "tc_lockup", "coupling_mode"):
        table[c] = table[c].astype(np.int64)
    return table
