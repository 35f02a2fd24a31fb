"""The analysis model from fitted parameters: readers of the params/ artifacts and the uncertainty draws."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from fmtvproc import artifacts
from fmtvproc import bsfc as B
from fmtvproc import fitted_io as IO
from fmtvproc.config.fuel_map import FuelMap
from fmtvproc.errors import InputDataError, NoResultError
from fmtvproc.sim import assumptions as A
from fmtvproc.sim import fitted as F
from fmtvproc.sim.model import load_sim_model

CORR = {"A,B": -0.9, "A,C": 0.6, "A,a0": -0.2, "B,C": -0.6, "B,a0": 0.1, "C,a0": -0.5}


def _roadload(path, **over):
    row = {"scope": "campaign", "selected": True, "status": "fitted", "reason": "", "f0_n": 730.0,
           "f1_n_per_kph": 17.0, "f2_n_per_kph2": 0.29, "mech_a_n": 730.0, "mech_a_se_n": 2.0,
           "mech_b_n_per_kph": 17.0, "mech_b_se_n_per_kph": 0.1, "mech_c_n_per_kph2": 0.04,
           "mech_c_se_n_per_kph2": 0.001, "a0": 0.92, "a0_se": 0.004, "correlation": json.dumps(CORR)}
    row.update(over)
    artifacts.write_table(pd.DataFrame([row]), path, schema="roadload/1")
    return path


def test_road_load_is_read_split_and_applied(tmp_path):
    rl = IO.read_road_load(_roadload(tmp_path / "roadload.parquet"))
    assert (rl.f0_n, rl.f1_n_per_kph, rl.f2_mech_n_per_kph2) == (730.0, 17.0, 0.04)
    assert rl.f2_aero_n_per_kph2 == pytest.approx(0.25)  # f2 - mechanical C
    p = rl.apply(load_sim_model("fmtv_allison_baseline").params())
    assert p.road_load_f2_mech_n_per_kph2 + p.road_load_f2_aero_n_per_kph2 == pytest.approx(0.29)


def test_road_load_draws_recover_the_standard_errors_and_correlations(tmp_path):
    """4000 draws: means within 4 standard errors of the mean (se/sqrt(4000)), standard deviations within 5 %
    and correlations within 0.05 (sampling error of r at n = 4000 is about 0.016)."""
    rl = IO.read_road_load(_roadload(tmp_path / "roadload.parquet"))
    rng = np.random.default_rng(7)
    d = np.array([[x.f0_n, x.f1_n_per_kph, x.f2_mech_n_per_kph2, x.f2_aero_n_per_kph2 / 0.25 * 0.92]
                  for x in (rl.drawn(rng) for _ in range(4000))])
    se = np.array([2.0, 0.1, 0.001, 0.004])
    np.testing.assert_array_less(np.abs(d.mean(axis=0) - [730.0, 17.0, 0.04, 0.92]), 4 * se / np.sqrt(4000))
    np.testing.assert_allclose(d.std(axis=0), se, rtol=0.05)
    r = np.corrcoef(d.T)
    assert r[0, 1] == pytest.approx(-0.9, abs=0.05) and r[2, 3] == pytest.approx(-0.5, abs=0.05)


def test_road_load_refuses_an_unusable_selection(tmp_path):
    with pytest.raises(NoResultError, match="selected"):
        IO.read_road_load(_roadload(tmp_path / "a.parquet", selected=False))
    with pytest.raises(NoResultError, match="refused"):
        IO.read_road_load(_roadload(tmp_path / "b.parquet", status="refused", reason="cannot separate C and a0"))


def test_fuel_map_draws_follow_the_regression_covariance():
    """The change at a fitted node has the standard deviation sqrt(x' Σ x) of the polynomial there (within 5 %
    over 3000 draws), idle and extrapolated nodes take their nearest fitted node's change, overrun none, and every
    drawn map stays >= 0 and non-decreasing in torque."""
    speed = np.array([800.0, 1400.0, 2000.0])
    torque = np.array([0.0, 100.0, 400.0, 800.0])
    fuel = np.array([[1.0, 3.0, 9.0, 18.0], [1.5, 5.0, 14.0, 27.0], [2.0, 7.0, 20.0, 38.0]])
    cells = np.array([["overrun", "idle", "fitted", "extrapolated"]] * 3)
    fmap = FuelMap("m", "", speed, torque, fuel, {}, None)
    ns, nt = np.meshgrid(speed, torque, indexing="ij")
    cov = np.diag(np.linspace(0.01, 0.05, 9))
    fm = F.FittedMap(fuel_map=fmap, coef_scaled=np.zeros(9), cov_scaled=cov, design=B.design_scaled(ns, nt),
                     carry=IO._carry_index(cells))
    rng = np.random.default_rng(3)
    draws = np.array([fm.drawn_fuel_kgph(rng) for _ in range(3000)])
    x = B.design_scaled([1400.0], [400.0])[0]
    assert draws[:, 1, 2].std() == pytest.approx(np.sqrt(x @ cov @ x), rel=0.05)
    assert np.all(draws[:, :, 0] == fuel[:, 0])  # overrun edge untouched
    np.testing.assert_allclose(draws[:, 1, 3] - fuel[1, 3], draws[:, 1, 2] - fuel[1, 2], atol=1e-12)
    assert np.all(draws >= 0) and np.all(np.diff(draws, axis=2) >= 0)


def _schedule_artifact(path, rows, transmission="allison_3700sp"):
    t = pd.DataFrame(rows, columns=["direction", "from_gear", "to_gear", "speed_kph"])
    artifacts.write_table(t, path, schema="shift_schedule/1", config={"transmission": transmission})
    return path


def test_measured_schedule_is_order_checked_and_gearbox_checked(tmp_path):
    good = [("up", 2, 3, 11.0), ("up", 3, 4, 20.0), ("down", 3, 2, 9.0), ("down", 4, 3, 16.0)]
    sched = IO.read_measured_schedule(_schedule_artifact(tmp_path / "a.parquet", good), 7, "allison_3700sp")
    assert (sched.launch_gear, sched.top_gear, sched.up_kph[2]) == (2, 4, 20.0)
    bad = [("up", 2, 3, 11.0), ("up", 3, 4, 20.0), ("down", 3, 2, 12.0), ("down", 4, 3, 16.0)]
    with pytest.raises(InputDataError, match="order check"):
        IO.read_measured_schedule(_schedule_artifact(tmp_path / "b.parquet", bad), 7, "allison_3700sp")
    with pytest.raises(InputDataError, match="is for allison_3700sp"):
        IO.read_measured_schedule(_schedule_artifact(tmp_path / "c.parquet", good), 12, "zf_astronic_12_implied")


def test_campaign_params_name_the_missing_stage(tmp_path):
    with pytest.raises(InputDataError, match="run fmtvproc coastdown"):
        IO.read_campaign_params(tmp_path)


def _campaign(tmp_path):
    """A campaign of the test road load and a flat fuel map (the map does not matter here)."""
    rl = IO.read_road_load(_roadload(tmp_path / "roadload.parquet"))
    speed, torque = np.array([600.0, 2600.0]), np.array([0.0, 1000.0])
    fmap = FuelMap("m", "", speed, torque, np.array([[1.0, 40.0], [3.0, 60.0]]), {}, None)
    ns, nt = np.meshgrid(speed, torque, indexing="ij")
    fm = F.FittedMap(fuel_map=fmap, coef_scaled=np.zeros(9), cov_scaled=np.diag(np.full(9, 1e-4)),
                     design=B.design_scaled(ns, nt), carry=np.zeros((2, 2), int))
    return F.CampaignParams(road_load=rl, fitted_map=fm, sources=())


ACCEPTED = [  # as fmtvproc gap writes them (accepted.parquet's meta), in the order accepted
    {"effect": "fuel_meter_lag", "params": {"time_constant_s": 1.6}},
    {"effect": "accessory", "params": {"power_kw": 3.5}},
    {"effect": "grade", "params": {"curve_grade": 0.0024}},
    {"effect": "payload", "params": {"mass_kg": 1200.0}},
    {"effect": "speed_limiter", "params": {"limit_kph": 86.0}},
    {"effect": "head_wind", "params": {"speed_kph": 12.0}},
    {"effect": "overrun_fuel_cutoff", "params": {"min_rpm": math.inf, "delay_s": 0.0, "overrun_kgph": 2.4}},
    {"effect": "tc_lockup", "params": {"lockup_kph": 9.0}},
]


def test_the_correlated_model_carries_the_trucks_own_effects_and_not_the_tests(tmp_path):
    """The gap's accepted effects of the truck (accessory, payload, limiter, cut-off, lock-up) go into the
    variants; the sensor's, the track's and the day's (meter lag, grade, wind) do not. Payload: on the road load
    fitted without it, the tyres' part scaled by the mass ratio (effects.Payload)."""
    own = load_sim_model("fmtv_allison_baseline").params()
    c = _campaign(tmp_path).correlated_by(ACCEPTED, tmp_path / "accepted.parquet")
    assert [e["effect"] for e in c.correlated] == ["accessory", "payload", "speed_limiter", "overrun_fuel_cutoff",
                                                   "tc_lockup"]
    p = c.apply(own, transmission="allison_3700sp")
    k = (own.mass_kg + 1200.0) / own.mass_kg
    assert p.mass_kg == pytest.approx(own.mass_kg + 1200.0)
    assert p.road_load_f0_n == pytest.approx(730.0 * k) and p.road_load_f1_n_per_kph == pytest.approx(17.0 * k)
    assert p.accessory_power_w == 3500.0 and p.speed_limit_kph == 86.0 and not p.overrun_fuel_cutoff
    assert p.overrun_fuel_kgph == 2.4 and p.fuel_meter_lag_s == own.fuel_meter_lag_s
    assert p.head_wind_kph == own.head_wind_kph and np.array_equal(p.grade_fraction, own.grade_fraction)
    locks = np.asarray(own.lockup_kph)
    converter = np.isfinite(locks) & (locks > 0)
    assert converter.any() and np.all(np.asarray(p.lockup_kph)[converter] == 9.0)
    assert np.array_equal(np.asarray(p.lockup_kph)[~converter], locks[~converter])
    zf = load_sim_model("fmtv_zf_base_fd")
    amt = c.apply(zf.params(), transmission=zf.parts.transmission.name)  # no converter: nothing to lock
    assert np.all(np.isinf(amt.lockup_kph)) and amt.accessory_power_w == 3500.0
    assert c.sources == (tmp_path / "accepted.parquet",)


