"""The independent truth truck (``fmtvproc.synth.truck``, ``synth.independent``), the cycle alignment, and the
joint choice of competing effects (issue 18)."""

from __future__ import annotations

import ast
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fmtvproc import gap as G
from fmtvproc import gap_joint as J
from fmtvproc.config import load_cycle
from fmtvproc.cycle_alignment import align
from fmtvproc.sim import effects as E
from fmtvproc.synth import independent as I
from fmtvproc.synth import truck as TR

SYNTH = Path(__file__).resolve().parents[1] / "fmtvproc" / "synth"


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
    return out


def test_the_emulator_never_reads_the_gap_and_the_truck_never_the_analysis_simulator():
    """Issue 18: hidden-effect campaigns are made by the truth's own physics, never by the analysis model or the
    gap's conditions correction."""
    for f in SYNTH.glob("*.py"):
        assert not any(m == "fmtvproc.gap" or m.startswith("fmtvproc.gap") for m in _imports(f)), f
    for f in (SYNTH / "truck.py", SYNTH / "independent.py"):
        assert not any(m.startswith("fmtvproc.sim") for m in _imports(f)), f


def _level_still(truck, target, temp_c=20.0, baro_kpa=98.21):
    track, heading, slope = I._lap_tables(1e9)
    n = target.size
    cond = TR.Conditions(temp_c, baro_kpa, np.zeros(n), np.zeros(n), track.lap_length_m, heading, slope * 0.0,
                         0.0, 50.0, 0.4, 15.0, 0.2)
    return TR.drive(truck, cond, target)


def test_steady_speed_needs_the_closed_form_road_load():
    """At a held 60 km/h on level ground in still air at 20 °C, the wheel force from the reported torque (through
    the truck's gear and efficiencies) equals A + B V + C V² + ½ ρ A Cd0 V², written here from the Truck's fields
    (not the truck's code). Tolerance 1 %: the driver's PID still dithers the pedal."""
    truck = I.draw_truck(np.random.default_rng(1))
    t = np.arange(0.0, 240.0, TR.STEP_S)
    target = np.interp(t, [0, 60, 240], [0, 60, 60])
    tab = _level_still(truck, target)
    late = tab[(tab.time_s > 150) & (tab.time_s < 230)]
    v = late.vehicle_speed_kph.to_numpy()
    assert np.all(np.abs(v - 60.0) < 1.0)
    g = int(late.gear_current.iloc[-1])
    assert (late.gear_current == g).all() and (late.tc_lockup == 1).all()
    net = (late.indicated_torque_nm - late.friction_torque_nm).to_numpy()
    force = net * truck.gear_ratio[g - 1] * truck.axle_ratio / truck.rolling_radius_m * \
        truck.gear_efficiency[g - 1] * truck.axle_efficiency
    rho = 98.21e3 / (287.05 * 293.15)
    closed = (truck.rolling_a_n + truck.rolling_b_n_per_kph * v + truck.mech_c_n_per_kph2 * v**2
              + 0.5 * rho * truck.frontal_area_m2 * truck.cd_zero_yaw * (v / 3.6) ** 2)
    assert force.mean() == pytest.approx(closed.mean(), rel=0.01)


def test_fuel_cut_off_waits_for_its_delay_and_stops_below_its_speed():
    """A slow stop in gear from 80 km/h: no fuel while the engine turns above the cut-off's speed once the
    delay has passed; fuelled at the idle quantity per revolution before the delay and below the speed."""
    truck = replace(I.draw_truck(np.random.default_rng(2)), fuel_cutoff_min_rpm=1200.0, fuel_cutoff_delay_s=1.5)
    t = np.arange(0.0, 230.0, TR.STEP_S)
    target = np.interp(t, [0, 70, 120, 160, 230], [0, 80, 80, 0, 0])
    tab = _level_still(truck, target)
    released = (tab.accel_pedal_pct == 0).to_numpy()
    run = np.zeros(len(tab))  # [s] time since the pedal was last pressed
    for i in range(1, len(tab)):
        run[i] = run[i - 1] + 0.1 if released[i] else 0.0
    tab["overrun_s"] = run
    above = (tab.engine_speed_rpm > 1250) & (tab.engine_speed_rpm.shift(1) > 1250)  # not the step of a downshift
    moving = (tab.time_s > 120.0) & (tab.vehicle_speed_kph > 5) & released
    cut = tab[moving & above & (tab.overrun_s > 1.6)]
    early = tab[moving & above & (tab.overrun_s < 1.35) & (tab.overrun_s > 0.15)]
    low = tab[moving & (tab.engine_speed_rpm < 1150) & (tab.engine_speed_rpm > truck.idle_speed_rpm + 200)]
    assert len(cut) > 5 and (cut.fuel_kgph == 0).all()
    assert len(early) > 3 and (early.fuel_kgph > 0).all()
    assert len(low) > 3 and (low.fuel_kgph > 0).all()
    never = _level_still(replace(truck, fuel_cutoff=False), target)
    assert (never[never.time_s.isin(cut.time_s)].fuel_kgph > 0).all()


