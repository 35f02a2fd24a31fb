"""Coast-down stage (issue 6): SAE J2263 road load, anemometer calibration, filters, identifiability, the
analytical check, bad input.

Truth comes from two places: the emulator's sample campaign (sample_logs/fmtv_m1078_2009/truth.toml: still-air
road load at 20 degC / 98.21 kPa, anemometer factors, Cd(Y) = cd0 (1 + g sin²Y)) and runs synthesised here
from the fit's own equation of motion with other coefficients (an exact model: recovery limited only by the
integration and the filter)."""

from __future__ import annotations

import dataclasses
import math
import os
import tempfile
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fmtvproc import artifacts
from fmtvproc.coastdown import check as C
from fmtvproc.coastdown import fit as F
from fmtvproc.coastdown import stage as S
from fmtvproc.coastdown.run import Calibration, RunInput, prepare
from fmtvproc.config import load_coastdown_settings, load_track, load_vehicle
from fmtvproc.errors import InputDataError, NoResultError

SAMPLE = Path(__file__).resolve().parents[1] / "sample_logs" / "fmtv_m1078_2009"
CALM, WINDY = "2009-02-17", "2009-02-18"
SPEEDS_KPH = np.arange(20.0, 90.1, 5.0)


@pytest.fixture(scope="module")
def truth():
    return tomllib.loads((SAMPLE / "truth.toml").read_text())["truth"]


@pytest.fixture(scope="module")
def runs_dir(tmp_path_factory):
    from fmtvproc.cli.main import run

    out = tmp_path_factory.mktemp("coast")
    assert run(["decode", str(SAMPLE / "manifest.toml"), "--out", str(out), "--csv",
                "--tests", "021709_0020", "--tests", "021809_0001"]) == 0
    return out / "runs"


@pytest.fixture(scope="module")
def runs(runs_dir):
    from fmtvproc.stages.coastdown import read_run

    return [read_run(f)[0] for f in sorted(runs_dir.glob("*.parquet"))]


@pytest.fixture(scope="module")
def sessions(runs_dir):
    """The whole decoded coast-down tests: the anemometer calibration's data (coasts, return legs, curves)."""
    from fmtvproc.stages.coastdown import read_run

    return [read_run(f)[0] for f in sorted((runs_dir.parent / "decoded").glob("*.parquet"))]


@pytest.fixture(scope="module")
def vehicle():
    v = load_vehicle("fmtv_m1078_a1r")
    return F.VehicleMass(v.test_mass_kg, v.effective_mass_kg, v.frontal_area_m2)


@pytest.fixture(scope="module")
def track():
    return load_track("apg_oval")


@pytest.fixture(scope="module")
def settings():
    return load_coastdown_settings()


@pytest.fixture(scope="module")
def result(runs, sessions, vehicle, track, settings):
    return S.analyse(runs, vehicle=vehicle, track=track, settings=settings, sessions=sessions)


def _force(rl, v=SPEEDS_KPH):
    return rl["f0_n"] + rl["f1_n_per_kph"] * v + rl["f2_n_per_kph2"] * v**2


def _road_load_error(res, truth, scope) -> float:
    """Largest relative error of the still-air standard road-load force, 20-90 km/h."""
    sa = truth["still_air_road_load"]
    est = _force(res.scope_fits[scope].road_load(res.settings, res.vehicle.frontal_area_m2))
    return float(np.max(np.abs(est / _force(sa) - 1.0)))


def test_still_air_road_load_recovered(result, truth):
    """Issue 6: within 1 % of truth at every speed 20-90 km/h from the calm day, 2 % from the windy day.
    Measured: 0.15 % (calm), 0.09 % (windy), 0.08 % (campaign)."""
    assert _road_load_error(result, truth, CALM) <= 0.01
    assert _road_load_error(result, truth, WINDY) <= 0.02
    assert _road_load_error(result, truth, S.CAMPAIGN) <= 0.01


