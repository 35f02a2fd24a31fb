"""The transmission-variant study (study §7) on the shipped sample campaign's fitted parameters: directions and
sizes against the study, the paired uncertainty band, the readings of the study's tables, the artifacts and the
command's errors; the variant-study config's checks."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fmtvproc import artifacts
from fmtvproc.cli.main import run
from fmtvproc.config import load_shift_schedule, load_variant_study
from fmtvproc.errors import ConfigError

SAMPLE = Path(__file__).resolve().parents[1] / "sample_logs" / "fmtv_m1078_2009"
STUDY = Path(__file__).resolve().parents[1] / "configs" / "variants" / "study_s7.toml"


@pytest.fixture(scope="module")
def params_dir(sample_params):
    """The parameter stages on the sample campaign (tests/conftest.py)."""
    return sample_params[1]


@pytest.fixture(scope="module")
def study_run(params_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("variants")
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = run(["--json", "variants", "--params", str(params_dir), "--out", str(out)])
    assert code == 0
    return out, json.loads(buf.getvalue())


@pytest.fixture(scope="module")
def table(study_run):
    return artifacts.read_table(study_run[0] / "variants.parquet", schema="variants").table


def _row(table, variant, cycle="ftp72"):
    return table[(table.variant == variant) & (table.cycle == cycle)].iloc[0]


def test_directions_as_in_the_study(table):
    """Study §7.2-7.3 (Figures 42, 44, 52): the optimized Allison uses less fuel than the measured schedule
    (study 1.64 %), both AMTs beat the optimized Allison at the base axle ratio (12.2 %, 14.5 %) and gain more at
    the final drive 4.50 (about 22 %). Sizes: ours are smaller for the AMTs (docs/variants.md explains); the
    bounds here are the study's directions with a floor of 1 % so a tie does not pass."""
    assert _row(table, "allison_exp").reduction_pct < -1.0
    for amt in ("zf", "eaton"):
        base, fdr = _row(table, f"{amt}_opt"), _row(table, f"{amt}_fdr")
        assert base.reduction_pct > 1.0, amt
        assert fdr.reduction_pct > base.reduction_pct + 1.0, amt
        assert fdr.mpg_gain_pct > base.mpg_gain_pct, amt  # the same on the distance-fair measure
        assert base.study_reduction_pct == pytest.approx({"zf": 12.16, "eaton": 14.47}[amt], abs=0.01)


def test_uncertainty_band_brackets_the_nominal_and_is_paired(table, study_run):
    """The band (2.5-97.5 % of the draws) contains the nominal reduction. Pairing: every variant runs with the
    same draw, and two variants on one gearbox (the Allison's measured and optimized schedules) share all of it,
    fitted parameters and assumptions: their paired band is less than half as wide as the same draws unpaired
    (draws shuffled between the variants). The AMTs share the road load and the map with the baseline but not
    their gearbox's assumptions, which are drawn per gearbox."""
    draws = artifacts.read_table(study_run[0] / "variants_draws.parquet", schema="variant_draws").table
    width = lambda x: np.percentile(x, 97.5) - np.percentile(x, 2.5)  # noqa: E731
    ref = draws[(draws.variant == "allison_opt") & (draws.cycle == "ftp72")].sort_values("draw").fuel_g.to_numpy()
    for name in ("allison_exp", "zf_opt", "eaton_fdr"):
        r = _row(table, name)
        assert r.reduction_lo_pct <= r.reduction_pct <= r.reduction_hi_pct, name
    mine = draws[(draws.variant == "allison_exp") & (draws.cycle == "ftp72")].sort_values("draw").fuel_g.to_numpy()
    paired = 100 * (ref - mine) / ref
    unpaired = 100 * (np.roll(ref, 7) - mine) / np.roll(ref, 7)
    assert width(paired) < 0.5 * width(unpaired)


@pytest.fixture(scope="module")
def sensitivity(study_run):
    return artifacts.read_table(study_run[0] / "variants_sensitivity.parquet", schema="variant_sensitivity").table


