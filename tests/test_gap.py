"""The gap stage: its statistics, its localization, the shipped campaign end to end (CAN logs -> decode ->
fitted parameters -> gap), and the acceptance over seeded hidden-effect campaigns (issue 9)."""

from __future__ import annotations

import json
import math
import os
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd
import pytest
from model_truth import STRENGTHS, hidden_campaign

from fmtvproc import gap as G
from fmtvproc.cli.main import run
from fmtvproc.config import load_cycle, load_track
from fmtvproc.sim.model import load_sim_model

SAMPLE = Path(__file__).resolve().parents[1] / "sample_logs" / "fmtv_m1078_2009"

#: seeds of the model-truth regression campaigns; the thresholds (GapSettings) were set on seeds 1-5 of the same
#: generator and on the shipped campaign, never on these. FMTVPROC_SLOW=full runs the 30 seeds of issue 9's
#: acceptance (300 campaigns); FMTVPROC_SLOW=1 (CI) the first 10 of them: since issue 18 the search runs more rounds
#: and more candidates, and the independent truth's acceptance shares CI's time (docs/gap.md has both results)
ACCEPTANCE_SEEDS = range(100, 130) if os.environ.get("FMTVPROC_SLOW") == "full" else range(100, 110)
EFFECTS = list(STRENGTHS)
SLOW = pytest.mark.skipif(not os.environ.get("FMTVPROC_SLOW"), reason="gap regression over 100 seeded model-truth "
                          "campaigns: set FMTVPROC_SLOW=1 to run it (FMTVPROC_SLOW=full: 300)")


def test_hac_standard_error_holds_its_size_on_autocorrelated_noise():
    """AR(1) noise (phi 0.95, like 10 Hz residuals) against a smooth regressor: the OLS z of a zero slope is far
    too often beyond 3; the HAC z is not (the reason for the HAC; issue 9). 200 replications: HAC rejects at
    |z| > 3 at most 5 % (nominal 0.3 %, short lag window), OLS at least 30 %."""
    rng = np.random.default_rng(0)
    n = 3000
    s = np.sin(np.arange(n) / 200.0)
    seg = np.zeros(n, int)
    hac_rej = ols_rej = 0
    for _ in range(200):
        e = np.zeros(n)
        w = rng.normal(0, 1, n)
        for i in range(1, n):
            e[i] = 0.95 * e[i - 1] + w[i]
        a, se = G.hac_slope(s, e, seg, 150)
        ols_se = np.sqrt(np.sum((e - a * s) ** 2) / (n - 1) / (s @ s))
        hac_rej += abs(a / se) > 3
        ols_rej += abs(a / ols_se) > 3
    assert hac_rej <= 10 and ols_rej >= 60, (hac_rej, ols_rej)


def test_windows_find_a_step_in_the_residual():
    """A fuel-rate excess of 2 kg/h from 200 to 300 s (the study's Figure 34 window) on noise: one significant
    window, its edges within 3 s."""
    cycle = load_cycle("ftp72")
    n = int(round(cycle.duration_s / 0.1)) + 1
    rng = np.random.default_rng(1)
    t = np.arange(n) * 0.1
    fuel = 5.0 + rng.normal(0, 0.3, n) + np.where((t >= 200) & (t < 300), 2.0, 0.0)
    table = pd.DataFrame({"time_s": t, "vehicle_speed_kph": np.full(n, 50.0), "fuel_rate_lph": fuel / 0.85,
                          "engine_torque_nm": np.zeros(n), "gear_selected": np.full(n, 6.0)})
    m = G.Measured("x", cycle, table, 20.0, 98.21, 0.0)
    trace = pd.DataFrame({"fuel_rate_lph": np.full(n, 5.0 / 0.85), "engine_torque_nm": np.zeros(n)})
    w = G.windows([m], {"x": trace}, 0.85, G.GapSettings())
    sig = w[w.significant]
    assert len(sig) == 1
    assert sig.start_s.iloc[0] == pytest.approx(200.0, abs=3.0) and sig.end_s.iloc[0] == pytest.approx(300.0, abs=3.0)
    assert sig.fuel_gap_g.iloc[0] == pytest.approx(-2.0 * 100.0 / 3.6, rel=0.1)  # model - measured