def test_mechanical_and_aero_split(result, truth):
    """Runs in both directions with some along-track wind separate C from a0: the pooled fit recovers the truth's
    mechanical C within 10 % and cd0 within 1 % (measured 0.4 % and 0.2 %); the per-day SE are honest (HAC)."""
    f = result.scope_fits[S.CAMPAIGN]
    assert f.params["C"] / 3.6**2 == pytest.approx(truth["mech_c_n_per_kph2"], rel=0.10)
    assert f.params["a0"] == pytest.approx(truth["cd_zero_yaw"], rel=0.01)
    assert f.params["A"] == pytest.approx(truth["mech_a_n"], abs=4 * f.se["A"] + 1.0)


def test_anemometer_calibration(result, truth):
    """Issue 6 asks the factors within 1 %. The speed factor is (measured 0.05 %), and the offset within 0.5 deg.
    The angle factor is not identifiable to 1 % from a session in gusting wind (docs/coastdown.md): the
    calibration uses the whole decoded tests (curves included, where the speed channel reads the cross wind), and
    its reported cluster-robust SE is about 4 %. Measured 0.837 ± 0.040 against 0.859 (-2.5 %); the test asks the
    truth inside 2.5 standard errors and 10 %. Its honesty over seeds is test_calibration_error_is_what_it_says."""
    assert result.calibration.data == "sessions"
    cal = result.calibration
    assert cal.calibration.speed_factor == pytest.approx(truth["anemometer_speed_factor"], rel=0.01)
    assert cal.calibration.angle_offset_deg == pytest.approx(truth["anemometer_angle_offset_deg"], abs=0.5)
    err = abs(cal.calibration.angle_factor - truth["anemometer_angle_factor"])
    assert err <= 2.5 * cal.angle_factor_se and err <= 0.10 * truth["anemometer_angle_factor"]


def _calibration_on_seed(seed: int) -> dict:
    """Synthesise the two coast-down days of emulator seed ``seed``, decode them and calibrate on the whole
    tests: the factors' errors against that seed's truth, in % (offset in deg), with the reported SE."""
    from fmtvproc.cli.main import run
    from fmtvproc.coastdown.anemometer import calibrate
    from fmtvproc.stages.coastdown import read_run

    with tempfile.TemporaryDirectory() as tmp:
        camp, out = Path(tmp) / "camp", Path(tmp) / "build"
        tests = ["--tests", "021709_0020", "--tests", "021809_0001"]
        assert run(["synth", str(camp), "--seed", str(seed), *tests]) == 0
        assert run(["decode", str(camp / "manifest.toml"), "--out", str(out)]) == 0
        tr = tomllib.loads((camp / "truth.toml").read_text())["truth"]
        runs = [read_run(f)[0] for f in sorted((out / "runs").glob("*.parquet"))]
        sessions = [read_run(f)[0] for f in sorted((out / "decoded").glob("*.parquet"))]
        cal = calibrate(runs, load_track("apg_oval"), load_coastdown_settings(), sessions)
    ka = tr["anemometer_angle_factor"]
    return {"seed": seed, "angle_pct": 100 * (cal.calibration.angle_factor / ka - 1),
            "angle_se_pct": 100 * cal.angle_factor_se / ka,
            "speed_pct": 100 * (cal.calibration.speed_factor / tr["anemometer_speed_factor"] - 1),
            "offset_deg": cal.calibration.angle_offset_deg - tr["anemometer_angle_offset_deg"]}


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("FMTVPROC_SLOW"), reason="20 synthesised coast-down campaigns (about 1 min):"
                    " set FMTVPROC_SLOW=1 to run it")
