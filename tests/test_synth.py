"""The emulator: its campaign lands near the study's figures, its physics agrees with independent closed forms,
and it is deterministic. Expected values: study §4.4 (fuel economy 6.29 mi/gal mean, min 5.80, max 6.62, COV
4.31 %), Figures 24/25 (90->20 km/h coast-down 68-84 s), §4.4 shift table (order-corrected)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fmtvproc.synth import bus, campaign
from fmtvproc.synth import truth as T
from fmtvproc.synth.campaign import campaign_summary
from fmtvproc.synth.coast import coast, mechanical_factor
from fmtvproc.synth.environment import relative_wind, wind_sensor


@pytest.fixture(scope="module")
def built():
    return campaign.build_campaign(2009)


def test_campaign_lands_near_the_study(built):
    truth, recordings = built
    s = campaign_summary(truth, recordings)
    assert len(s["mpg"]) == 7
    assert 6.0 <= s["mpg_mean"] <= 6.6  # study 6.29 mean of 7 tests
    assert 1.0 <= s["mpg_cov_pct"] <= 6.0  # study 4.31 % ("a few percent")
    assert min(s["mpg"], key=s["mpg"].get) == "021709_0005"  # the study's outlier is the lowest
    days = {r.test_id: r.date for r in recordings if r.kind == "drive_cycle"}
    assert sorted(days.values()).count("2009-02-17") == 3 and sorted(days.values()).count("2009-02-19") == 4
    for test_id, times in s["coastdown_90_20_s"].items():
        assert len(times) >= 10, test_id  # at least 10 runs a day (study §4.5)
        assert all(t is not None and 62.0 <= t <= 88.0 for t in times), (test_id, times)  # study 68-84 s
    for key, v in T._UP.items():
        assert truth.up_kph[key] == pytest.approx(v, abs=1.5)


def test_coastdown_truth_matches_the_closed_form_in_still_air():
    """Anchor independent of the simulator: no wind, level straight, t(90->20) = M_e/3.6 ∫ dV/(A'+B'V+C'V²)."""
    truth = T.sample_truth(7)
    day = T.Day("2009-02-17", 20.0, 98.21, 30.0, 0.0, 0.0, 0.0, 10.0, 0.0)
    track = T.track(truth)
    n = 4000
    out = coast(truth, day, track, start_lap_m=0.0, start_kph=92.0, stop_kph=15.0, wind_mps=np.zeros(n),
                wind_from_deg=np.zeros(n))
    t20 = np.interp(-20.0, -out["v"], out["t"]) - np.interp(-90.0, -out["v"], out["t"])
    a, b, c = truth.mech_a_n, truth.mech_b_n_per_kph, truth.mech_c_total_n_per_kph2
    assert mechanical_factor(20.0) == 1.0
    root = math.sqrt(4 * a * c - b * b)
    prim = lambda v: 2.0 / root * math.atan((2 * c * v + b) / root)  # noqa: E731
    m_e = truth.test_mass_kg + truth.wheel_inertia_kgm2 / 0.574**2
    expected = m_e / 3.6 * (prim(90) - prim(20))
    assert t20 == pytest.approx(expected, abs=0.02)  # RK4 at 0.05 s, 10 Hz sampling interpolated
    assert out["x"][-1] < track.straight_length_m  # a run stays on its level straight


def test_relative_wind_geometry():
    """Still air: relative wind = vehicle speed, yaw 0. A 10 m/s wind from the right (90 deg) at 36 km/h:
    relative speed 10·√2 m/s, yaw +45 deg (clockwise from ahead)."""
    speed, yaw = relative_wind(np.array([50.0]), np.array([0.0]), np.array([0.0]), np.array([0.0]))
    assert speed[0] == pytest.approx(50.0) and yaw[0] == pytest.approx(0.0)
    speed, yaw = relative_wind(np.array([36.0]), np.array([0.0]), np.array([10.0]), np.array([90.0]))
    assert speed[0] == pytest.approx(10 * math.sqrt(2) * 3.6) and yaw[0] == pytest.approx(45.0)


@pytest.mark.parametrize("direction", ["counterclockwise", "clockwise"])
def test_the_coasts_one_sample_track_and_wind_are_the_array_functions_bit_for_bit(direction):
    """The coast integrator's one-sample heading, grade and relative wind (``coast._Lap``, kept for speed: the
    array functions cost 70 us a call there) give the bits of ``Track.heading_deg``, ``Track.grade_pct`` and
    ``relative_wind`` at lap distances over three laps (each point A-D exactly too) and random winds."""
    import dataclasses

    from fmtvproc.synth.coast import _Lap

    track = dataclasses.replace(T.track(T.sample_truth(7)), lap_direction=direction)
    lap = _Lap(track)
    rng = np.random.default_rng(3)
    points = np.array(list(track.point_distance_m.values()) + [track.lap_length_m])
    s = np.concatenate([points, points + track.lap_length_m, rng.uniform(0.0, 3 * track.lap_length_m, 3000)])
    heading = track.heading_deg(s)
    assert [float(lap.heading_deg(x)) for x in s] == heading.tolist()
    assert [lap.grade_pct(x) for x in s] == track.grade_pct(s).tolist()
    v, w, wd = rng.uniform(0, 100, s.size), rng.uniform(0, 12, s.size), rng.uniform(0, 360, s.size)
    speed, yaw = relative_wind(v, heading, w, wd)
    east, north = -w * np.sin(np.radians(wd)), -w * np.cos(np.radians(wd))
    one = [lap.relative_wind(v[k], heading[k], east[k], north[k]) for k in range(s.size)]
    assert [float(a) for a, _ in one] == speed.tolist() and [float(b) for _, b in one] == yaw.tolist()


def test_wind_sensor_conversions():
    """1.25 mph per Hz; below the 1.2 mph threshold the cups stand still; vane 0-5 V over 0-355 deg, aft."""
    truth = T.sample_truth(3, {"anemometer_speed_factor": 1.0, "anemometer_angle_factor": 1.0,
                               "anemometer_angle_offset_deg": 0.0})
    rng = np.random.default_rng(0)
    hz, volts = wind_sensor(truth, np.array([40.0, 1.0]), np.array([0.0, 0.0]), rng)
    assert hz[0] == pytest.approx(40.0 / 1.609344 / 1.25, rel=0.05) and hz[1] == 0.0
    assert volts[0] == pytest.approx(180.0 / 355.0 * 5.0, abs=0.05)  # wind from ahead: vane at 180 deg


def test_bus_encoding_quantizes_and_marks_not_available():
    vals = {"engine_speed_rpm": np.array([650.06, np.nan, 9000.0]), "engine_torque_pct": np.array([11.4, 0, 300]),
            "demand_torque_pct": np.zeros(3), "torque_mode": np.ones(3)}
    data = bus.encode(vals, bus.LAYOUT[61444], 3)
    rpm_raw = data[:, 3].astype(int) | (data[:, 4].astype(int) << 8)
    assert rpm_raw[0] == round(650.06 / 0.125)  # SPN 190: 0.125 rpm/bit
    assert rpm_raw[1] == 0xFFFF  # missing -> not available
    assert rpm_raw[2] == 0xFAFF  # 9000 rpm is beyond the SPN range: clipped to the largest data value
    assert data[2, 2] == 0xFA  # 300 % clipped to the largest valid raw value
    assert bus.can_id(61444, 0x00, 3) == 0x0CF00400
    assert bus.can_id(60416, 0x00, 7) == 0x1CECFF00  # PDU1: destination global


def test_build_is_deterministic():
    a = campaign.build_campaign(11, tests=["021709_0009"])[1][0]
    b = campaign.build_campaign(11, tests=["021709_0009"])[1][0]
    assert np.array_equal(a.frames.data, b.frames.data) and np.array_equal(a.frames.timestamp_s, b.frames.timestamp_s)
    assert a.lapdaq.equals(b.lapdaq)


def test_truth_driver_stays_inside_the_drivers_aid_tolerance(built):
    """The emulated driver lags the trace (reaction delay 0.1-0.3 s) but stays within ±2 mph / ±1 s wherever the
    drive-day speed limiter lets it: on the trace capped at where the limiter's 2 km/h band starts (SpeedLimiter's
    default, fmtvproc/synth/campaign.py). The limiter is the sample's hidden high-speed effect: the truck falls
    outside the tolerance on the uncapped FTP-72 (above about 85 km/h, between 200 and 300 s) and never
    reaches the limit."""
    from fmtvproc.sim.effects import SpeedLimiter
    from fmtvproc.sim.summary import following

    truth, recordings = built
    assert -0.3 <= truth.driver_lookahead_s <= -0.1
    band_start_kph = truth.speed_limiter_kph - SpeedLimiter(truth.speed_limiter_kph).band_kph
    for rec in recordings:
        if rec.kind != "drive_cycle":
            continue
        trace = rec.truth_trace
        capped = trace.assign(target_speed_kph=np.minimum(trace.target_speed_kph, band_start_kph))
        assert following(capped)["outside_tolerance"] == 0, rec.test_id
        assert following(trace)["outside_tolerance"] > 0, rec.test_id
        assert trace.vehicle_speed_kph.max() < truth.speed_limiter_kph
