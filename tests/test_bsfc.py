"""BSFC map (study §4.4 steps 1-6): filter counts, the fit, the map against the emulator's truth, the artifact."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fmtvproc import artifacts
from fmtvproc import bsfc as B
from fmtvproc.config import load_engine
from fmtvproc.config.fuel_map import FuelMap, load_fuel_map
from fmtvproc.errors import FmtvprocError
from fmtvproc.lag import first_order_lag
from fmtvproc.synth.truth import fuel_map, sample_truth

SAMPLE = Path(__file__).resolve().parents[1] / "sample_logs" / "fmtv_m1078_2009"


@pytest.fixture(scope="module")
def decoded(tmp_path_factory):
    from fmtvproc.cli.main import run

    out = tmp_path_factory.mktemp("bsfc")
    assert run(["decode", str(SAMPLE / "manifest.toml"), "--out", str(out)]) == 0
    tables = []
    for f in sorted((out / "decoded").glob("*.parquet")):
        art = artifacts.read_table(f)
        if art.config["kind"] == "drive_cycle":
            tables.append((art.config["test"], art.table))
    return out, tables


@pytest.fixture(scope="module")
def result(decoded):
    return B.analyse(decoded[1])


@pytest.fixture(scope="module")
def truth_map():
    eng = load_engine("cat_c7")
    return fuel_map(sample_truth(2009), eng.friction_speed_rpm, eng.friction_torque_nm)


def _as_fuel_map(table) -> FuelMap:
    s, q, f, _ = B.map_grid(table)
    return FuelMap("fit", "", s, q, f, {}, None)


def _visited_inside(tables, filtered):
    """Speed and torque of every FTP-72 sample (0.1 s each, so equal time weights) inside the fitted hull."""
    from scipy.spatial import Delaunay

    d = pd.concat([t for _, t in tables])
    n, t = d["engine_speed_rpm"].to_numpy(), d["engine_torque_nm"].to_numpy()
    ok = np.isfinite(n) & np.isfinite(t) & (t > 0)
    hull = Delaunay(filtered[["engine_speed_rpm", "engine_torque_nm"]].to_numpy() / 1000.0)
    inside = hull.find_simplex(np.column_stack([n[ok], t[ok]]) / 1000.0) >= 0
    return n[ok][inside], t[ok][inside]


def _map_error(tables, filt, table, truth_map) -> float:
    """Mean |map / truth - 1| over the visited points. Like with like: both maps are functions of (speed, brake
    torque) and are evaluated at the same points, so this measures the fitted map as a map (what the simulator
    reads, feeding it its own physical torque). The points are the decoded ones, so the weights are the time the
    FTP-72 spends there as the logs show it. The decode's torque error (SPN 514 friction rounded to 1 %, and a
    steady SPN 513 rounded at idle in drive: +8 N·m there) is counted as map error here, not excused: a map
    fitted on decoded torque is shifted by it. Checked alternatives on the sample (docs/bsfc.md): the same
    measure at the truth trace's own (speed, torque) gives 1.9 %, and the map at the decoded point against the
    true instantaneous fuel rate 1.2 %."""
    n, t = _visited_inside(tables, filt.filtered)
    return float(np.mean(np.abs(_as_fuel_map(table).fuel_kgph_at(n, t) / truth_map.fuel_kgph_at(n, t) - 1)))


def test_filter_steps_keep_about_the_studys_fractions(result):
    """Study §4.4: 56 % after the derivative filter, 41 % after % torque >= 10 (127,353 -> 71,331 -> 51,950).
    The default threshold is calibrated to that (module constant); +-3 points since the sample's 10 Hz integer
    % torque lets the kept fraction move only in jumps. The sample never reaches 90 km/h, so step 5 keeps all."""
    steps = result[0].steps
    assert steps["rows"].iloc[0] == 7 * 13691  # seven drive cycles of 1369 s at 10 Hz
    assert steps["kept_pct"].iloc[1] == pytest.approx(56.0, abs=3.0)
    assert steps["kept_pct"].iloc[2] == pytest.approx(41.0, abs=3.0)
    assert list(steps["rows"]) == sorted(steps["rows"], reverse=True)


def test_fit_statistics(result):
    """R² >= 0.9 (the study's 92.3 %, issue 7); raw and scaled coefficients describe the same polynomial."""
    fit = result[1]
    assert fit.r_squared >= 0.9 and fit.r_squared_adj <= fit.r_squared
    c = fit.coefficients
    n, t = 1234.0, 456.0
    raw = sum(r.coef * n ** r.exponent_n * t ** r.exponent_t for r in c.itertuples())
    assert raw == pytest.approx(float(fit.predict(n, t)), rel=1e-9)  # exact algebra, rounding only
    assert np.all(c["std_err"] > 0) and np.all((c["p"] >= 0) & (c["p"] <= 1))


def test_map_is_a_full_monotone_grid(result):
    table = result[2]
    assert len(table) == B.SPEED_GRID_RPM.size * B.TORQUE_GRID_NM.size
    assert set(table["cell"]) <= set(B.CELL_FLAGS) and "fitted" in set(table["cell"])


def test_map_within_3_pct_of_truth(decoded, result, truth_map):
    """Issue 7: within 3 % of the emulator's truth map, time-weighted over the visited points in the fit.
    Measured (2026-12-21): 1.77 % mean absolute (bias -1.3 %), with the meter's lag compensated (9.55 % without)."""
    assert _map_error(decoded[1], result[0], result[2], truth_map) <= 0.03


def test_meter_lag_estimate_matches_the_truth(result):
    """The meter's time constant from the data (meter vs lagged ECU fuel rate) against the emulator's truth
    (truth.toml fuel_meter_lag_s = 1.649 s); the gain is ~ the fuel density (the ECU rate is in L/h)."""
    truth = tomllib.loads((SAMPLE / "truth.toml").read_text())["truth"]
    lag = result[0].meter_lag
    assert lag.time_constant_s == pytest.approx(truth["fuel_meter_lag_s"], rel=0.01)
    assert len(lag.per_test_s) == 7 and all(r > 0.999 for r in lag.r_squared.values())
    assert all(g == pytest.approx(0.8486, rel=0.01) for g in lag.gain.values())  # configs/fuels/df2.toml


def test_transient_filter_improves_the_map(decoded, result, truth_map):
    """Study §4.4: the transient filter removes the rows that carry the meter lag. That is a statement about the
    meter as logged (the study's procedure, ``meter_lag_s=0``): there the map is 9.55 % off truth with the
    filter and 10.89 % without it; required: at least 0.5 point better (well above rounding).

    With the lag compensated (the default) the emulator's transients carry no other error (its bus is sampled
    from a 10 Hz trace: no aliasing, no meter dynamics beyond first order), and the fit without the filter is
    then no worse (1.39 % against 1.77 %): the filter stays in the cascade for the study's row counts and for
    real logs, and the compensation, not the filter, is what brings the map within 3 % (asserted below)."""
    tables = decoded[1]
    filt, _, table = B.analyse(tables, meter_lag_s=0.0)
    with_filter = _map_error(tables, filt, table, truth_map)
    filt, _, table = B.analyse(tables, meter_lag_s=0.0, torque_rate_max_pct_per_s=None)
    assert _map_error(tables, filt, table, truth_map) > with_filter + 0.005
    assert _map_error(tables, result[0], result[2], truth_map) < with_filter / 3


def test_integrated_fuel_matches_the_meter(decoded, result):
    """Issue 7: fuel from the whole map (fitted, idle, overrun, extrapolated cells) along each measured trace
    within 2 % of the meter's. Measured: -0.19 % to +0.03 % with the SPN 513 overrun rule, -0.71 % to -0.42 %
    with the brake-torque-only rule (fuel cut off at every negative brake torque above idle + band)."""
    fmap = _as_fuel_map(result[2])
    for _, t in decoded[1]:
        meas = np.trapezoid(np.nan_to_num(t["fuel_flow_kgph"].to_numpy()), t["time_s"])
        est = np.trapezoid(B.trace_fuel_kgph(fmap, t["engine_speed_rpm"], t["engine_torque_nm"],
                                             torque_pct=t["engine_torque_pct"]), t["time_s"])
        assert est == pytest.approx(meas, rel=0.02)
        est = np.trapezoid(B.trace_fuel_kgph(fmap, t["engine_speed_rpm"], t["engine_torque_nm"]), t["time_s"])
        assert est == pytest.approx(meas, rel=0.02)


def test_lag_estimate_and_compensation_on_a_known_signal():
    """A first-order lag of known time constant on a random staircase is found and undone exactly."""
    rng = np.random.default_rng(7)
    n = 6000
    t = np.arange(n) * 0.1
    ecu = np.repeat(rng.uniform(2.0, 40.0, n // 50), 50)
    meter = 0.85 * first_order_lag(ecu, 0.1, 2.3) + 0.1
    table = pd.DataFrame({"test": "a", "time_s": t, "fuel_flow_kgph": meter, "fuel_rate_lph": ecu})
    lag = B.estimate_meter_lag(table)
    assert lag.time_constant_s == pytest.approx(2.3, rel=1e-3) and lag.gain["a"] == pytest.approx(0.85, rel=1e-3)
    np.testing.assert_allclose(B.compensate_meter_lag(table, 2.3), 0.85 * ecu + 0.1, rtol=1e-9)
    no_ecu = B.estimate_meter_lag(table.drop(columns="fuel_rate_lph"))
    assert no_ecu.time_constant_s == 0.0 and no_ecu.source.startswith("none")


def test_overrun_rule_uses_the_indicated_torque(result):
    """Negative brake torque above idle + band: cut off (0 kg/h) when SPN 513 reads 0 %, the T = 0 value when
    it is positive (partly fuelled); at and below idle + band always the T = 0 value."""
    fmap = _as_fuel_map(result[2])
    speed = np.array([1500.0, 1500.0, 800.0])
    fuel = B.trace_fuel_kgph(fmap, speed, np.array([-60.0, -20.0, -60.0]), torque_pct=np.array([0.0, 3.0, 0.0]))
    assert fuel[0] == 0.0
    assert fuel[1] == pytest.approx(float(fmap.fuel_kgph_at(1500.0, 0.0))) and fuel[1] > 0
    assert fuel[2] == pytest.approx(float(fmap.fuel_kgph_at(800.0, 0.0))) and fuel[2] > 0


def test_command_writes_a_loadable_checked_map(decoded, tmp_path, check_artifact):
    from fmtvproc.cli.bsfc_cmd import bsfc

    bsfc(inputs=[str(decoded[0] / "decoded" / "*.parquet")], out=tmp_path)
    target = tmp_path / "bsfc_map.parquet"
    fmap = load_fuel_map(target)
    assert fmap.speed_rpm[0] == 600 and fmap.torque_nm[-1] == 1300
    rc, text = check_artifact(target, tmp_path / "bsfc_fit.parquet")
    assert rc == 0, text
    assert (tmp_path / "bsfc_residuals.png").is_file() and (tmp_path / "bsfc_map.png").is_file()


def test_bad_input_gives_clear_errors(decoded):
    with pytest.raises(FmtvprocError, match="no drive-cycle table"):
        B.analyse([])
    test, t = decoded[1][0]
    with pytest.raises(FmtvprocError, match="engine_torque_nm"):
        B.analyse([(test, t.drop(columns=["engine_torque_nm"]))])
    with pytest.raises(FmtvprocError, match="meter lag"):
        B.analyse(decoded[1], meter_lag_s=-1.0)
    from fmtvproc.cli.bsfc_cmd import bsfc

    with pytest.raises(FmtvprocError, match="no decoded table"):
        bsfc(inputs=[str(decoded[0] / "nothing" / "*.parquet")], out=None)


def test_the_compiled_meter_lag_is_scipys_first_order_filter_bit_for_bit():
    """fmtvproc.lag replaced scipy.signal.lfilter (issue 24: scipy.signal cost 0.8 s of every command's start-up)
    with the same arithmetic; the sample campaign's artifacts stayed byte-identical. Checked here against lfilter
    itself on signals with zeros, steps and spikes, and lags from a tenth of a sample to 300 samples."""
    import math

    from scipy.signal import lfilter

    rng = np.random.default_rng(24)
    for n in (1, 2, 17, 50_000):
        x = rng.gamma(2.0, 10.0, n) * rng.integers(0, 2, n) + np.where(rng.random(n) < 0.01, 500.0, 0.0)
        for tau in (0.01, 0.7, 2.3, 30.0):
            a = math.exp(-0.1 / tau)
            expected = lfilter([1.0 - a], [1.0, -a], x, zi=[a * x[0]])[0]
            assert np.array_equal(first_order_lag(x, 0.1, tau), expected), (n, tau)
    assert np.array_equal(first_order_lag(x, 0.1, 0.0), x) and first_order_lag(np.array([]), 0.1, 1.0).size == 0


@pytest.mark.parametrize("seed", (260, 263, 265))
def test_the_standing_idle_of_a_truck_that_is_not_the_model(seed):
    """The independent truck's idle governor (``synth.truck._governor``: it carries the load below idle + 150 rpm
    and pushes 4 N·m per rpm below idle + 20) stands in drive where that push meets its converter's stall load
    (K_stall² law): n = idle + 20 - (n / K_stall)² / 4, 10-20 rpm below its set speed (720-780 rpm, drawn). The
    stage is told neither; within 1 rpm (the decoded speed's 0.125 rpm step, the ECU's noise), and the torque,
    the stall law's, within 12 N·m (J1939 sends the indicated and the friction torque in 1 % steps of the 1169 N·m
    reference torque)."""
    from fmtvproc.synth.independent import campaign

    c = campaign(seed, ())
    idle = B.standing_idle([(t.test, t.table) for t in c.tests])
    tk = c.truck
    n = tk.idle_speed_rpm
    for _ in range(60):  # the fixed point, a contraction here
        n = tk.idle_speed_rpm + 20.0 - (n / tk.k_stall_rpm_per_sqrt_nm) ** 2 / 4.0
    assert idle is not None and idle.samples > 1000
    assert idle.speed_rpm == pytest.approx(n, abs=1.0)
    assert idle.torque_nm == pytest.approx((n / tk.k_stall_rpm_per_sqrt_nm) ** 2, abs=12.0)
    assert tk.idle_speed_rpm - idle.speed_rpm > 5.0


def test_no_standing_idle_without_standing_samples():
    t = pd.DataFrame({"vehicle_speed_kph": np.full(500, 30.0), "accel_pedal_pct": 0.0,
                      "engine_speed_rpm": 1200.0, "engine_torque_nm": 50.0})
    assert B.standing_idle([("a", t)]) is None


@pytest.mark.parametrize("seed", (202, 225, 263))
def test_the_map_gives_the_independent_trucks_own_fuel_where_it_stands(seed):
    """Issue 18: stopped in drive, the truck holds one operating point for about a quarter of a drive cycle, and
    the low-torque plane the map's idle cells come from missed it by 1-5 % on the independent truck (seeds 202,
    225, 263: +5.1, -2.8, +3.1 % of the standing fuel at the samples' median speed and torque). The map is now
    anchored there (``bsfc.anchor_standing_idle``). The truth is the truck's own physics
    (``synth/truck.py``): at its standing speed (the existing idle test's fixed point) its indicated torque is
    the converter's stall load (n / K_stall)² plus its friction, accessories and speed losses, and its fuel that
    torque's power over its own efficiency law (``truck._eta``) and the LHV. The map read at the ECU's median
    speed and torque of the standing samples gives that fuel within 0.5 % (the meter is the truth lagged, with
    0.05 kg/h of noise over thousands of samples; what is left is the governor entering and leaving each stop:
    0.00-0.04 % on these seeds)."""
    import math

    from scipy.interpolate import RegularGridInterpolator

    from fmtvproc.synth import truck as TR
    from fmtvproc.synth.independent import campaign

    c = campaign(seed, ())
    _, fit, table = B.analyse([(t.test, t.table) for t in c.tests])
    tk = c.truck
    n = tk.idle_speed_rpm
    for _ in range(60):  # the standing speed: the governor's push against the stall load (a contraction)
        n = tk.idle_speed_rpm + 20.0 - (n / tk.k_stall_rpm_per_sqrt_nm) ** 2 / 4.0
    we = n * math.pi / 30.0
    fr = tk.friction_nm
    t_ind = ((n / tk.k_stall_rpm_per_sqrt_nm) ** 2 + fr[0] + fr[1] * n / 1000.0 + fr[2] * (n / 1000.0) ** 2
             + tk.accessory_w / we + tk.speed_loss_nm_per_krpm2 * (n / 1000.0) ** 2)
    eta = TR._eta(n, t_ind, tk.eta_peak, tk.eta_speed_curvature, tk.eta_part_load, tk.eta_part_load_torque_nm)
    true_kgph = t_ind * we / (eta * TR.LHV_J_PER_KG) * 3600.0
    anchor = fit.standing_anchor
    assert anchor is not None and anchor["samples"] > 1000
    s, q, fuel, _ = B.map_grid(table)
    mapped = float(RegularGridInterpolator((s, q), np.asarray(fuel, float))([[anchor["speed_rpm"],
                                                                               anchor["torque_nm"]]])[0])
    assert mapped == pytest.approx(true_kgph, rel=0.005)
    assert abs(anchor["amount_kgph"]) / true_kgph > 0.01  # the plane alone was off by more than 1 % here