def test_calibration_error_is_what_it_says(show):
    """Over 20 emulator seeds (other trucks' anemometer factors, other days' weather, never the sample's seed):
    the speed factor within 1 % and the offset within 0.5 deg in every one; the angle factor's errors scaled by
    their reported SE have an RMS between 0.6 and 1.5 (an honest SE gives 1; for 20 seeds the 95 % range is
    0.69-1.30), and its RMS error stays under 6 %. Measured on seeds 1-30: RMS 4.3 %, z RMS 1.11, speed factor
    within 0.40 %, offset within 0.26 deg. The coasts alone with the station's cross wind (the earlier method)
    gave an RMS of 22 % on the same seeds."""
    with ProcessPoolExecutor(2) as pool:
        rows = list(pool.map(_calibration_on_seed, range(1, 21)))
    table = pd.DataFrame(rows)
    show("\nanemometer calibration over 20 seeds (errors in %, offset in deg):\n"
         + table.round(2).to_string(index=False))
    assert (table.speed_pct.abs() <= 1.0).all()
    assert (table.offset_deg.abs() <= 0.5).all()
    z = table.angle_pct / table.angle_se_pct
    assert 0.6 <= float(np.sqrt(np.mean(z**2))) <= 1.5
    assert float(np.sqrt(np.mean(table.angle_pct**2))) <= 6.0


def test_yaw_dependence_of_drag(result, truth):
    """Cd(Y) of the pooled fit within 5 % of the truth's cd0 (1 + g sin²Y) over the yaw range the valid points
    cover (up to their 95th percentile of |yaw|, 16 deg). Measured: 0.2 % at most."""
    f = result.scope_fits[S.CAMPAIGN]
    yaws = np.concatenate([np.abs(p.yaw_deg[p.valid]) for p in result.prepared])
    grid = np.linspace(0.0, np.percentile(yaws, 95), 20)
    fitted = sum(f.params.get(f"a{k}", 0.0) * grid**k for k in range(5))
    true = truth["cd_zero_yaw"] * (1 + truth["cd_yaw_gain"] * np.sin(np.radians(grid)) ** 2)
    assert np.percentile(yaws, 95) > 8.0  # the windy day covers a useful yaw range
    assert np.max(np.abs(fitted / true - 1)) <= 0.05


def test_corrections_the_wrong_way_or_skipped_fail(runs, sessions, vehicle, track, settings, truth, monkeypatch):
    """Each correction applied the wrong way, applied twice, or the calibration skipped, breaks the recovery."""
    def err(s=settings):
        res = S.analyse(runs, vehicle=vehicle, track=track, settings=s, sessions=sessions)
        return max(_road_load_error(res, truth, CALM) / 0.01, _road_load_error(res, truth, WINDY) / 0.02)

    assert err() < 1.0
    assert err(dataclasses.replace(settings, calibrate=False)) > 1.0
    real_km = F.mechanical_factor
    monkeypatch.setattr(F, "mechanical_factor", lambda t, **kw: 1.0 / real_km(t, **kw))
    assert err() > 1.0
    monkeypatch.undo()
    k_a = dataclasses.replace(settings, aero="k_a")
    assert err(k_a) < 1.0  # the study's K_a on the reference density: the same result
    real_ka = F.aero_factor
    monkeypatch.setattr(F, "aero_factor", lambda t, p, **kw: 1.0 / real_ka(t, p, **kw))
    assert err(k_a) > 1.0  # K_a inverted
    monkeypatch.undo()
    # K_a on top of the measured density: the windy day's (16 degC, 93.4 kPa, K_a = 1.038) Cd comes out 3.8 %
    # high; the still-air force moves by 1.5 %, inside the windy day's 2 %, so the test is on cd0 (truth within 1 %)
    def windy_a0_error():
        res = S.analyse(runs, vehicle=vehicle, track=track, settings=settings, sessions=sessions)
        return abs(res.scope_fits[WINDY].params["a0"] / truth["cd_zero_yaw"] - 1)

    assert windy_a0_error() < 0.01
    monkeypatch.setattr(F, "aero_density_kg_m3", lambda c, s: c.air_density_kg_m3 / c.k_a)
    assert windy_a0_error() > 0.025