def test_the_cycle_starts_after_a_stand_of_its_own():
    """The truck stands still until the driver's trace starts (plus the reaction), in every test."""
    c = I.campaign(5, ())
    for t in c.tests:
        v = t.table.vehicle_speed_kph.to_numpy()
        first = np.flatnonzero(v > 0.5)[0] * 0.1
        # FTP-72 leaves its first stand at 20 s
        assert first == pytest.approx(t.cycle_start_s + t.driver_reaction_s + 20.0, abs=1.5)


def test_cycle_start_is_found_within_half_a_second():
    """Issue 18's acceptance: cycle start offsets 0-120 s found within 0.5 s. 30 seeds x 3 tests of the
    independent truck (human drivers 0.1-0.4 s late, PID tracking, limiter and payload campaigns among them).
    The truth is when the truck starts the cycle: the trace's start plus the driver's reaction (no channel tells
    them apart)."""
    cycle = load_cycle("ftp72")
    errors = []
    hidden = [(), ("speed_limiter",), ("payload",)]
    for seed in range(300, 330):
        c = I.campaign(seed, hidden[seed % 3])
        for t in c.tests:
            al = align(t.table.time_s.to_numpy(), t.table.vehicle_speed_kph.to_numpy(), cycle.time_s,
                       cycle.speed_kph)
            assert al.follows, (seed, t.test, al)
            errors.append(al.offset_s - t.cycle_start_s - t.driver_reaction_s)
    errors = np.abs(errors)
    assert errors.max() <= 0.5, errors.max()