@pytest.fixture(scope="module")
def sample_gap(sample_params, tmp_path_factory):
    build, params = sample_params
    out = tmp_path_factory.mktemp("gap")
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = run(["--json", "gap", *sorted(str(f) for f in (build / "decoded").glob("*.parquet")),
                    "--params", str(params), "--out", str(out)])
    assert code == 0
    return out, json.loads(buf.getvalue())


def test_shipped_campaign_end_to_end(sample_gap):
    """CAN logs -> decode -> fitted road load, map and schedule -> gap. The emulator's truth carries what the
    default model leaves out (sample_logs/.../truth.toml): a fuel-meter lag of 1.649 s, an accessory load of
    3.46 kW and 6.98 kW more on test 021709_0005 (the study's outlier test), curves that climb 1:415, and the
    hidden high-speed effect, a road-speed limiter at 86 km/h on the drive-cycle days (the truck falls behind the
    FTP-72 between 200 and 300 s, where the study's model disagreed with its truck). The outlier's extra load is
    its own: the test is localized and left out of the search, so the accessory is the other six tests' 3.46 kW.
    Tolerances: the lag within one grid step (0.25 s); the accessory within 10 % (the fitted map's own error of
    ~1.8 % of fuel, docs/bsfc.md, lands partly on the torque measure); the climb within 30 % (a 0.24 % grade is
    worth ~200 N at the wheels, the size of the road-load and map errors the torque residual also carries); the
    limit within one step of its 1 km/h grid."""
    _, summary = sample_gap
    truth = tomllib.loads((SAMPLE / "truth.toml").read_text())["truth"]
    got = {a["effect"]: a["params"] for a in summary["accepted"]}
    assert {"fuel_meter_lag", "accessory", "grade", "speed_limiter"} <= set(got)
    assert [a["test"] for a in summary["anomalies"]] == [truth["outlier_test"]]
    assert got["speed_limiter"]["limit_kph"] == pytest.approx(truth["speed_limiter_kph"], abs=1.0)
    assert got["fuel_meter_lag"]["time_constant_s"] == pytest.approx(1.649, abs=0.25)
    assert got["accessory"]["power_kw"] == pytest.approx(3.4607, rel=0.10)
    assert got["grade"]["curve_grade"] == pytest.approx(1 / 414.9, rel=0.30)
    before, after = summary["gap_before"]["ftp72"], summary["gap_after"]["ftp72"]
    assert abs(after["fuel_gap_pct"]) < abs(before["fuel_gap_pct"]) / 3
    assert abs(summary["unexplained"]["fuel_gap_pct"]) < 1.0  # the six fitted tests
    assert after["torque_rmse_nm"] < before["torque_rmse_nm"]
    assert set(summary) >= {"accepted", "gap_before", "gap_after", "windows", "unexplained", "anomalies",
                            "road_load_level"}
    for a in summary["accepted"]:
        assert a["win_rate"] >= 0.9 and set(a["interval"])


def test_the_samples_road_load_level_is_the_coastdowns_and_not_taken_in(sample_gap):
    """The sample's truck keeps the model's road-load law on its drive days (the emulator's truth), so the level
    the drive tests' torque asks of the coast-down's road load is that fit's own error: within 1 % (the coast-down
    recovers the sample's still-air force within 0.15 %, docs/coastdown.md, and the level's SE here is about 0.2 %:
    1 % is the fit's error plus four SEs; measured −0.16 ± 0.21 %), its z under the search's 5, so 'after' is the
    accepted effects' alone; the CLI says so and why."""
    from fmtvproc.cli.gap_cmd import _lines

    _, summary = sample_gap
    level = summary["road_load_level"]
    assert abs(level["level_pct"]) < 1.0 and level["samples"] > 10_000, level
    assert level["interval_pct"][0] < level["level_pct"] < level["interval_pct"][1]
    assert not level["applied"] and level["not_applied_why"] == "|z| under 5", level
    said = [line for line in _lines(summary, True) if line.startswith("rolling resistance at the tests'")]
    assert len(said) == 1 and said[0].endswith("not taken in (|z| under 5)"), said


def test_gap_artifacts_and_the_new_model_config(sample_gap, check_artifact):
    out, summary = sample_gap
    files = sorted(out.glob("*.parquet"))
    assert {f.name for f in files} == {"candidates.parquet", "accepted.parquet", "gap_per_test.parquet",
                                       "regions.parquet", "windows.parquet"}
    code, text = check_artifact(*files)
    assert code == 0, text
    model = load_sim_model(summary["model_config"])  # the accepted effects as a model config that loads
    assert {"fuel_meter_lag", "accessory", "grade"} <= set(model.params().effects)
    assert (out / "cumulative_fuel.png").is_file()