def test_analytical_check(result):
    """Study §6.1: the runs re-simulated at their own conditions (day's K_m and density, the wind they met) agree
    with the measured 90->20 km/h times within 2 % on average on the calm day (measured 0.1 %). The still-air
    standard-condition times are longer: the days were colder than 20 degC (more mechanical drag)."""
    chk = result.check
    calm = chk[chk.day == CALM]
    assert len(calm) == 10 and (calm.window_hi_kph == 90).all() and (calm.window_lo_kph == 20).all()
    assert np.mean(np.abs(calm.delta_pct)) < 2.0
    assert (calm.analytical_std_s > calm.experimental_s).all()


def test_still_air_simulation_matches_closed_form():
    """The study's A/B/C with 9099 kg: 70.965 s from 90 to 20 km/h in closed form (arctan integral)."""
    a, b, c, m = 819.135, 18.3576, 0.30751, 9099.0
    root = math.sqrt(4 * a * c - b * b)
    prim = lambda v: 2.0 / root * math.atan((2 * c * v + b) / root)  # noqa: E731
    closed = m / 3.6 * (prim(90) - prim(20))
    t, v = C.simulate_still_air(a, b, c, m, 91.0, 120.0, dt_s=0.05)
    assert C.window_time_s(t, v, 90, 20) == pytest.approx(closed, abs=0.02)
    assert closed == pytest.approx(70.965, abs=0.001)


def _synthetic_run(name, day, coeffs, wind_along_mps, *, heading_deg=0.0, seed=0, temp_c=20.0, baro_kpa=98.21,
                   area=6.0, m=8000.0, m_e=8700.0, gust_mps=0.0, cross_mps=1.0):
    """A run of the fit's own equation of motion with known coefficients (SI: A [N], B [N s/m], C [N s²/m²],
    a0, a2 [1/deg²]) in a steady wind along the track (+ = head wind) and across it, with an optional gust;
    10 Hz, from 92 km/h to 12 km/h."""
    rng = np.random.default_rng(seed)
    km = 1 + 0.0081 * (temp_c - 20.0)
    rho = baro_kpa * 1000 / (287.05 * (temp_c + 273.15))
    dt, v, t, rows = 0.1, 92 / 3.6, 0.0, []
    gust = 0.0
    while v > 12 / 3.6:
        gust = 0.95 * gust + math.sqrt(1 - 0.95**2) * gust_mps * rng.normal()
        u, c = v + wind_along_mps + gust, cross_mps
        vr, yaw = math.hypot(u, c), math.degrees(math.atan2(c, u))
        drag = ((coeffs["A"] + coeffs["B"] * v + coeffs["C"] * v * v) / km
                + 0.5 * rho * area * vr**2 * (coeffs["a0"] + coeffs["a2"] * yaw**2))
        rows.append((t, v * 3.6, vr * 3.6, yaw))
        v -= drag / m_e * dt  # fine enough at 10 Hz for a smooth coast (checked against the fit's tolerance)
        t += dt
    tb = pd.DataFrame(rows, columns=["time_s", "vehicle_speed_kph", "wind_speed_rel_kph", "wind_yaw_deg"])
    tb["ambient_temp_c"], tb["baro_kpa"], tb["grade_pct"] = temp_c, baro_kpa, 0.0
    return RunInput(name=name, test="synthetic", run=0, day=day, table=tb)


OTHER_TRUCK = {"A": 450.0, "B": 30.0, "C": 0.9, "a0": 0.62, "a2": 4e-4}


