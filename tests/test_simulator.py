"""The vehicle model and its solvers against hand computations, closed forms and the energy balance (study §5-§7).

Expected values come from formulas written out here, independently of the compiled kernel: road load
(study §6.1), gear and axle efficiencies, N/V (study §7.3), the fuel map's own numpy interpolation, and the
closed-form coast-down time. Tolerances are stated at each assert.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fmtvproc.config import load_cycle
from fmtvproc.config.cycle import DriveCycle
from fmtvproc.sim import simulate as S
from fmtvproc.sim.model import load_sim_model
from fmtvproc.sim.summary import following

NV = 1.0e6 / (120.0 * math.pi)


@pytest.fixture(scope="module")
def model():
    return load_sim_model("fmtv_allison_baseline")


@pytest.fixture(scope="module")
def params(model):
    return model.params()


def cycle(times, speeds_kph, name="test"):
    return DriveCycle(name=name, time_s=np.asarray(times, float), speed_kph=np.asarray(speeds_kph, float),
                      path=Path(name))


def hand_cruise(p, model, gear, v_kph):
    """Engine speed [rpm], brake torque [N·m], power [W] and fuel [kg/h] to hold v_kph in gear, by hand."""
    v = v_kph / 3.6
    force = p.road_load_f0_n + p.road_load_f1_n_per_kph * v_kph + (p.road_load_f2_mech_n_per_kph2
                                                                   + p.road_load_f2_aero_n_per_kph2) * v_kph**2
    ratio = p.gear_ratio[gear - 1] * p.axle_ratio_total
    eta = p.gear_efficiency[gear - 1] * p.axle_efficiency * p.transfer_case_efficiency
    torque = force * p.rolling_radius_m / (ratio * eta)
    speed_rpm = v * ratio / p.rolling_radius_m * 30 / math.pi
    power = force * v / eta
    fuel = float(model.fuel_map.fuel_kgph_at(speed_rpm, torque))
    return speed_rpm, torque, power, fuel


# speeds inside each Allison gear's band of the (order-corrected) §4.4 schedule, approached from below
CRUISE = [(2, 9.0), (3, 15.0), (4, 25.0), (5, 31.0), (6, 45.0), (7, 70.0)]


@pytest.mark.parametrize("method", ["kinematic", "dynamic"])
@pytest.mark.parametrize("gear,v_kph", CRUISE)
def test_constant_speed_cruise_matches_hand_computation(model, params, method, gear, v_kph):
    """Engine power and fuel at steady cruise equal the hand computation within 0.5 % (the issue's bound; the
    dynamic driver's residual speed error after 60 s is below 0.01 km/h, far inside it)."""
    result = S.simulate_cycle(params, cycle([0, 90], [v_kph, v_kph]), driver=model.driver, dt_s=0.05,
                              method=method)
    tail = result.table[result.table.time_s > 80]
    assert (tail.gear_selected == gear).all() and (tail.tc_lockup == 1).all()
    rpm, torque, power, fuel = hand_cruise(params, model, gear, float(tail.vehicle_speed_kph.mean()))
    sim_power = (tail.engine_torque_nm * tail.engine_speed_rpm * math.pi / 30).mean()
    assert tail.engine_speed_rpm.mean() == pytest.approx(rpm, rel=1e-3)
    assert sim_power == pytest.approx(power, rel=0.005)
    assert tail.fuel_rate_lph.mean() * params.fuel_density_kg_per_l == pytest.approx(fuel, rel=0.005)


LAUNCH_DRIVER = S.Driver(kp=40.0, ki=0.4, kd=0.0, lookahead_s=0.0)  # a clean pedal step at the target step


def _rates(params, gear):
    ratio = params.gear_ratio[gear - 1] * params.axle_ratio_total
    eta = params.gear_efficiency[gear - 1] * params.axle_efficiency * params.transfer_case_efficiency
    j_in = params.engine_inertia_kgm2 + params.gear_inertia_kgm2[gear - 1]
    return ratio, eta, j_in


def _road_load_n(params, v_kph):
    return params.road_load_f0_n + params.road_load_f1_n_per_kph * v_kph + 0.30751 * v_kph**2  # study §6.1


def test_locked_launch_in_second_includes_reflected_engine_inertia(params):
    """Full pedal in 2nd with the converter locked (above 5 km/h), integrated by hand (scipy RK45) from
    M_e dv/dt = (T_wot - J_in α_e) G η / r - F_rl with α_e = G/r dv/dt, i.e. the engine and gearbox inertia
    reflected through the gear (the C7 alone: 0.9725 (G/r)² ≈ 3.2 t in 2nd, the issue's figure). Leaving the
    inertia out would be ~40 % faster; 1 % covers the kernel's explicit 0.01 s steps."""
    from scipy.integrate import solve_ivp

    result = S.simulate_cycle(params, cycle([0, 20, 20.01, 60], [6, 6, 60, 60]), driver=LAUNCH_DRIVER, dt_s=0.01)
    t = result.table.set_index(np.round(result.table.time_s, 2))
    ratio, eta, j_in = _rates(params, 2)
    r = params.rolling_radius_m
    assert params.engine_inertia_kgm2 * (ratio / r) ** 2 == pytest.approx(3200, rel=0.02)
    m_eff = params.output_mass_kg + eta * j_in * (ratio / r) ** 2

    def rhs(_t, y):
        rpm = y[0] * ratio / r * 30 / math.pi
        t_wot = np.interp(rpm, params.wot_speed_rpm, params.wot_torque_nm)
        return [(t_wot * ratio * eta / r - _road_load_n(params, y[0] * 3.6)) / m_eff]

    v0 = t.vehicle_speed_kph[20.0] / 3.6
    hand = solve_ivp(rhs, (20.01, 20.3), [v0], t_eval=[20.1, 20.2, 20.3], rtol=1e-9, atol=1e-9)
    assert (t.loc[[20.1, 20.2, 20.3], "gear_selected"] == 2).all()
    assert (t.loc[[20.1, 20.2, 20.3], "coupling_mode"] == 3).all()  # locked throughout
    gained_sim = t.loc[[20.1, 20.2, 20.3], "vehicle_speed_kph"].to_numpy() / 3.6 - v0
    assert gained_sim == pytest.approx(hand.y[0] - v0, rel=0.01)


def test_converter_launch_from_rest_matches_hand_integration(params):
    """From rest in 2nd, full pedal, converter open: J_in dω_e/dt = T_wot(ω_e) - T_p and
    M_e dv/dt = TR(SR) T_p G η / r - F_rl, with T_p = (N_e/K(SR))² (TR 1.98 at stall, study §3.1), integrated by
    hand (scipy RK45). The engine inertia decides how fast the engine reaches the stall point and so the
    launch. 1 % covers the kernel's trapezoidal 0.01 s steps on this fast (τ ≈ 0.1 s) transient (measured 0.4 %)."""
    from scipy.integrate import solve_ivp

    result = S.simulate_cycle(params, cycle([0, 5, 5.01, 40], [0, 0, 30, 30]), driver=LAUNCH_DRIVER, dt_s=0.01)
    t = result.table.set_index(np.round(result.table.time_s, 2))
    ratio, eta, j_in = _rates(params, 2)
    r = params.rolling_radius_m
    m_out = params.output_mass_kg

    def rhs(_t, y):
        we, v = y
        n = we * 30 / math.pi
        sr = min(v * ratio / r / we, 0.98)
        tp = (n / np.interp(sr, params.tc_speed_ratio, params.tc_capacity_factor)) ** 2
        tt = np.interp(sr, params.tc_speed_ratio, params.tc_torque_ratio) * tp
        t_wot = np.interp(n, params.wot_speed_rpm, params.wot_torque_nm)
        f_rl = _road_load_n(params, v * 3.6) if v > 0 else 0.0
        return [(t_wot - tp) / j_in, max((tt * ratio * eta / r - f_rl) / m_out, 0.0)]

    y0 = [t.engine_speed_rpm[5.0] * math.pi / 30, 0.0]
    times = [5.1, 5.2]  # the converter locks above 5 km/h, reached at about 5.25 s
    hand = solve_ivp(rhs, (5.01, 5.2), y0, t_eval=times, rtol=1e-9, atol=1e-9, max_step=1e-3)
    assert (t.loc[times, "coupling_mode"] == 1).all()  # still in the converter
    assert t.loc[times, "vehicle_speed_kph"].to_numpy() / 3.6 == pytest.approx(hand.y[1], rel=0.01)
    assert t.loc[times, "engine_speed_rpm"].to_numpy() * math.pi / 30 == pytest.approx(hand.y[0], rel=0.01)


def closed_form_coastdown_s(mass_kg, a, b, c, v1_kph, v2_kph):
    """t = M/3.6 ∫ dV / (A + B V + C V²) from v2 to v1 (V in km/h; B² < 4AC: arctan form)."""
    root = math.sqrt(4 * a * c - b * b)
    prim = lambda v: 2.0 / root * math.atan((2 * c * v + b) / root)  # noqa: E731
    return mass_kg / 3.6 * (prim(v1_kph) - prim(v2_kph))


def test_coastdown_90_to_20_matches_closed_form(params):
    """Study §6.1 A/B/C with 9099 kg: 70.96 s from 90 to 20 km/h (closed form; the issue's figure, which is the
    closed form's 70.965 cut to two decimals, hence ±0.01). The simulated neutral coast-down with the config's
    M_e = 9098.86 kg matches its own closed form within 0.02 s (crossing interpolated in the 10 Hz trace;
    explicit steps of 0.01 s)."""
    a, b, c = 819.135, 18.3576, 0.30751
    assert closed_form_coastdown_s(9099.0, a, b, c, 90, 20) == pytest.approx(70.96, abs=0.01)  # 70.965
    result = S.coastdown_trace(params, start_kph=90.0, duration_s=120.0, dt_s=0.01)
    t = result.table
    speed, time = t.vehicle_speed_kph.to_numpy(), t.time_s.to_numpy()
    t20 = float(np.interp(-20.0, -speed, time))
    expected = closed_form_coastdown_s(params.output_mass_kg, a, b, c, 90, 20)
    assert t20 == pytest.approx(expected, abs=0.02)
    assert (t.gear_selected == 0).all() and (t.fuel_rate_lph > 0).all()  # neutral, engine idling


@pytest.mark.parametrize("method", ["dynamic", "kinematic"])
def test_energy_balance_over_ftp72_closes(model, params, method):
    """Engine work = road load + grade + brakes + gearbox, axle, converter, clutch and synchroniser losses +
    accessories + kinetic energy change, each from its own law; closes within 0.5 % (issue), here to 1e-4."""
    result = S.simulate_cycle(params, load_cycle("ftp72"), driver=model.driver, dt_s=0.05, method=method)
    book = result.energy_balance()
    assert abs(book["residual"]) < 1e-4 * book["engine"]
    for loss in ("road_load", "brake", "gearbox_loss", "axle_loss", "converter_loss"):
        assert book[loss] > 0, loss
    assert book["clutch_loss"] >= -1e-6 * book["engine"]


def test_dynamic_driver_follows_ftp72_within_epa_tolerance(model, params):
    """EPA driver tolerance (±2 mph within ±1 s) holds wherever the truck is not power-limited."""
    result = S.simulate_cycle(params, load_cycle("ftp72"), driver=model.driver, dt_s=0.05)
    stats = following(result.table)
    assert stats["outside_tolerance_not_power_limited"] == 0, stats
    assert stats["rms_error_kph"] < 1.0


def test_a_sluggish_driver_fails_the_tolerance(params):
    """The check above can fail: a driver with a tenth of the gain falls outside the tolerance."""
    result = S.simulate_cycle(params, load_cycle("ftp72"), driver=S.Driver(kp=4.0, ki=0.04, lookahead_s=0.0),
                              dt_s=0.05)
    assert following(result.table)["outside_tolerance_not_power_limited"] > 0


def test_step_size_converges(model, params):
    """The default 0.05 s step gives FTP-72 fuel within 0.3 % of 0.01 s (the step is the model's accuracy)."""
    fine = S.simulate_cycle(params, load_cycle("ftp72"), driver=model.driver, dt_s=0.01)
    coarse = S.simulate_cycle(params, load_cycle("ftp72"), driver=model.driver, dt_s=0.05)
    assert coarse.table.fuel_cum_g.iloc[-1] == pytest.approx(fine.table.fuel_cum_g.iloc[-1], rel=0.003)


def test_trace_uses_design_names(model, params, tmp_path, check_artifact):
    from fmtvproc import artifacts

    result = S.simulate_cycle(params, cycle([0, 10, 30, 40], [0, 0, 40, 0]), driver=model.driver)
    path = artifacts.write_table(result.table, tmp_path / "sim.parquet", schema="sim_trace/1")
    status, output = check_artifact(path)
    assert status == 0, output
    assert np.allclose(np.diff(result.table.time_s), 0.1)


def test_amt_interrupts_torque_while_shifting_and_launches_on_the_clutch():
    """Eaton AMT (study §3.2, §8): no wheel force while the clutch is open for a shift; a launch from rest slips
    the clutch (engine above the vehicle-side speed) before it locks."""
    m = load_sim_model("fmtv_eaton_base_fd")
    t = S.simulate_cycle(m.params(), cycle([0, 5, 25, 40], [0, 0, 40, 40]), driver=m.driver).table
    shifting_open = (t.shifting == 1) & (t.coupling_mode == 0)
    assert shifting_open.sum() > 10
    assert (t.wheel_force_n[shifting_open] == 0).all()
    launch = t[(t.coupling_mode == 2) & (t.vehicle_speed_kph > 0.5) & (t.shifting == 0)]
    assert len(launch) > 3
    assert t.gear_selected[t.vehicle_speed_kph > 1].iloc[0] == 4  # gears 1-3 skipped at the base final drive
    assert t.vehicle_speed_kph.iloc[-1] == pytest.approx(40, abs=2)


def test_kinematic_marks_what_the_engine_cannot_deliver(params):
    """A trace steeper than the truck: the kinematic solver imposes it and flags the samples above full load."""
    t = S.simulate_cycle(params, cycle([0, 10, 20, 60], [0, 0, 60, 60]), method="kinematic").table
    assert t.at_full_load.sum() > 0
    over = t[t.at_full_load == 1]
    wot = np.interp(over.engine_speed_rpm, params.wot_speed_rpm, params.wot_torque_nm)
    assert (over.engine_torque_nm > wot).all()


def test_simulate_command_writes_trace_and_summary(tmp_path, capsys, check_artifact):
    import json

    from fmtvproc.cli.main import run

    out = tmp_path / "trace.parquet"
    assert run(["--json", "simulate", "--model", "fmtv_allison_baseline", "--cycle", "ftp72", "--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["distance_km"] == pytest.approx(11.99, rel=0.01)  # the FTP-72's 11.99 km within its following
    assert 4.0 < summary["fuel_economy_mpg"] < 10.0
    assert abs(summary["energy_balance_mj"]["residual"]) < 1e-3
    status, output = check_artifact(out)
    assert status == 0, output
    assert run(["simulate", "--method", "sideways"]) == 2


def test_a_kinematic_run_says_where_the_trace_asked_more_than_the_engine_has(tmp_path, capsys):
    """Kinematic US06 (the speed imposed): the summary used to read "0 samples outside … (303 s at full pedal)" as
    if the trace had been followed; it says the speed is imposed and for how long the trace asked more than the
    full load. The dynamic run keeps its following figures."""
    from fmtvproc.cli.main import run

    assert run(["simulate", "--model", "fmtv_allison_baseline", "--cycle", "us06", "--method", "kinematic",
                "--out", str(tmp_path / "k.parquet")]) == 0
    out = capsys.readouterr().out
    assert "the speed is the trace's, imposed" in out and "samples outside" not in out
    seconds = float(out.split("for ")[1].split(" s the trace asks more than the engine's full load")[0])
    assert seconds > 60.0  # US06's hard accelerations are beyond a 7.2 l medium truck's full load
    assert run(["simulate", "--model", "fmtv_allison_baseline", "--cycle", "ftp72",
                "--out", str(tmp_path / "d.parquet")]) == 0
    assert "samples outside ±2 mph/±1 s" in capsys.readouterr().out


def test_only_what_make_all_runs_lands_in_the_campaigns_folder(tmp_path, monkeypatch, capsys):
    """`simulate` without --out writes a model config over FTP-72, dynamic (a step of make all: the same file) into
    build/<campaign>/sim/, and any other run into build/files/sim/, saying so: a kinematic US06 of another model
    landed in the sample campaign's folder and its report listed it as the campaign's (issue 23). make all names
    the trace by the model config's file, so a config whose name differs from its file's is found there too."""
    from fmtvproc.cli.main import run

    monkeypatch.chdir(tmp_path)
    assert run(["simulate", "--model", "fmtv_eaton_base_fd", "--cycle", "us06", "--method", "kinematic"]) == 0
    said = capsys.readouterr().out
    aside = tmp_path / "build" / "files" / "sim" / "fmtv_eaton_base_fd_us06_kinematic.parquet"
    assert aside.is_file() and "not a step of make all" in said
    assert run(["simulate", "--model", "fmtv_eaton_base_fd"]) == 0  # the default campaign's folder
    assert "not a step of make all" not in capsys.readouterr().out
    assert sorted(p.name for p in (tmp_path / "build").rglob("*.parquet")) == \
        ["fmtv_eaton_base_fd_ftp72.parquet", aside.name]
    assert (tmp_path / "build" / "fmtv_m1078_2009" / "sim" / "fmtv_eaton_base_fd_ftp72.parquet").is_file()
    # a model config whose name is not its file's: make all expects the trace under the file's name
    import shutil

    configs = tmp_path / "configs"
    shutil.copytree(Path(__file__).resolve().parents[1] / "configs", configs)
    text = (configs / "models" / "fmtv_eaton_base_fd.toml").read_text()
    (configs / "models" / "my_truck.toml").write_text(text.replace('name = "fmtv_eaton_base_fd"',
                                                                   'name = "called_otherwise"'))
    monkeypatch.setenv("FMTVPROC_CONFIGS", str(configs))
    assert run(["simulate", "--model", "my_truck"]) == 0
    assert (tmp_path / "build" / "fmtv_m1078_2009" / "sim" / "my_truck_ftp72.parquet").is_file()


@pytest.mark.parametrize("method", ["kinematic", "dynamic"])
def test_a_shift_delay_postpones_each_shift_by_itself(params, method):
    """A gearbox that shifts ``shift_delay_s`` after passing its schedule's speed (issue 18; the shifts stage reads
    it from the data): on a steady 0-60 km/h ramp in 30 s every upshift comes that much later than with no delay
    (within one 0.1 s output sample), and at its speed plus acceleration × delay."""
    ramp = cycle([0, 2, 32, 40], [0, 0, 60, 60])
    runs = {d: S.simulate_cycle(params.with_(shift_delay_s=d), ramp, method=method).table for d in (0.0, 0.4)}

    def shift_times(t):
        g = t["gear_selected"].to_numpy()
        return t["time_s"].to_numpy()[1:][np.diff(g) > 0]

    t0, t4 = shift_times(runs[0.0]), shift_times(runs[0.4])
    assert t0.size == t4.size >= 4
    assert np.allclose(t4 - t0, 0.4, atol=0.1 + 1e-9), t4 - t0


def test_both_solvers_idle_alike_under_the_converters_load(params):
    """Standing in drive, the idle governor carries the converter's stall torque on its proportional band: the
    kinematic solver settles where the dynamic one does (it used to hold the set speed exactly, 20 rpm above the
    dynamic solver on the configs' converter), below the set speed; with the clutch open (in neutral: the AMT at
    rest) the drop is only the friction's and accessories'."""
    stand = cycle([0, 30], [0, 0])
    kin = S.simulate_cycle(params, stand, method="kinematic").table.iloc[-50:]
    dyn = S.simulate_cycle(params, stand, method="dynamic").table.iloc[-50:]
    assert kin.engine_speed_rpm.mean() == pytest.approx(dyn.engine_speed_rpm.mean(), abs=0.5)
    assert kin.engine_torque_nm.mean() == pytest.approx(dyn.engine_torque_nm.mean(), abs=1.0)
    assert params.idle_speed_rpm - 30 < kin.engine_speed_rpm.mean() < params.idle_speed_rpm - 5
    # the converter's stall law at that speed: T = (N / K)^2
    k0 = params.tc_capacity_factor[0]
    assert kin.engine_torque_nm.mean() == pytest.approx((kin.engine_speed_rpm.mean() / k0) ** 2, rel=0.02)


def test_a_parameter_sets_fingerprint_follows_every_value(params):
    """The gap keeps screened measures by the parameter sets' fingerprints: equal values give one fingerprint;
    a change of one array element, one float by one ulp, a switch or the effects' names gives another."""
    same = params.with_()
    assert same.fingerprint() == params.fingerprint()
    ratio = params.gear_ratio.copy()
    ratio[2] = np.nextafter(ratio[2], np.inf)
    changed = [params.with_(gear_ratio=ratio), params.with_(mass_kg=np.nextafter(params.mass_kg, 0.0)),
               params.with_(effects=(*params.effects, "accessory")),
               params.with_(overrun_fuel_cutoff=not params.overrun_fuel_cutoff)]
    prints = {p.fingerprint() for p in changed}
    assert len(prints) == len(changed) and params.fingerprint() not in prints


def test_two_tables_on_one_grid_interpolate_as_two_single_calls():
    """The converter reads K and TR at one speed ratio with one interval search (``kernel.interp2``): to the bit
    what two ``interp1`` calls give, inside the grid, on its points and held at both ends."""
    from fmtvproc.sim import kernel as K

    rng = np.random.default_rng(3)
    xs = np.sort(rng.uniform(0.0, 1.0, 12))
    ys, zs = rng.normal(size=12), rng.normal(size=12)
    for x in [*rng.uniform(-0.2, 1.2, 400), *xs, -1.0, 2.0]:
        y, z = K.interp2(x, xs, ys, zs)
        assert (y, z) == (K.interp1(x, xs, ys), K.interp1(x, xs, zs))


@pytest.mark.parametrize("model_name", ["fmtv_allison_baseline", "fmtv_zf_base_fd"])
def test_every_scalar_slot_is_named_once_and_filled(model_name):
    """Issue 20: the kernel's scalar slots were numbered by hand, so two parameters could share a slot silently.
    They are numbered by their order now; every ``S_`` name is a distinct slot below ``N_SCALARS``, and
    ``pack_scalars`` fills each one (it starts from NaN) for a converter gearbox and an AMT, coasting too."""
    from fmtvproc.sim import kernel as K
    from fmtvproc.sim.model import load_sim_model

    slots = {name: getattr(K, name) for name in dir(K) if name.startswith("S_")}
    assert sorted(slots.values()) == list(range(K.N_SCALARS))
    sm = load_sim_model(model_name)
    for kw in ({}, {"neutral": True, "initial_speed_kph": 60.0}):
        s = S.pack_scalars(sm.params(), sm.driver, sm.time_step_s, **kw)
        assert s.shape == (K.N_SCALARS,) and np.isfinite(s).all(), [n for n, i in slots.items()
                                                                    if not np.isfinite(s[i])]


def test_the_idle_search_reads_the_governors_torque_as_the_engine_model_gives_it(params):
    """The governed idle's root search evaluates the engine with the pedal released several times a call
    (``kernel._governor_spare``, without the slopes the dynamic solver needs): to the bit ``engine_torque``'s
    torque to the driveline, below the governor's band, inside it, at idle and above the rated speed."""
    from fmtvproc.sim import kernel as K

    s = S.pack_scalars(params, S.Driver(), 0.05).copy()
    s[K.S_ACC_W] = 2500.0  # an accessory load, so that its term is in the comparison
    args = (np.ascontiguousarray(params.wot_speed_rpm), np.ascontiguousarray(params.wot_torque_nm),
            np.ascontiguousarray(params.friction_speed_rpm), np.ascontiguousarray(params.friction_torque_nm))
    for rpm in [*np.linspace(0.0, 3200.0, 641), params.idle_speed_rpm, params.max_speed_rpm + 10.0]:
        we = rpm / K.RPM
        assert K._governor_spare(we, s, *args) == K.engine_torque(we, 0.0, s, *args)[0], rpm


def test_shift_inertia_share_moves_only_the_upshifts_and_the_book_still_closes(model, params):
    """The kinematic solver's power upshift with the engine's released inertia taken by the clutches (share 0)
    instead of passed to the output (share 1, the default): the engine gives more torque only while it shifts up
    under power (never in a coasting shift or a downshift), by the released inertia J·dω/dt computed here by hand
    from the recorded engine speed; the energy book still closes (the clutch takes the difference as heat)."""
    cyc = load_cycle("ftp72")
    one = S.simulate_cycle(params, cyc, driver=model.driver, dt_s=0.05, method="kinematic")
    zero = S.simulate_cycle(params.with_(shift_inertia_share=0.0), cyc, driver=model.driver, dt_s=0.05,
                            method="kinematic")
    a, b = one.table, zero.table
    moved = np.abs(b.engine_torque_nm.to_numpy() - a.engine_torque_nm.to_numpy()) > 1e-9
    shifting = a.shifting.to_numpy() > 0.5
    assert moved.any() and not (moved & ~shifting).any()  # only where the model shifts
    assert (b.engine_torque_nm.to_numpy()[moved] > a.engine_torque_nm.to_numpy()[moved]).all()
    # only upshifts under power: the engine pulls with its inertia taken out, and each run of moved samples starts
    # within 0.2 s of a step up of the selected gear
    assert (b.engine_torque_nm.to_numpy()[moved] > 0.0).all()
    gear = a.gear_selected.to_numpy(int)
    starts = np.flatnonzero(moved & ~np.r_[False, moved[:-1]])
    assert len(starts) > 5 and (gear[starts] > gear[starts - 2]).all()
    # by hand: J_in·dω/dt from the recorded engine speed (10 Hz, so within the step's resolution)
    j_in = params.engine_inertia_kgm2 + params.gear_inertia_kgm2[a.gear_selected.to_numpy(int)[moved] - 1]
    w = a.engine_speed_rpm.to_numpy() * math.pi / 30.0
    released = -j_in * np.gradient(w, 0.1)[moved]
    extra = (b.engine_torque_nm.to_numpy() - a.engine_torque_nm.to_numpy())[moved]
    assert np.median(extra / released) == pytest.approx(1.0, abs=0.2)  # 10 Hz differences of a 0.05 s solver
    assert b.fuel_cum_g.iloc[-1] > a.fuel_cum_g.iloc[-1]
    book = zero.energy_balance()
    assert abs(book["residual"]) < 1e-4 * book["engine"]
    assert book["clutch_loss"] > one.energy_balance()["clutch_loss"]


@pytest.mark.parametrize("fuel", [dict(overrun_fuel_cutoff=False),
                                  dict(fuel_cutoff_min_rpm=1100.0, fuel_cutoff_delay_s=0.75),
                                  dict(overrun_fuel_cutoff=False, overrun_fuel_kgph=1.6)])
def test_a_kinematic_run_fuelled_again_is_a_new_run_bit_for_bit(model, params, fuel):
    """``refuelled_columns`` (the gap's fuel cut-off candidates: the trace is imposed, so only the fuel changes)
    gives exactly the channels of a kinematic run solved anew with the other fuel settings, on FTP-72 with the
    converter; the fuel itself moves (the check is not of two equal runs), and a change that is not only the
    fuel's (an accessory) is refused."""
    cyc = load_cycle("ftp72")
    kept = S.kinematic_run(params, cyc, driver=model.driver, dt_s=0.05)
    p1 = params.with_(**fuel)
    again = S.refuelled_columns(kept, p1, model.driver, 0.05)
    new = S.simulate_columns(p1, cyc, driver=model.driver, dt_s=0.05, method="kinematic")
    assert list(again) == list(new)
    for name in new:
        assert np.array_equal(again[name], new[name]), name
    assert abs(new["fuel_cum_g"][-1] - kept.columns["fuel_cum_g"][-1]) > 5.0  # [g] of about 3250 g
    assert S.refuelled_columns(kept, params.with_(accessory_power_w=1000.0), model.driver, 0.05) is None
    assert S.refuelled_columns(kept, p1, model.driver, 0.1) is None


def test_the_kinematic_root_searches_land_within_their_tolerance(params):
    """The kinematic solver's two root searches (Illinois on a bracket, to ``ROOT_TOL_RAD_S``): the converter's
    engine speed for a turbine torque, and the governed idle under the converter's load, each checked against
    its own equation evaluated here, over turbine speeds from rest to above the lock-up and torques from creep to
    stall. At the root the equation's miss is at most what the speed tolerance allows at the equation's local
    slope (a central difference over ±1e-4 rad/s, four times over for the kinks of the tables; 1e-8 N·m at the
    least), or the root sits at
    its bracket's end where the equation has none inside."""
    from fmtvproc.sim import kernel as K

    s = S.pack_scalars(params, S.Driver(), 0.05)
    eng = tuple(np.ascontiguousarray(a) for a in (params.wot_speed_rpm, params.wot_torque_nm,
                                                   params.friction_speed_rpm, params.friction_torque_nm))
    tc = tuple(np.ascontiguousarray(a) for a in (params.tc_speed_ratio, params.tc_torque_ratio,
                                                  params.tc_capacity_factor))
    band = (max(s[K.S_IDLE] - s[K.S_GOV_BAND], 1.0) / K.RPM, s[K.S_IDLE] / K.RPM)
    inside = 0
    for wt in np.linspace(0.0, 200.0, 41):
        ends = (max(wt / tc[0][-1], 1.0), s[K.S_MAXRPM] * 1.2 / K.RPM)
        for tt_need in (1.0, 50.0, 300.0, 900.0, 2000.0):
            we = K._converter_engine_speed(wt, tt_need, s, *tc)
            miss = K.converter(we, wt, *tc)[1] - tt_need
            slope = (K.converter(we + 1e-4, wt, *tc)[1] - K.converter(we - 1e-4, wt, *tc)[1]) / 2e-4
            assert abs(miss) <= 4.0 * abs(slope) * K.ROOT_TOL_RAD_S + 1e-8 or we in ends, (wt, tt_need, miss)
            inside += we not in ends
        w_idle = K._governed_idle(wt * 0.05, s, *eng, *tc, True)
        spare = [K._idle_spare(w_idle + d, wt * 0.05, s, *eng, *tc, True) for d in (-1e-4, 0.0, 1e-4)]
        slope = (spare[2] - spare[0]) / 2e-4
        assert abs(spare[1]) <= 4.0 * abs(slope) * K.ROOT_TOL_RAD_S + 1e-8 or w_idle in band, (wt, spare)
    assert inside > 100  # most are roots inside their bracket, not its ends


def test_the_solvers_helpers_are_compiled_without_reference_counting():
    """Issue 24: with numba's reference counting, every array a compiled helper takes costs an atomic incref and
    decref per call, and those made two thirds of a dynamic run's time. Every compiled function of the kernel but
    the solvers themselves (which allocate their output) is compiled with ``kernel.helper`` (no reference
    counting), so a new helper declared with a plain ``njit`` is caught here, not by a slower bench."""
    from numba.core.registry import CPUDispatcher

    from fmtvproc.sim import kernel as K

    compiled = {n: f for n, f in vars(K).items() if isinstance(f, CPUDispatcher)}
    solvers = {"run_dynamic", "run_kinematic", "kinematic_fuel"}
    assert solvers <= set(compiled)
    counted = [n for n, f in compiled.items() if n not in solvers and f.targetoptions.get("_nrt", True)]
    assert not counted, f"compiled with reference counting: {counted}; declare them with @helper"