def test_the_new_model_config_is_the_original_with_the_accepted_effects(sample_gap):
    """The gap's model config is written as TOML from the analysis model's own (issue 20: it was edited as text
    with regular expressions): parsed, it is the original, every value with its source, renamed, with an
    ``[effects.<name>]`` table per accepted effect at the accepted value (to the 4 digits written); the climb
    goes to a track config beside it, the original track's but for its curves' slope."""
    from fmtvproc.config.registry import resolve

    out, summary = sample_gap
    written = tomllib.loads(Path(summary["model_config"]).read_text(encoding="utf-8"))
    original = tomllib.loads(resolve("models", "fmtv_allison_baseline").read_text(encoding="utf-8"))
    accepted = {a["effect"]: a["params"] for a in summary["accepted"]}
    assert written["name"] == "fmtv_allison_baseline_gap"
    assert {k: v for k, v in written.items() if k not in ("name", "effects")} == \
        {k: v for k, v in original.items() if k not in ("name", "effects")}
    assert {k: v for k, v in written["effects"].items() if k not in accepted} == \
        {k: v for k, v in original.get("effects", {}).items() if k not in accepted}
    assert set(accepted) <= set(written["effects"]) and "accessory" in accepted
    assert written["effects"]["accessory"]["power_kw"] == pytest.approx(accepted["accessory"]["power_kw"], rel=1e-3)
    assert written["effects"]["accessory"]["source"].startswith("fmtvproc gap: accepted in round")
    track = tomllib.loads((out / written["effects"]["grade"]["track"]).read_text(encoding="utf-8"))
    apg = tomllib.loads(resolve("tracks", "apg_oval").read_text(encoding="utf-8"))
    assert track["layout"]["curve_slope_run_per_rise"] == pytest.approx(1.0 / accepted["grade"]["curve_grade"],
                                                                       abs=0.05)
    track["layout"]["curve_slope_run_per_rise"] = apg["layout"]["curve_slope_run_per_rise"]
    assert {**track, "name": "apg_oval"} == apg


def test_gap_refuses_what_it_cannot_use(tmp_path, capsys):
    assert run(["gap", str(tmp_path / "none*.parquet"), "--no-fitted", "--out", str(tmp_path)]) == 2
    assert "no decoded table found" in capsys.readouterr().err


def _acceptance_job(job: tuple) -> tuple:
    """One regression campaign, searched in a process of its own: (effect, seed, the accepted effects)."""
    effect, seed = job
    sm = load_sim_model("fmtv_allison_baseline")
    track = load_track("apg_oval")
    c = hidden_campaign(sm.params(), load_cycle("ftp72"), track, effect, seed)
    r = G.search(sm.params(), c.tests, sm.driver, sm.time_step_s, sm.fuel.density_kg_per_l, track)
    return effect, seed, [Named(a.name, a.shrink_pct) for a in r.accepted]


class Named(NamedTuple):
    """What the regression reads of an accepted effect (an ``Accepted`` holds closures, which do not pickle)."""

    name: str
    shrink_pct: float


@pytest.fixture(scope="module")
def acceptance(show):
    """Every effect hidden in each acceptance seed, and controls with nothing hidden, on 2 processes (the search
    is Python under the GIL outside its solver runs, so 2 threads gained little)."""
    jobs = [(e, s) for e in [None, *EFFECTS] for s in ACCEPTANCE_SEEDS]
    with ProcessPoolExecutor(2) as pool:
        results = list(pool.map(_acceptance_job, jobs))
    names = ["none", *EFFECTS]
    matrix = pd.DataFrame(0, index=names, columns=[*names, "more"])
    for effect, _, acc in results:
        first = acc[0].name if acc else "none"
        matrix.loc[effect or "none", first] += 1
        if len(acc) > 1:
            matrix.loc[effect or "none", "more"] += 1
    shrink = pd.DataFrame([{"hidden": e, "shrink_pct": acc[0].shrink_pct} for e, _, acc in results
                           if e and acc and acc[0].name == e]).groupby("hidden").shrink_pct.agg(["min", "median"])
    show("\ngap confusion matrix (rows hidden, columns named first; 'more': a second effect also named), "
         f"{len(ACCEPTANCE_SEEDS)} seeds each:\n{matrix.to_string()}\n"
         f"own-measure shrink [%] where named right:\n{shrink.round(1).to_string()}")
    return results, matrix