def test_other_truck_recovered_exactly(settings):
    """Another truth, exact model, runs in both directions (head and tail wind 2 m/s, cross winds of 0.5 to
    3 m/s, a small gust), 12 degC, 92 kPa: A within 2 %, B, C, a0 within 1 %, a2 within 10 %, the still-air
    force within 0.5 % (Euler integration at 10 Hz is the only model error: about +1 % on A)."""
    s = dataclasses.replace(settings, calibrate=False)
    runs = [_synthetic_run(f"r{i}.csv", "d", OTHER_TRUCK, 2.0 if i % 2 else -2.0, seed=i, temp_c=12.0,
                           baro_kpa=92.0, gust_mps=0.5, cross_mps=0.5 + 0.5 * i) for i in range(6)]
    res = S.analyse(runs, vehicle=F.VehicleMass(8000.0, 8700.0, 6.0), track=None, settings=s)
    f = res.scope_fits[S.CAMPAIGN]
    assert f.params["A"] == pytest.approx(OTHER_TRUCK["A"], rel=0.02)
    for k in ("B", "C", "a0"):
        assert f.params[k] == pytest.approx(OTHER_TRUCK[k], rel=0.01), k
    assert f.params["a2"] == pytest.approx(OTHER_TRUCK["a2"], rel=0.10)
    rho_ref = 98.21e3 / (287.05 * 293.15)
    v = SPEEDS_KPH / 3.6
    true = OTHER_TRUCK["A"] + OTHER_TRUCK["B"] * v + (OTHER_TRUCK["C"] + 0.5 * rho_ref * 6.0 * OTHER_TRUCK["a0"]) * v**2
    assert _force(res.road_load) == pytest.approx(true, rel=0.005)


def test_steady_cross_wind_makes_yaw_terms_unidentifiable(settings):
    """With the same cross wind on every run, V_r² Y² is nearly constant: the yaw terms would pose as part of A.
    The condition number catches it, and a2, a4 are reported missing with the reason."""
    s = dataclasses.replace(settings, calibrate=False)
    runs = [_synthetic_run(f"r{i}.csv", "d", OTHER_TRUCK, 2.0 if i % 2 else -2.0, seed=i, gust_mps=0.5)
            for i in range(6)]
    f = S.analyse(runs, vehicle=F.VehicleMass(8000.0, 8700.0, 6.0), track=None, settings=s).scope_fits[S.CAMPAIGN]
    assert "a2" not in f.params and "not identifiable: condition number" in f.missing["a2"]


def test_still_air_cannot_separate_mechanical_and_aero(settings):
    """In still air V_r = V: a run reports the combined quadratic and leaves C and a0 missing with the reason;
    the pooled fit is refused with a clear message (exit 1 from the command)."""
    s = dataclasses.replace(settings, calibrate=False)
    runs = [_synthetic_run(f"still{i}.csv", "d", OTHER_TRUCK, 0.0, seed=i) for i in range(2)]
    for r in runs:
        r.table["wind_yaw_deg"] = 0.0
        r.table["wind_speed_rel_kph"] = r.table["vehicle_speed_kph"]
    with pytest.raises(NoResultError, match="not separable"):
        S.analyse(runs, vehicle=F.VehicleMass(8000.0, 8700.0, 6.0), track=None, settings=s)
    f = F.fit("one", [prepare(runs[0], s, Calibration())], {"d": F.DayConditions("d", 20.0, 98.21, 1.0, 1.0, 1.1671)},
              F.VehicleMass(8000.0, 8700.0, 6.0), s, pooled=False)
    assert "not separable" in f.missing["C"] and "not separable" in f.missing["a0"]
    assert "f2_test" in f.params and "yaw" in f.missing["a2"]