def test_a_draw_of_the_correlated_model_adds_the_payload_once(tmp_path):
    """A draw replaces the road load by its own and then adds the effects: the mass is the model's plus the payload
    (not twice), and the tyres' part is the drawn road load's scaled by the mass ratio."""
    own = load_sim_model("fmtv_allison_baseline").params()
    c = _campaign(tmp_path).correlated_by(ACCEPTED, tmp_path / "accepted.parquet")
    d = c.draw(np.random.default_rng(1), ["allison_3700sp"])
    p = d.apply(own, c, "allison_3700sp")
    k = (own.mass_kg + 1200.0) / own.mass_kg
    assert p.mass_kg == pytest.approx(own.mass_kg + 1200.0)
    assert p.road_load_f0_n == pytest.approx(d.road_load.f0_n * k) and d.road_load.f0_n != 730.0
    eff, eff0 = np.asarray(p.gear_efficiency), np.asarray(own.gear_efficiency)
    unclipped = eff < A.GEAR_EFFICIENCY_MAX
    factor = 1.0 + d.assumptions.values[("gear_efficiency", "allison_3700sp")]
    assert unclipped.any() and np.allclose(eff[unclipped] / eff0[unclipped], factor)
    # the draw's converter is the configs' curve with the draw's capacity and multiplication
    k = 1.0 + d.assumptions.values[("converter_capacity", "allison_3700sp")]
    assert np.allclose(p.tc_capacity_factor, k * np.asarray(own.tc_capacity_factor))