@SLOW
@pytest.mark.slow
@pytest.mark.parametrize("effect", EFFECTS)
def test_hidden_effect_is_named_and_its_measure_shrinks(acceptance, effect):
    """Issue 9: named first in at least 90 % of the campaigns, and its own measure (where it acts, on held-out
    blocks) shrinks by at least 70 % in those."""
    results, _ = acceptance
    mine = [acc for e, _, acc in results if e == effect]
    named = [acc[0] for acc in mine if acc and acc[0].name == effect]
    assert len(named) >= 0.9 * len(mine), f"{effect}: named in {len(named)} of {len(mine)}"
    assert all(a.shrink_pct >= 70.0 for a in named), [round(a.shrink_pct) for a in named]


@SLOW
@pytest.mark.slow
def test_nothing_hidden_nothing_named(acceptance):
    """Issue 9: with nothing hidden, nothing is named in at least 90 % of the campaigns (28 of 30, 9 of 10)."""
    results, _ = acceptance
    clean = [acc for e, _, acc in results if e is None]
    assert sum(1 for acc in clean if not acc) >= math.ceil(0.9 * len(clean)) + (len(clean) >= 30)


def test_the_second_cycle_check_uses_a_cycle_the_search_never_saw():
    """Issue 9's second-cycle check: the search runs on the tests of the most common cycle (three FTP-72 tests of
    a truck with a hidden accessory load) and never on the HWFET test of the same truck; the accepted effect must
    still close that test's fuel gap. The HWFET test's truth is the FTP-72 tests' own (the same seed draws the same
    parameter errors and the same accessory power, asserted). Tolerances: the hidden 4-8 kW (STRENGTHS) is worth
    more than 2 % of HWFET fuel (seed 3: 2.8 %); a right effect removes most of it, and a third of it left is what
    a wrong size or an FTP-72-only artefact would leave; the power within 15 % as on the shipped campaign."""
    sm = load_sim_model("fmtv_allison_baseline")
    p = sm.params()
    track = load_track("apg_oval")
    ftp = hidden_campaign(p, load_cycle("ftp72"), track, "accessory", seed=3)
    hwy = hidden_campaign(p, load_cycle("hwfet"), track, "accessory", seed=3, n_tests=1)
    assert hwy.truth == ftp.truth
    rep = G.analyse(p, [*ftp.tests, *hwy.tests], sm.driver, sm.time_step_s, sm.fuel.density_kg_per_l, track)
    assert rep.primary_cycle == "ftp72"
    assert [a.name for a in rep.search.accepted] == ["accessory"]
    assert rep.search.accepted[0].params["power_kw"] == pytest.approx(ftp.truth["power_kw"], rel=0.15)
    before = rep.before.set_index("cycle").loc["hwfet", "fuel_gap_pct"]
    after = rep.after.set_index("cycle").loc["hwfet", "fuel_gap_pct"]
    assert abs(before) > 2.0  # the hidden load is visible on the unseen cycle
    assert abs(after) < abs(before) / 3, (before, after)


def test_screening_on_two_threads_gives_the_same_round():
    """`fmtvproc gap --workers 2` (the default) screens the candidates side by side: the same candidates table,
    to the bit, as one thread (one round of three model-truth FTP-72 tests with a hidden accessory)."""
    sm = load_sim_model("fmtv_allison_baseline")
    p = sm.params()
    track = load_track("apg_oval")
    c = hidden_campaign(p, load_cycle("ftp72"), track, "accessory", seed=4)
    one_round = G.GapSettings(max_rounds=1)
    runs = [G.search(p, c.tests, sm.driver, sm.time_step_s, sm.fuel.density_kg_per_l, track, one_round, workers=w)
            for w in (1, 2)]
    pd.testing.assert_frame_equal(runs[0].candidates, runs[1].candidates)
    assert [a.name for a in runs[0].accepted] == [a.name for a in runs[1].accepted] == ["accessory"]