def test_the_alignments_fft_convolution_is_scipys_fftconvolve_bit_for_bit():
    """cycle_alignment computes its sums by FFT without scipy.signal (issue 24: 0.8 s of start-up); the steps are
    fftconvolve's, so the offsets found are unchanged. Checked against fftconvolve on the alignment's shapes
    (a cycle against a longer padded log, and equal lengths)."""
    from scipy.signal import fftconvolve

    from fmtvproc.cycle_alignment import _convolve_valid

    rng = np.random.default_rng(24)
    for m, n in ((100, 10), (13_720, 13_720), (31_234, 7_777)):
        log = np.concatenate([np.zeros(n // 2), rng.random(m) * 90.0, np.zeros(n // 2 + n)])
        cycle = (rng.random(n) * 90.0)[::-1]
        for a, b in ((log, cycle), (log * log, np.ones(n)), ((log > 0).astype(float), cycle * cycle)):
            assert np.array_equal(_convolve_valid(a, b), fftconvolve(a, b, mode="valid")), (m, n)


def test_a_test_that_does_not_follow_its_cycle_is_flagged_and_kept_out_of_the_dynamic_comparison():
    """An FTP-72 log declared as HWFET: the alignment says it does not follow (well under 85 % inside the
    driver's tolerance); the gap leaves it out of the speed measure and of the dynamic fuel comparison."""
    c = I.campaign(6, ())
    t = c.tests[0]
    m, notes = G.from_decoded(t.table, t.test, load_cycle("hwfet"))
    assert not m.alignment.follows and m.alignment.within_tolerance_pct < 60.0
    assert any("does not follow" in n for n in notes)
    ok, _ = G.from_decoded(t.table, t.test, load_cycle("ftp72"))
    assert ok.alignment.follows and ok.alignment.within_tolerance_pct > 95.0
    # the aligned table is the cycle's time: the truck's speed against the cycle's
    cyc = load_cycle("ftp72")
    trace = np.interp(ok.table.time_s, cyc.time_s, cyc.speed_kph)
    assert np.sqrt(np.mean((ok.table.vehicle_speed_kph - trace) ** 2)) < 2.0


def _ar1(rng, n, phi, sd):
    e = np.zeros(n)
    w = rng.normal(0.0, sd, n)
    for i in range(1, n):
        e[i] = phi * e[i - 1] + w[i]
    return e


def test_joint_choice_names_both_of_two_collinear_effects_and_neither_when_absent():
    """Regressors shaped like the torque signatures (a smooth load, one correlated with it at 0.8, and a third
    distractor correlated with both), AR(1) noise of 10 Hz residuals (phi 0.95), 66 blocks of 30 s like the
    torque samples of three FTP-72 tests (with 20 blocks the percentile intervals cover 78 %). 40 replications each:
    with both present (slopes 1.0 and 0.6) the chosen set is exactly the pair in >= 90 %; with none present the
    empty set in >= 90 %; each slope's 95 % interval covers its truth in >= 85 % of the replications (issue
    18's coverage figure)."""
    rng = np.random.default_rng(11)
    n = 20000  # 66 blocks of 30 s: the torque samples of three FTP-72 tests
    t = np.arange(n) / 10.0
    base = np.sin(t / 13.0) + 0.5 * np.sin(t / 5.0)
    s1 = base
    s2 = 0.8 * base + 0.6 * np.cos(t / 7.0)
    s3 = 0.5 * base + 0.5 * s2 + 0.3 * np.sin(t / 3.1)
    s = np.column_stack([s1, s2, s3])
    block = (np.arange(n) // 300)
    pair = none = covered = 0
    for _ in range(40):
        noise = _ar1(rng, n, 0.95, 0.15)
        got = J.choose(s, s1 + 0.6 * s2 + noise, block, allowed=lambda c, b: True, z_min=5.0, lags=150,
                       penalty=0.01, bootstrap=100, seed=int(rng.integers(1 << 30)))
        pair += got.members == (0, 1)
        if got.members == (0, 1):
            covered += sum(lo <= true <= hi for (lo, hi), true in zip(got.intervals, (1.0, 0.6), strict=True))
        empty = J.choose(s, noise, block, allowed=lambda c, b: True, z_min=5.0, lags=150, penalty=0.01,
                         bootstrap=0, seed=0)
        none += empty.members == ()
    assert pair >= 36 and none >= 36, (pair, none)
    assert covered >= 0.85 * 2 * pair, (covered, pair)  # each slope's interval


def test_intervals_refitted_beside_each_tests_offset_cover_what_the_offsets_pull_away():
    """The torque residual of a real truck carries each test's own rolling resistance error (the temperature
    correction is a model, tyres differ from day to day; on the independent truck it pulled the accessory 0-26 %
    low). Here three tests of 6700 samples each get an offset of their own along a positive, gear-stepped force
    shape (drawn from N(-0.4, 0.25) per test: one-sided, as the truck's), and a candidate correlated with that
    shape has slope 1. 40 replications: the candidate is chosen in >= 90 %; its interval from the choice alone
    covers 1 in fewer than half, widened by its refits beside a campaign-wide and a per-test offset (as
    ``gap`` does) in >= 85 %."""
    rng = np.random.default_rng(5)
    n_test = 6700
    n = 3 * n_test
    t = np.arange(n) / 10.0
    force = 1.0 + 0.6 * (np.sin(t / 40.0) > 0) + 0.3 * np.sin(t / 9.0)  # gear steps and speed
    s1 = 0.7 * force + 0.5 * np.sin(t / 13.0)
    which = np.arange(n) // n_test
    nuis = np.column_stack([force * (which == j) for j in range(3)])
    block = np.arange(n) // 300
    chosen = covered = covered_alone = 0
    for _ in range(40):
        r = s1 + nuis @ rng.normal(-0.4, 0.25, 3) + _ar1(rng, n, 0.95, 0.15)
        got = J.choose(s1[:, None], r, block, allowed=lambda c, b: True, z_min=5.0, lags=150, penalty=0.01,
                       bootstrap=100, seed=int(rng.integers(1 << 30)))
        if got.members != (0,):
            continue
        chosen += 1
        lo, hi = got.intervals[0]
        covered_alone += lo <= 1.0 <= hi
        for cols in (nuis.sum(1, keepdims=True), nuis):
            alt = J.refit(s1[:, None], r, block, (0,), cols, lags=150)[0]
            lo, hi = min(lo, alt[0]), max(hi, alt[1])
        covered += lo <= 1.0 <= hi
    assert chosen >= 36 and covered >= 0.85 * chosen, (chosen, covered)
    assert covered_alone < chosen / 2, covered_alone


def test_an_input_off_by_its_uncertainty_moves_a_member_by_its_share():
    """``shift``: a residual moved along one member's own signature moves that member by exactly the amount and
    the other not at all; moved along a mix, each by its share (least squares is linear)."""
    rng = np.random.default_rng(2)
    s = rng.normal(size=(500, 2))
    np.testing.assert_allclose(J.shift(s, (0, 1), 0.3 * s[:, 0]), [0.3, 0.0], atol=1e-12)
    np.testing.assert_allclose(J.shift(s, (0, 1), 0.3 * s[:, 0] - 2.0 * s[:, 1]), [0.3, -2.0], atol=1e-12)
    np.testing.assert_allclose(J.shift(s, (1,), s[:, 1]), [1.0], atol=1e-12)


def test_model_and_truth_lock_up_differ_only_by_the_physical_speed():
    """The lock-up candidate moves the converter gears' lock-up to a speed [km/h], bounded physically, not a
    scale of the model's own sensitivity."""
    from fmtvproc.config import load_track
    from fmtvproc.sim.model import load_sim_model

    p = load_sim_model("fmtv_allison_baseline").params()
    lib = {c.name: c for c in G.library(load_track("apg_oval"))}
    eff = E.lockup_at(p, 9.0)
    assert [v for v in eff.lockup_kph if math.isfinite(v) and v > 0] == [9.0] * int(
        np.sum(np.isfinite(p.lockup_kph) & (p.lockup_kph > 0)))
    assert lib["tc_lockup"].in_bounds(1.0, 2.4, {"lockup_kph": 9.0})
    assert not lib["tc_lockup"].in_bounds(1.0, -0.5, {"lockup_kph": 9.0})
    assert not lib["tc_lockup"].in_bounds(1.0, 1.0, {"lockup_kph": 60.0})


def test_cold_tyres_warm_over_the_distance_driven_not_the_lap_position():
    """The truck's tyre warm-up decays over the distance driven in the test: on a level lap in still air the same
    drive from two start positions gives the same trace, to the rounding of the distance's sum (it once decayed from
    the lap position, so a test that started 5 km round the lap began with warm tyres and the truth's amplitude was
    not the test's: the fuel then differed by several per cent)."""
    truck = replace(I.draw_truck(np.random.default_rng(3)), rolling_warmup=0.4, rolling_warmup_m=2000.0)
    t = np.arange(0.0, 300.0, TR.STEP_S)
    target = np.interp(t, [0, 40, 300], [0, 50, 50])
    track, heading, slope = I._lap_tables(400.0)
    n = target.size

    def drive(start_m):
        cond = TR.Conditions(20.0, 98.21, np.zeros(n), np.zeros(n), track.lap_length_m, heading, slope * 0.0,
                             start_m, 50.0, 0.4, 15.0, 0.2)
        return TR.drive(truck, cond, target)

    a, b = drive(0.0), drive(0.6 * track.lap_length_m)
    np.testing.assert_allclose(a.fuel_kgph.to_numpy(), b.fuel_kgph.to_numpy(), rtol=0.0, atol=1e-6)
    warm = drive(0.0)
    cold = TR.drive(replace(truck, rolling_warmup=0.0), TR.Conditions(
        20.0, 98.21, np.zeros(n), np.zeros(n), track.lap_length_m, heading, slope * 0.0, 0.0, 50.0, 0.4, 15.0, 0.2),
        target)
    assert warm.fuel_kgph.sum() > cold.fuel_kgph.sum()


def test_the_warm_up_is_stated_as_its_mean_rise_over_the_same_distance_in_model_and_truth():
    """The gap states cold tyres as the rise of f0 and f1 averaged over the first 10 km driven; the model's law
    (exponential) and the truck's (hyperbolic) each give it in closed form, checked here against the average
    taken numerically over a fine grid (trapezoid, 1 m: error below 1e-6)."""
    assert I.WARMUP_MEAN_OVER_M == E.WARMUP_MEAN_OVER_M
    x = np.linspace(0.0, E.WARMUP_MEAN_OVER_M, 10_001)
    for d in (500.0, 2000.0, 8000.0):
        model = E.RollingResistanceWarmup(0.3, d).mean_rise()
        assert model == pytest.approx(np.trapezoid(0.3 * np.exp(-x / d), x) / x[-1], abs=1e-6)
        truth = I.with_hidden(I.draw_truck(np.random.default_rng(4)), "rr_warmup", np.random.default_rng(5))[1]
        w, dt = truth["amplitude"], truth["distance_constant_m"]
        assert truth["mean_rise_10km"] == pytest.approx(np.trapezoid(w / (1.0 + x / dt), x) / x[-1], abs=1e-6)


def test_joint_choice_picks_a_nonlinear_value_with_the_set_and_never_two_of_one_group():
    """A candidate with a nonlinear parameter comes as one column per value (a group). The residual is made of
    the second value's column and a rival's: the chosen set is that column and the rival's in >= 90 % of 30
    replications of AR(1) noise, never two columns of the group, and the group's inclusion is reported on each of
    its columns alike. Fitted alone, the first value (correlated 0.9 with the second and with the rival) would
    soak up the rival's part: its single-column fit explains more than the true column's does."""
    rng = np.random.default_rng(12)
    n = 20000
    t = np.arange(n) / 10.0
    d_short = np.exp(-t / 300.0)
    d_long = np.exp(-t / 900.0)
    rival = 0.5 + 0.3 * np.sin(t / 40.0)
    s = np.column_stack([d_short, d_long, rival])
    groups = np.array([0, 0, 1])
    block = np.arange(n) // 300
    right = 0
    for _ in range(30):
        r = d_long + 0.4 * rival + _ar1(rng, n, 0.95, 0.05)
        got = J.choose(s, r, block, allowed=lambda c, b: True, z_min=5.0, lags=150, penalty=0.01, bootstrap=50,
                       seed=int(rng.integers(1 << 30)), groups=groups)
        assert not {0, 1} <= set(got.members)
        assert got.inclusion[0] == got.inclusion[1]
        right += got.members in ((1, 2), (2, 1))
    assert right >= 27, right


def test_rivals_are_the_values_the_held_out_error_cannot_tell_from_the_chosen_one():
    """Three values of one candidate's nonlinear parameter (decays over 600, 640 and 3000 s) beside a second
    candidate; the residual is the 600 s decay's. The 640 s column fits within the penalty's 1 % of it and is a
    rival (the interval of what is stated then spans both); the 3000 s one is not: its held-out error is
    several times the penalty worse (its correlation with the true column is 0.85)."""
    rng = np.random.default_rng(13)
    n = 20000
    t = np.arange(n) / 10.0
    s = np.column_stack([np.exp(-t / 600.0), np.exp(-t / 640.0), np.exp(-t / 3000.0), 0.5 + 0.3 * np.sin(t / 40.0)])
    groups = np.array([0, 0, 0, 1])
    block = np.arange(n) // 300
    r = s[:, 0] + 0.4 * s[:, 3] + _ar1(rng, n, 0.95, 0.05)
    got = J.choose(s, r, block, allowed=lambda c, b: True, z_min=5.0, lags=150, penalty=0.01, bootstrap=0, seed=0,
                   groups=groups)
    assert got.members == (0, 3)
    rivals = J.rivals(got, groups, 0.01)
    assert rivals == [(0, (1, 3))]
    alt = J.fitted(s, r, block, (1, 3), 150)
    assert alt.slopes[1] == pytest.approx(0.4, rel=0.1) and alt.intervals.shape == (2, 2)