def test_a_gap_run_on_the_configs_parameters_does_not_correlate_the_fitted_model(tmp_path):
    path = tmp_path / "accepted.parquet"
    artifacts.write_table(pd.DataFrame({"effect": ["accessory"]}), path, schema="gap_accepted/1",
                          config={"fitted": False}, meta={"accepted": ACCEPTED[1:2]})
    with pytest.raises(InputDataError, match="--no-fitted"):
        IO.read_correlation(path)
    artifacts.write_table(pd.DataFrame({"effect": ["accessory"]}), path, schema="gap_accepted/1",
                          config={"fitted": True}, meta={})
    with pytest.raises(InputDataError, match="no accepted effects"):
        IO.read_correlation(path)
    artifacts.write_table(pd.DataFrame({"effect": ["accessory"]}), path, schema="gap_accepted/1",
                          config={"fitted": True}, meta={"accepted": ACCEPTED})
    assert IO.read_correlation(path) == ACCEPTED


def _converter_artifact(path, transmission="allison_3700sp", **over):
    sr = np.array([0.0, 0.3, 0.6, 0.85, 0.98])
    cols = {"sr": sr, "tr": np.array([1.9, 1.6, 1.3, 1.0, 1.0]),
            "k_factor_rpm_per_sqrt_nm": np.array([60.0, 61.0, 65.0, 85.0, 300.0]),
            "covered": np.array([True, True, True, False, False])}
    cols.update(over)
    artifacts.write_table(pd.DataFrame(cols), path, schema="converter/1", config={"transmission": transmission})
    return path