def test_where_an_effect_acts_is_not_set_by_one_stepped_sample():
    """The own-measure shrink is taken where the effect acts: its change of the measure at least a tenth of
    its 99th percentile over the measure's samples. An effect that moves the engine speed by 50 rpm everywhere
    acts everywhere, even where its run takes one lock-up a sample earlier (a 1500 rpm step) or where the
    measure does not look (a gear the truck was not in: 5000 rpm). Before, the tenth of the largest change
    left that one sample, and an accessory of 3.1 kW on independent seed 206 was never accepted (its shrink
    read 0 on an empty set)."""
    from fmtvproc.config.cycle import DriveCycle

    n = 600
    t = pd.DataFrame({"time_s": np.arange(n) * 0.1, "vehicle_speed_kph": np.full(n, 12.0),
                      "engine_speed_rpm": np.full(n, 1100.0), "gear_selected": np.full(n, 2.0)})
    m = G.Measured(test="t", cycle=DriveCycle(name="c", time_s=t["time_s"].to_numpy(), speed_kph=np.full(n, 12.0),
                                             path=None), table=t, temp_c=20.0, baro_kpa=98.21, start_lap_m=0.0)
    base = pd.DataFrame({"engine_speed_rpm": np.full(n, 1000.0), "gear_selected": np.full(n, 2.0),
                         "coupling_mode": np.zeros(n), "shifting": np.zeros(n)})
    with_effect = base.copy()
    with_effect["engine_speed_rpm"] += 50.0
    with_effect.loc[300, "engine_speed_rpm"] += 1500.0
    with_effect.loc[400, ["engine_speed_rpm", "gear_selected"]] = [6000.0, 3.0]
    base.loc[400, "gear_selected"] = 3.0  # a gear the truck is not in: not the measure's sample
    act = G._active("engine_speed", [m], [G.Runs(base, None)], [G.Runs(with_effect, None)], 0.84)[0]
    assert act.sum() == n - 1 and not act[400]


@pytest.mark.parametrize("name", G.TRANSFORMED_MEASURES)
def test_a_gap_in_the_log_leaves_a_transformed_measures_slope_exact(name):
    """The shift and fuel-dynamics measures compare moving means: the residual's skips the samples the log lacks,
    and the sensitivity's must skip the same ones. A truck that is the model plus exactly twice an effect of any
    shape gives residual = 2 × sensitivity on every sample the log has, gaps (NaN) or not; before, the
    sensitivity's mean also took the gap's samples, and the ratio near a gap was off."""
    rng = np.random.default_rng(3)
    n = 2000
    without = rng.normal(300.0, 40.0, n)
    change = np.convolve(rng.normal(0.0, 5.0, n), np.ones(20) / 20, mode="same") + 3.0
    meas = without + 2.0 * change
    meas[[100, 101, 102, 750, 1400, 1401]] = np.nan  # frames the log lacks
    meas[900:960] = np.nan
    r = G._residual(name, meas, without)
    s = G._sensitivity(name, meas, without + change, without)
    ok = np.isfinite(r)
    assert ok.sum() > 1800 and np.isfinite(s[ok]).all()
    assert np.allclose(r[ok], 2.0 * s[ok], rtol=0.0, atol=1e-9)


def test_the_second_search_reads_the_screening_the_first_kept(monkeypatch):
    """With a test left out, the search runs again (``analyse``) and meets the first pass's points: a kept
    screening gives the same candidates table, to the bit, as a search of its own, with fewer solver runs (one
    round of three model-truth FTP-72 tests with a hidden accessory, the second search on two of them)."""
    sm = load_sim_model("fmtv_allison_baseline")
    p = sm.params()
    track = load_track("apg_oval")
    c = hidden_campaign(p, load_cycle("ftp72"), track, "accessory", seed=4)
    one_round = G.GapSettings(max_rounds=1)
    runs = {"n": 0}
    solver = G.simulate_columns

    def counted(*args, **kwargs):
        runs["n"] += 1
        return solver(*args, **kwargs)

    monkeypatch.setattr(G, "simulate_columns", counted)
    args = (sm.driver, sm.time_step_s, sm.fuel.density_kg_per_l, track, one_round)
    cache = G.ScreenCache()
    G.search(p, c.tests, *args, cache=cache)
    runs["n"] = 0
    kept = G.search(p, c.tests[1:], *args, cache=cache)
    with_cache = runs["n"]
    runs["n"] = 0
    fresh = G.search(p, c.tests[1:], *args)
    pd.testing.assert_frame_equal(kept.candidates, fresh.candidates, check_exact=True)
    assert with_cache < 0.5 * runs["n"], (with_cache, runs["n"])