def test_the_sensitivity_table_moves_each_assumption_alone(sensitivity, table):
    """Every assumption of the variant's gearbox and of the baseline's, each alone at its 2.5 and 97.5 % value
    with the rest nominal, and paired: the converter's assumptions move only the Allison runs, so two AMTs' fuel
    ratio (1 - reduction of one over 1 - reduction of the other) stays the nominal one at both ends; an AMT's
    shift and launch are not the Allison's; a gearbox 2σ more efficient burns less fuel than 2σ less (and
    against a baseline of another gearbox, gains more)."""
    from fmtvproc.sim.assumptions import NAMES, concerns
    from fmtvproc.sim.model import load_sim_model

    amt = load_sim_model("fmtv_zf_base_fd").params()
    variants = set(table.variant) - {"allison_opt"}
    assert set(sensitivity.variant) == variants
    boxes = table[table.cycle == "ftp72"].set_index("variant").transmission
    for v in variants:
        mine = sensitivity[sensitivity.variant == v]
        assert set(mine.transmission) == {boxes[v], "allison_3700sp"}, v
        own = set(mine[mine.transmission == boxes[v]].assumption)
        want = set(NAMES) - ({"converter_capacity", "converter_multiplication"} if boxes[v] != "allison_3700sp"
                             else {n for n in NAMES if n.startswith("amt_") and concerns(n, amt)})
        assert own == want, v
    s = sensitivity.set_index(["assumption", "transmission", "variant"])
    for name in ("converter_capacity", "converter_multiplication"):
        for a, b in (("zf_opt", "eaton_opt"), ("zf_fdr", "eaton_fdr")):
            nominal = (1 - _row(table, a).reduction_pct / 100) / (1 - _row(table, b).reduction_pct / 100)
            for side in ("low", "high"):
                ra = s.loc[(name, "allison_3700sp", a), f"reduction_at_{side}_pct"]
                rb = s.loc[(name, "allison_3700sp", b), f"reduction_at_{side}_pct"]
                assert (1 - ra / 100) / (1 - rb / 100) == pytest.approx(nominal, rel=1e-9), (name, a, side)
        # the spread of the baseline's converter, from the sample's converter stage
        assert "standard error" in s.loc[(name, "allison_3700sp", "zf_opt")].source, name
    for v in variants:
        e = s.loc[("gear_efficiency", boxes[v], v)]
        assert e.fuel_at_high_g < e.fuel_at_low_g, v
        if boxes[v] != "allison_3700sp":  # against a baseline that did not move
            assert e.reduction_at_high_pct > e.reduction_at_low_pct, v
    for v, t in sensitivity.groupby("variant"):
        assert t.swing_pct.is_monotonic_decreasing, v


def test_the_band_includes_the_assumptions_and_places_the_studys_figures(table, sensitivity):
    """The band draws the assumptions beside the fitted parameters: it is at least as wide as the widest single
    assumption's 2.5-97.5 % swing less a sampling margin (40 draws: the band's percentiles are the 2nd and 39th
    values, so a normal spread's 95 % width comes out 15-20 % short about half the time); the study's figure
    is placed in or out of it."""
    for v in ("zf_opt", "eaton_opt", "zf_fdr", "eaton_fdr"):
        r = _row(table, v)
        widest = sensitivity[sensitivity.variant == v].swing_pct.max()
        assert r.reduction_hi_pct - r.reduction_lo_pct >= 0.7 * widest, v
        assert r.study_in_band == (r.reduction_lo_pct <= r.study_reduction_pct <= r.reduction_hi_pct)


def test_other_cycles_are_compared_too(table):
    assert set(table.cycle) == {"ftp72", "hwfet", "us06"}
    assert _row(table, "zf_fdr", "hwfet").reduction_pct > 5.0  # the 4.50 final drive pays most at highway speed


def test_readings_of_the_studys_tables(study_run):
    """docs/transmission_ratios.md: the printed rpm of Figures 48/50 follow from the speeds at an overall axle of
    3.766, not 4.50, and those of Figures 39/48 with the implied ZF ratios, not Figure 6's (tolerance 0.1 %, the
    printed rounding is below 0.02 %)."""
    rd = artifacts.read_table(study_run[0] / "variants_readings.parquet", schema="variant_readings").table
    fd = rd[rd.reading == "revised_final_drive"]
    assert set(fd[fd.reproduces_rpm].value) == {"3.766"}
    zf = rd[rd.reading == "zf_ratio_set"]
    assert set(zf[zf.reproduces_rpm].value) == {"zf_astronic_12_implied"}
    assert (rd.printed_rpm_rows > 0).all()


