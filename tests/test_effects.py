"""Each effect changes the model by its own law, checked at steady cruise (kinematic, gear 7 at 70 km/h) against
the hand computation, or by the behaviour it stands for. Tolerances are the solver's round-off unless stated."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fmtvproc.config import load_cycle, load_track
from fmtvproc.config.cycle import DriveCycle
from fmtvproc.constants import G_MPS2
from fmtvproc.sim import effects as E
from fmtvproc.sim import simulate as S
from fmtvproc.sim.model import load_sim_model


@pytest.fixture(scope="module")
def model():
    return load_sim_model("fmtv_allison_baseline")


@pytest.fixture(scope="module")
def base(model):
    return model.params()


DEFAULT_DRIVER = S.Driver()


def cruise(params, v_kph=70.0, duration_s=60.0, method="kinematic", driver=DEFAULT_DRIVER):
    c = DriveCycle(name="c", time_s=np.array([0.0, duration_s]), speed_kph=np.array([v_kph, v_kph]), path=Path("c"))
    return S.simulate_cycle(params, c, method=method, driver=driver).table


def wheel_force(table):
    return float(table[table.time_s > 30].wheel_force_n.mean())


def test_head_wind_adds_aero_drag_on_relative_speed(base):
    """Head wind w: the aero part of f2 acts on (V + w)², the mechanical part on V² (study §4.2)."""
    w = 20.0
    diff = wheel_force(cruise(E.HeadWind(w).apply(base))) - wheel_force(cruise(base))
    assert diff == pytest.approx(base.road_load_f2_aero_n_per_kph2 * ((70 + w) ** 2 - 70**2), rel=1e-9)
    assert 0.1 < base.road_load_f2_aero_n_per_kph2 < 0.30751  # aero share of the study's C (assumed Cd A)


def test_payload_loads_the_tyres_and_adds_mass_to_acceleration(base):
    """At steady speed on level ground payload raises the rolling part of the road load (f0 + f1 V at 70 km/h)
    by the mass ratio, the aero and mechanical f2 not at all; accelerating it needs m a more on top."""
    heavy = E.Payload(2269.0).apply(base)  # the M1078's max payload (study §3.1)
    k = (base.mass_kg + 2269.0) / base.mass_kg
    rolling = base.road_load_f0_n + base.road_load_f1_n_per_kph * 70.0
    assert wheel_force(cruise(heavy)) - wheel_force(cruise(base)) == pytest.approx((k - 1.0) * rolling, rel=1e-9)
    c = DriveCycle(name="a", time_s=np.array([0.0, 10.0, 20.0]), speed_kph=np.array([40.0, 50.0, 50.0]),
                   path=Path("a"))
    f_light = S.simulate_cycle(base, c, method="kinematic").table
    f_heavy = S.simulate_cycle(heavy, c, method="kinematic").table
    sel = (f_light.time_s > 2) & (f_light.time_s < 8) & (f_light.gear_selected == f_heavy.gear_selected)
    diff = (f_heavy.wheel_force_n - f_light.wheel_force_n)[sel].to_numpy()
    v = f_light.vehicle_speed_kph[sel].to_numpy()
    extra_rolling = (k - 1.0) * (base.road_load_f0_n + base.road_load_f1_n_per_kph * v)
    # 1e-3: the solver books the rolling force at the step's mean speed, the table holds the speed at its end
    assert np.mean(diff - extra_rolling) == pytest.approx(2269.0 * (10 / 3.6) / 10.0, rel=1e-3)


def test_accessory_takes_its_power_off_the_engine(base):
    p_acc = 5.0
    t0, t1 = cruise(base), cruise(E.Accessory(p_acc).apply(base))
    power = lambda t: (t.engine_torque_nm * t.engine_speed_rpm * math.pi / 30)[t.time_s > 30].mean()  # noqa: E731
    assert power(t1) - power(t0) == pytest.approx(p_acc * 1000, rel=1e-6)
    assert t1.fuel_rate_lph.mean() > t0.fuel_rate_lph.mean()


def test_grade_from_the_track_profile(base):
    """On the B-C curve of the APG oval the grade force is M g / 42 (study §4.5 slope 1:42, D_g of §4.2)."""
    track = load_track("apg_oval")
    start = track.point_distance_m["B"] + 100.0
    up = E.Grade(track, start_lap_distance_m=start).apply(base)
    t = cruise(up, duration_s=30.0)
    on_curve = t[(t.time_s > 5) & (t.time_s < 25)]
    assert on_curve.grade_pct.to_numpy() == pytest.approx(np.full(len(on_curve), 100 / 42))
    flat = cruise(base, duration_s=30.0)
    diff = (on_curve.wheel_force_n - flat.wheel_force_n[on_curve.index]).mean()
    assert diff == pytest.approx(base.mass_kg * G_MPS2 / 42, rel=1e-9)


def test_speed_limiter_caps_speed(model, base):
    """A 60 km/h limiter on a 70 km/h trace: the truck settles just below 60 (within the 2 km/h band)."""
    t = cruise(E.SpeedLimiter(60.0).apply(base), method="dynamic", duration_s=120.0, driver=model.driver)
    late = t[t.time_s > 90].vehicle_speed_kph
    assert 58.0 < late.mean() < 60.0


def test_fuel_meter_lag_delays_but_keeps_the_total(model, base):
    lagged = E.FuelMeterLag(2.0).apply(base)
    t = S.simulate_cycle(lagged, load_cycle("ftp72"), driver=model.driver).table
    true_kgph = t.fuel_rate_lph * lagged.fuel_density_kg_per_l
    assert not np.allclose(t.fuel_flow_kgph, true_kgph)
    # a first-order lag conserves the integral up to what is still 'in the meter' at the end (idle at rest)
    assert t.fuel_flow_kgph.sum() == pytest.approx(true_kgph.sum(), rel=2e-3)
    step = np.argmax(np.diff(true_kgph.to_numpy()))  # the lag makes the meter trail the largest rise
    assert t.fuel_flow_kgph.iloc[step + 1] < true_kgph.iloc[step + 1]


def test_overrun_cutoff_saves_fuel(model, base):
    on = S.simulate_cycle(base, load_cycle("ftp72"), driver=model.driver).table
    off = S.simulate_cycle(E.OverrunFuelCutoff(False).apply(base), load_cycle("ftp72"), driver=model.driver).table
    assert off.fuel_cum_g.iloc[-1] > on.fuel_cum_g.iloc[-1]
    assert ((on.accel_pedal_pct == 0) & (on.vehicle_speed_kph > 20) & (on.fuel_rate_lph == 0)).any()


def test_rolling_resistance_warmup_decays_with_distance(base):
    """f0 and f1 raised by 10 % at the start, e-folding over 5 km."""
    warm = E.RollingResistanceWarmup(0.10, 5000.0).apply(base)
    t, flat = cruise(warm, duration_s=600.0), cruise(base, duration_s=600.0)
    x = t.distance_m.to_numpy()
    expected = 0.10 * np.exp(-x / 5000.0) * (base.road_load_f0_n + base.road_load_f1_n_per_kph * 70.0)
    sel = t.time_s > 2  # after the start's shifts from the launch gear, each slipping the lock-up clutch
    assert (t.wheel_force_n - flat.wheel_force_n)[sel].to_numpy() == pytest.approx(expected[sel], rel=2e-3)


def test_lockup_schedule_keeps_converter_open(model, base):
    """Locking 2nd only above 10 km/h keeps the converter open at 9 km/h in 2nd (default locks at 5)."""
    speeds = tuple(float(v) for v in base.lockup_kph)
    late = E.LockupSchedule((speeds[0], 10.0, *speeds[2:])).apply(base)
    assert (cruise(late, v_kph=9.0).tc_lockup == 0).all()
    assert (cruise(base, v_kph=9.0).tc_lockup.iloc[10:] == 1).all()


def test_model_config_effects_parse(tmp_path):
    text = Path(load_sim_model("fmtv_allison_baseline").path).read_text()
    text += '\n[effects.head_wind]\nspeed_kph = { value = 10.0, assumed = "test" }\n'
    text += '\n[effects.grade]\nsource = "test"\ntrack = "apg_oval"\nstart_lap_distance_m = 1600.0\n'
    path = tmp_path / "m.toml"
    path.write_text(text)
    m = load_sim_model(path)
    assert m.params().effects == ("overrun_fuel_cutoff", "head_wind", "grade")
    bad = tmp_path / "bad.toml"
    bad.write_text(text + '\n[effects.tornado]\nsource = "test"\nspeed_kph = 1.0\n')
    from fmtvproc.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown effect 'tornado'"):
        load_sim_model(bad)