def test_artifacts_checked_and_reproducible(runs_dir, tmp_path, check_artifact):
    from fmtvproc.cli.main import run

    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        assert run(["coastdown", str(runs_dir / "*.parquet"), "--out", str(out), "--no-figures"]) == 0
    names = ("roadload_runs", "roadload", "anemometer", "coastdown_check")
    for n in names:
        assert (a / f"{n}.parquet").read_bytes() == (b / f"{n}.parquet").read_bytes(), n
    rc, text = check_artifact(*[a / f"{n}.parquet" for n in names])
    assert rc == 0, text
    per_run = artifacts.read_table(a / "roadload_runs.parquet").table
    study_columns = ["file", "duration_s", "points_analysed", "mech_a_n", "mech_b_n_per_kph", "mech_c_n_per_kph2",
                     "a0", "a1", "a2", "a3", "a4"]
    assert set(study_columns) <= set(per_run.columns) and len(per_run) == 20
    assert per_run.a1.isna().all() and per_run.missing.str.contains("symmetric").all()
    pooled = artifacts.read_table(a / "roadload.parquet").table
    assert pooled.selected.sum() == 1 and set(pooled.scope) == {CALM, WINDY, S.CAMPAIGN}
    assert (pooled.runs_per_direction.str.contains('"A-B": 5') & pooled.runs_per_direction.str.contains('"C-D": 5')
            )[pooled.scope != S.CAMPAIGN].all()


def test_calibration_reads_the_whole_tests_beside_the_runs(runs_dir, tmp_path, capsys):
    """By default the calibration reads decoded/<test>.parquet beside the run folder; '--calibration-data runs'
    keeps it to the coasts; a pattern that matches nothing is a usage error that says what to give."""
    from fmtvproc.cli.main import run

    def data_used(*extra):
        out = tmp_path / f"o{len(extra)}"
        assert run(["coastdown", str(runs_dir / "*.parquet"), "--out", str(out), "--no-figures", *extra]) == 0
        table = artifacts.read_table(out / "anemometer.parquet")
        return set(table.table["data"]), {s["file"] for s in table.sources}

    data, sources = data_used()
    assert data == {"sessions"} and {"021709_0020.parquet", "021809_0001.parquet"} <= sources
    data, sources = data_used("--calibration-data", "runs")
    assert data == {"runs"} and "021709_0020.parquet" not in sources
    capsys.readouterr()
    assert run(["coastdown", str(runs_dir / "*.parquet"), "--out", str(tmp_path / "x"), "--no-figures",
                "--calibration-data", str(tmp_path / "nothing*.parquet")]) == 2
    err = capsys.readouterr().err
    assert "no decoded test matches --calibration-data" in err and "'runs'" in err
    assert not (tmp_path / "x").exists()


def test_csv_runs_give_the_same_result(runs_dir, tmp_path):
    from fmtvproc.cli.main import run

    assert run(["coastdown", str(runs_dir / "*.csv"), "--out", str(tmp_path / "c"), "--no-figures",
                "--vehicle", "fmtv_m1078_a1r", "--track", "apg_oval"]) == 0
    assert run(["coastdown", str(runs_dir / "*.parquet"), "--out", str(tmp_path / "p"), "--no-figures"]) == 0
    c = artifacts.read_table(tmp_path / "c" / "roadload.parquet").table
    p = artifacts.read_table(tmp_path / "p" / "roadload.parquet").table
    assert c.f2_n_per_kph2.to_numpy() == pytest.approx(p.f2_n_per_kph2.to_numpy(), rel=1e-3)