def test_optimizations_converge_in_a_handful(study_run):
    opts = study_run[1]["optimizations"]
    assert set(opts) == {"allison_opt", "zf_opt", "eaton_opt", "zf_fdr", "eaton_fdr"}
    for name, o in opts.items():
        assert o["converged"] and o["iterations"] <= 8, name
        assert o["fuel_g"] < o["fuel_start_g"], name
    sched = artifacts.read_table(study_run[0] / "variants_schedules.parquet", schema="variant_schedules").table
    zf = sched[sched.variant == "zf_opt"]
    assert zf.from_gear.min() == 5  # study §7.1: ZF gears 1-4 skipped at the base axle ratio
    low = zf[zf.direction == "down"]
    assert (low.engine_speed_from_rpm >= 750.0 - 1e-6).all()  # downshifts no lower than 750 rpm


def test_artifacts_follow_the_contract(study_run, check_artifact):
    files = sorted(study_run[0].glob("variants*.parquet"))
    assert len(files) == 7
    code, text = check_artifact(*files)
    assert code == 0, text
    figs = sorted((study_run[0] / "variants").glob("*.png"))
    assert any("cumulative_fuel_ftp72" in f.name for f in figs) and any("road_load_power" in f.name for f in figs)
    assert any(f.name == "tornado_ftp72.png" for f in figs)


def test_optimize_shifts_writes_a_schedule_config_that_loads(params_dir, tmp_path, capsys):
    code = run(["--json", "optimize-shifts", "--model", "fmtv_allison_baseline", "--params", str(params_dir),
                "--out", str(tmp_path)])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["converged"] and summary["fuel_g"] < summary["fuel_start_g"]
    sched = load_shift_schedule(tmp_path / "fmtv_allison_baseline_ftp72_optimized.toml")
    assert sched.up_kph[(2, 3)] == pytest.approx(summary["schedule"][0]["speed_kph"], abs=1e-4)


def test_optimizer_files_name_the_axle_that_replaced_the_models():
    """`optimize-shifts --model fmtv_zf_base_fd --axle 4.5` (the README's) used to write `…_base_fd_…` files for
    a 4.5 axle: the axle is in the name when --axle is given, and only then."""
    from fmtvproc.stages.optimize import output_stem

    assert output_stem("fmtv_zf_base_fd", "ftp72", None) == "fmtv_zf_base_fd_ftp72"
    assert output_stem("fmtv_zf_base_fd", "ftp72", 4.5) == "fmtv_zf_base_fd_axle_4p5_ftp72"
    assert output_stem("m", "hwfet", 7.8) != output_stem("m", "hwfet", 4.5)


def test_missing_parameter_stage_is_a_clear_error(tmp_path, capsys):
    code = run(["variants", "--params", str(tmp_path), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    assert "roadload.parquet" in err and "run fmtvproc coastdown first" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def _study_with(tmp_path, old, new):
    text = STUDY.read_text().replace(old, new, 1)
    assert text != STUDY.read_text()
    path = tmp_path / "study.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("old,new,match", [
    ('baseline = "allison_opt"', 'baseline = "allison_best"', "names no variant 'allison_best'"),
    ('schedule = "measured"\nstudy_fuel_g', 'schedule = "measured"\nstart = "model"\nstudy_fuel_g',
     "only an optimized schedule has a start"),
    ('start_from = "allison_exp"', 'start_from = "allison_x"', "start_from names no variant"),
    ('transmissions = ["zf_astronic_12_implied", "zf_astronic_12_fig6"]',
     'transmissions = ["zf_astronic_12_implied"]\naxle_ratio_overall = { value = [4.5, 3.766], source = "x" }',
     "either the axle ratio or the transmission"),
])
def test_variant_study_config_errors_name_the_key(tmp_path, old, new, match):
    with pytest.raises(ConfigError, match=match) as exc:
        load_variant_study(_study_with(tmp_path, old, new))
    assert str(tmp_path / "study.toml") in exc.value.message()


def test_shipped_study_loads():
    s = load_variant_study("study_s7")
    assert s.baseline == "allison_opt" and [v.name for v in s.variants][:2] == ["allison_exp", "allison_opt"]
    assert pd.Series([v.study_fuel_g for v in s.variants]).notna().all()