def test_the_fuel_cutoff_screened_on_the_kept_runs_is_the_screening_of_new_runs(monkeypatch):
    """The fuel cut-off's grid is screened by fuelling the round's kept kinematic runs again (no new solve): the
    candidates table is, to the bit, the one of a search that solves every point anew (one round of three
    model-truth FTP-72 tests whose truck never cuts fuel), and the refuelled runs are those of the cut-off."""
    sm = load_sim_model("fmtv_allison_baseline")
    p = sm.params()
    track = load_track("apg_oval")
    c = hidden_campaign(p, load_cycle("ftp72"), track, "overrun_fuel_cutoff", seed=4)
    args = (sm.driver, sm.time_step_s, sm.fuel.density_kg_per_l, track, G.GapSettings(max_rounds=1))
    used = {"n": 0}
    refuel = G.refuelled_columns

    def counted(*a):
        got = refuel(*a)
        used["n"] += got is not None
        return got

    monkeypatch.setattr(G, "refuelled_columns", counted)
    kept = G.search(p, c.tests, *args)
    assert used["n"] >= 3 * len(c.tests)
    monkeypatch.setattr(G, "refuelled_columns", lambda *a: None)
    fresh = G.search(p, c.tests, *args)
    pd.testing.assert_frame_equal(kept.candidates, fresh.candidates, check_exact=True)
    assert "overrun_fuel_cutoff" in set(kept.candidates["effect"])


@pytest.mark.parametrize("scale,applied", [(1.0, True), (1.04, True), (0.97, True), (1.10, False)])
def test_the_road_load_level_is_recovered_and_taken_in_within_its_bound(scale, applied):
    """Model-truth campaigns (3 FTP-72 tests each, seeds 40-42) whose truck's rolling resistance (f0, f1) is
    ``scale`` times the model's on top of the campaign's own spread (f0, f1, f2 each × N(1, 0.5 %), which the level
    also takes up: f2 through the torque shape it shares): the level is within 1.2 % of the planted one (measured:
    the planted levels within 0.6 %, the control up to 1.02 % away, the spread's own), taken in where it is within
    ±5 %, and never at 10 %. Its SE (about 0.04 % here) is tiny where the model's form is the truck's, so on
    such campaigns the bound decides."""
    sm = load_sim_model("fmtv_allison_baseline")
    p = sm.params()
    truck = p.with_(road_load_f0_n=p.road_load_f0_n * scale, road_load_f1_n_per_kph=p.road_load_f1_n_per_kph * scale)
    for seed in (40, 41, 42):
        c = hidden_campaign(truck, load_cycle("ftp72"), load_track("apg_oval"), None, seed)
        level = G.road_load_level(G.model_with(p, []), c.tests, sm.driver, sm.time_step_s, sm.fuel.density_kg_per_l,
                                  G.GapSettings())
        assert level["level_pct"] == pytest.approx(100.0 * (scale - 1.0), abs=1.2), (seed, level)
        assert abs(level["z"]) >= 5.0 and level["applied"] is applied, (seed, level)
        assert level["not_applied_why"] == ("" if applied else "beyond ±5 %, another effect's misfit"), level
        corrected = G.with_road_load_level(G.model_with(p, []), level)(c.tests[0])
        k = 1.0 + level["level_pct"] / 100.0 if applied else 1.0
        assert corrected.road_load_f0_n == pytest.approx(G.test_params(p, c.tests[0]).road_load_f0_n * k)


def test_the_summary_gives_the_gap_of_the_totals():
    """The CLI's and JSON's gap per cycle is the report's: mean model over mean measured − 1 (issue 23: the CLI
    printed a mean of the tests' percentages, −8.08 % where the report showed −8.21 %); a test without a dynamic
    run is left out of the dynamic gap on both sides."""
    t = pd.DataFrame({"test": ["a", "b"], "cycle": ["ftp72"] * 2, "fuel_measured_g": [1000.0, 3000.0],
                      "fuel_model_g": [900.0, 3000.0], "fuel_gap_pct": [-10.0, 0.0],
                      "fuel_model_dynamic_g": [950.0, math.nan], "fuel_gap_dynamic_pct": [-5.0, math.nan]})
    s = G.GapReport.summary(t)["ftp72"]
    assert s["fuel_gap_pct"] == pytest.approx(100.0 * (3900.0 / 4000.0 - 1.0))  # -2.5 %, not the tests' -5 %
    assert s["fuel_gap_dynamic_pct"] == pytest.approx(-5.0) and s["tests"] == 2