def test_the_fitted_converter_goes_to_the_gearbox_it_was_measured_on_only(tmp_path):
    """The converter stage's curve replaces the configs' on the Allison model; the AMT models (no converter) and any
    other gearbox keep their own; the campaign lists the file it read."""
    _roadload(tmp_path / "roadload.parquet")
    c = _campaign(tmp_path)
    conv = IO.read_converter(_converter_artifact(tmp_path / "converter.parquet"))
    c = F.CampaignParams(road_load=c.road_load, fitted_map=c.fitted_map, sources=(), converter=conv)
    allison = load_sim_model("fmtv_allison_baseline")
    p = c.apply(allison.params(), transmission=allison.parts.transmission.name)
    np.testing.assert_array_equal(p.tc_capacity_factor, [60.0, 61.0, 65.0, 85.0, 300.0])
    np.testing.assert_array_equal(p.tc_torque_ratio, [1.9, 1.6, 1.3, 1.0, 1.0])
    zf = load_sim_model("fmtv_zf_base_fd")
    own = zf.params()
    q = c.apply(own, transmission=zf.parts.transmission.name)
    np.testing.assert_array_equal(q.tc_capacity_factor, own.tc_capacity_factor)


def test_a_converter_curve_the_simulator_cannot_take_is_refused_with_the_file(tmp_path):
    for name, over in (("sr", {"sr": np.array([0.1, 0.3, 0.6, 0.85, 0.98])}),
                       ("k", {"k_factor_rpm_per_sqrt_nm": np.array([60.0, -1.0, 65.0, 85.0, 300.0])}),
                       ("tr", {"tr": np.array([1.9, 1.6, 1.3, 0.9, 1.0])})):
        path = _converter_artifact(tmp_path / f"{name}.parquet", **over)
        with pytest.raises(InputDataError, match=f"{name}.parquet.*cannot be simulated"):
            IO.read_converter(path)
    with pytest.raises(InputDataError, match="names no transmission"):
        IO.read_converter(_converter_artifact(tmp_path / "none.parquet", transmission=""))


def _timed_schedule(path, timing, transmission="allison_3700sp"):
    rows = [{"direction": "up", "from_gear": 2, "to_gear": 3, "speed_kph": 20.0},
            {"direction": "down", "from_gear": 3, "to_gear": 2, "speed_kph": 9.0}]
    artifacts.write_table(pd.DataFrame(rows), path, schema="shift_schedule/1", config={"transmission": transmission},
                          meta={"timing": timing})
    return path


def test_the_measured_shift_timing_goes_to_its_gearbox_and_the_idle_to_every_model(tmp_path):
    """The shifts stage's delay and duration replace the configs' on the gearbox measured (the AMTs keep theirs);
    the standing idle becomes the governor's set speed at which each model stands there carrying the measured
    torque (``idle_set_point_rpm``: above the standing speed by the governor's share of its band)."""
    _roadload(tmp_path / "roadload.parquet")
    c = _campaign(tmp_path)
    timing = IO.read_shift_timing(_timed_schedule(tmp_path / "shift_schedule.parquet",
                                                    {"delay_s": 0.3, "duration_s": 0.75, "decode_lag_s": 0.05}))
    fm = F.FittedMap(**{**c.fitted_map.__dict__, "idle_speed_rpm": 712.0, "idle_torque_nm": 120.0})
    c = F.CampaignParams(road_load=c.road_load, fitted_map=fm, sources=(), shift_timing=timing)
    allison, zf = load_sim_model("fmtv_allison_baseline"), load_sim_model("fmtv_zf_base_fd")
    p = c.apply(allison.params(), transmission=allison.parts.transmission.name)
    assert (p.shift_delay_s, p.shift_duration_s) == (0.3, 0.75)
    own = zf.params()
    q = c.apply(own, transmission=zf.parts.transmission.name)
    assert (q.shift_delay_s, q.shift_duration_s) == (own.shift_delay_s, own.shift_duration_s)
    # the same engine, the same set speed: 712 rpm + 50 rpm x (120 + friction) / (full load + friction)
    for x in (p, q):
        tfr = np.interp(712.0, x.friction_speed_rpm, x.friction_torque_nm)
        span = np.interp(712.0, x.wot_speed_rpm, x.wot_torque_nm) + tfr
        assert x.idle_speed_rpm == pytest.approx(712.0 + 50.0 * (120.0 + tfr) / span)
        assert 715.0 < x.idle_speed_rpm < 740.0


def test_a_shift_timing_that_is_not_two_times_is_refused_and_none_is_no_timing(tmp_path):
    for name, timing in (("neg", {"delay_s": -0.1, "duration_s": 0.6}), ("str", {"delay_s": "x", "duration_s": 0.6}),
                         ("zero", {"delay_s": 0.1, "duration_s": 0.0})):
        with pytest.raises(InputDataError, match=f"{name}.parquet.*not a delay and a duration"):
            IO.read_shift_timing(_timed_schedule(tmp_path / f"{name}.parquet", timing))
    assert IO.read_shift_timing(_timed_schedule(tmp_path / "none.parquet", None)) is None