SMALL_STUDY = """name = "small"
description = "two variants without optimization: the correlation's plumbing"
baseline = "allison_exp"
optimize_cycle = "ftp72"
cycles = ["ftp72"]

[[variant]]
name = "allison_exp"
label = "Allison, measured schedule"
model = "fmtv_allison_baseline"
schedule = "measured"

[[variant]]
name = "zf_model"
label = "ZF 12, its config's schedule"
model = "fmtv_zf_base_fd"
schedule = "model"

[uncertainty]
draws = { value = 3, assumed = "a few: the band is not what is tested" }
seed = { value = 1, assumed = "fixed" }
"""


def _small_variants(tmp_path, params_dir, gap_dir, *extra):
    import contextlib
    import io

    study = tmp_path / "small.toml"
    study.write_text(SMALL_STUDY)
    out = tmp_path / f"out{len(list(tmp_path.glob('out*')))}"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = run(["--json", "variants", "--study", str(study), "--params", str(params_dir), "--gap", str(gap_dir),
                    "--out", str(out), *extra])
    assert code == 0
    art = artifacts.read_table(out / "variants.parquet", schema="variants")
    return art, json.loads(buf.getvalue())


def test_the_variants_run_on_the_model_the_gap_correlated(params_dir, tmp_path):
    """A gap result with a 5 kW accessory, a 70 km/h limiter and a 9 km/h lock-up (written by hand, the gap
    stage's format): every variant carries the truck's own effects. The baseline burns the accessory's energy
    (5 kW over the 1372 s of FTP-72: 1.91 kWh) at a diesel's marginal 150-300 g/kWh (the Willans slope of a
    medium diesel is near 200; overrun, where the accessory is driven for free, and idle widen the range): 286-572
    g more; the limiter takes the FTP-72's 91 km/h peak off, so the distance falls by more than 1 %; the meter lag
    (not the truck's) is not carried. --no-correlated and a missing gap result both give the fitted model."""
    gap = tmp_path / "gap"
    accepted = [{"effect": "fuel_meter_lag", "params": {"time_constant_s": 30.0}},
                {"effect": "accessory", "params": {"power_kw": 5.0}},
                {"effect": "speed_limiter", "params": {"limit_kph": 70.0}},
                {"effect": "tc_lockup", "params": {"lockup_kph": 9.0}}]
    artifacts.write_table(pd.DataFrame({"effect": [a["effect"] for a in accepted]}), gap / "accepted.parquet",
                          schema="gap_accepted/1", config={"fitted": True}, meta={"accepted": accepted})
    corr, summary = _small_variants(tmp_path, params_dir, gap)
    plain, _ = _small_variants(tmp_path, params_dir, gap, "--no-correlated")
    missing, _ = _small_variants(tmp_path, params_dir, tmp_path / "no_gap")
    assert [e["effect"] for e in summary["correlated"]] == ["accessory", "speed_limiter", "tc_lockup"]
    assert "correlated by the gap stage: accessory power_kw=5" in corr.meta["model"]
    assert "not correlated" in plain.meta["model"] and corr.config["correlated"] == summary["correlated"]
    c, u = corr.table.set_index("variant"), plain.table.set_index("variant")
    assert missing.table.fuel_g.tolist() == plain.table.fuel_g.tolist()
    for v in ("allison_exp", "zf_model"):
        assert c.distance_km[v] < 0.99 * u.distance_km[v], v
    # on the same distance: the limiter alone would save fuel, so the accessory's share is bounded from the run
    # without it (the same gap result less the accessory)
    no_acc = [a for a in accepted if a["effect"] != "accessory"]
    artifacts.write_table(pd.DataFrame({"effect": [a["effect"] for a in no_acc]}), gap / "accepted.parquet",
                          schema="gap_accepted/1", config={"fitted": True}, meta={"accepted": no_acc})
    limited, _ = _small_variants(tmp_path, params_dir, gap)
    lim = limited.table.set_index("variant")
    for v in ("allison_exp", "zf_model"):
        assert 240.0 <= c.fuel_g[v] - lim.fuel_g[v] <= 420.0, (v, c.fuel_g[v] - lim.fuel_g[v])
        assert lim.distance_km[v] == pytest.approx(c.distance_km[v], rel=2e-3), v