def test_bad_runs_are_reported_and_the_others_processed(runs_dir, tmp_path, capsys):
    """A run with no valid points, a missing wind channel, a run shorter than the window, NaNs, an unreadable
    file: each its own message, and the rest is processed."""
    from fmtvproc.cli.main import run

    bad = tmp_path / "in"
    bad.mkdir()
    files = sorted(runs_dir.glob("*.csv"))
    for f in files:
        (bad / f.name).write_bytes(f.read_bytes())
    t = pd.read_csv(files[0])
    t.assign(wind_yaw_deg=60.0).to_csv(bad / "021709_0020_run01.csv", index=False)  # no valid point
    pd.read_csv(files[1]).drop(columns=["wind_yaw_deg"]).to_csv(bad / "021709_0020_run02.csv", index=False)
    t3 = pd.read_csv(files[2])
    t3[t3.vehicle_speed_kph > 40].to_csv(bad / "021709_0020_run03.csv", index=False)  # short of 20 km/h
    t4 = pd.read_csv(files[3])
    t4.loc[100:120, "vehicle_speed_kph"] = np.nan
    t4.to_csv(bad / "021709_0020_run04.csv", index=False)
    (bad / "021709_0020_run05.csv").write_text("time_s,vehicle_speed_kph\n0,abc\n")
    rc = run(["coastdown", str(bad / "*.csv"), "--out", str(tmp_path / "o"), "--no-figures",
              "--vehicle", "fmtv_m1078_a1r", "--track", "apg_oval"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "021709_0020_run01.csv: rejected: only 0 valid points" in err and "after yaw 0" in err
    assert "021709_0020_run02.csv: rejected: run lacks channel(s) wind_yaw_deg" in err and "LapDAQ" in err
    assert "021709_0020_run03.csv: covers 91->40 km/h only" in err
    assert "21 sample(s) with missing values (first at t = 10.0 s)" in err
    assert "021709_0020_run05.csv" in err
    per_run = artifacts.read_table(tmp_path / "o" / "roadload_runs.parquet").table
    assert (per_run.status == "rejected").sum() == 3


def test_figures_are_one_per_day_and_stale_ones_go(runs_dir, tmp_path):
    """The runs of a day as one small-multiples figure beside the day's drag figure (issue 23: twenty near-identical
    per-run figures filled the report); figures of runs the stage no longer has are removed, another file kept."""
    from fmtvproc.cli.main import run

    out = tmp_path / "p"
    (out / "coastdown").mkdir(parents=True)
    for name in ("021709_0020_run01.png", "runs_2001-01-01.png", "mine.png"):
        (out / "coastdown" / name).write_bytes(b"old")
    assert run(["coastdown", str(runs_dir / "*.parquet"), "--out", str(out)]) == 0
    days = sorted(artifacts.read_table(out / "roadload_runs.parquet").table["day"].astype(str).unique())
    assert sorted(p.name for p in (out / "coastdown").glob("*.png")) == sorted(
        ["mine.png"] + [f"{kind}_{d}.png" for d in days for kind in ("check", "drag", "runs")])
    import matplotlib.image as mpimg

    img = mpimg.imread(out / "coastdown" / f"runs_{days[0]}.png")
    assert img.shape[1] > 1000 and img.shape[0] > 400  # a grid of panels, not one run


def test_no_valid_run_exits_1(runs_dir, tmp_path, capsys):
    from fmtvproc.cli.main import run

    for f in sorted(runs_dir.glob("*.csv"))[:2]:  # one run each way; every point far off in yaw
        pd.read_csv(f).assign(wind_yaw_deg=lambda t: np.where(t.index % 2, 60.0, -60.0) + 0 * t.time_s).to_csv(
            tmp_path / f.name, index=False)
    assert run(["coastdown", str(tmp_path / "*.csv"), "--out", str(tmp_path / "o"),
                "--vehicle", "fmtv_m1078_a1r", "--track", "apg_oval"]) == 1
    err = capsys.readouterr().err
    assert "error: " in err and "no coast-down run has enough valid points" in err
    assert not (tmp_path / "o").exists()
    assert run(["coastdown", str(tmp_path / "021709_0020_run01.csv"), "--out", str(tmp_path / "o"),
                "--vehicle", "fmtv_m1078_a1r", "--track", "apg_oval"]) == 1
    assert "calibration needs data in opposite directions" in capsys.readouterr().err


def test_settings_errors_name_the_key(tmp_path):
    text = (Path(__file__).resolve().parents[1] / "configs" / "coastdown" / "j2263.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('aero = "density"', 'aero = "both"'))
    with pytest.raises(Exception, match=r"correction.aero.*must be one of density, k_a"):
        load_coastdown_settings(bad)
    with pytest.raises(InputDataError, match="run lacks channel"):
        S.check_channels(pd.DataFrame({"time_s": [0.0]}), "x.csv")
