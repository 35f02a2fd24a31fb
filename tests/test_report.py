"""fmtvproc report: the study's figures beside the campaign's, every figure embedded, provenance, determinism.

Expected campaign numbers are read back from the artifacts the test wrote (or the pipeline wrote, for the sample
campaign) and formatted with the report's own fixed formatting, never typed in; expected study numbers are parsed
from the study text (tests/study_text.py), so a typo in configs/report/study_tables.toml fails here. As-printed
values compare exactly; values the report computes from printed ones (Figure 52's reductions) compare within the
rounding of the printed column.
"""

from __future__ import annotations

import base64
import html
import json
import re
import shutil
import subprocess
import tomllib
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pandas as pd
import pytest

from fmtvproc import artifacts
from fmtvproc import report as R
from fmtvproc import report_render as RR
from fmtvproc.cli.main import run
from fmtvproc.config import configs_root
from fmtvproc.config.report import load_study_tables
from fmtvproc.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]
CAMPAIGN = "camp_report"
DATA_URI = "data:image/png;base64,"


# ---------------------------------------------------------------------------------------------------------------
# a small synthetic build: every table the report reads, with distinctive numbers and an extra constant column
# ---------------------------------------------------------------------------------------------------------------
def _png(path: Path, seed: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    img = np.random.default_rng(seed).random((12, 16, 3))
    mpimg.imsave(path, img)


def _write(df: pd.DataFrame, path: Path, schema: str, **kw) -> None:
    artifacts.write_table(df.assign(campaign=CAMPAIGN), path, schema=schema, **kw)


def _synthetic_build(root: Path) -> tuple[Path, Path]:
    """(build folder, manifest) of a two-day campaign with coast-down, economy, bsfc, shifts, gap and variants."""
    raw = root / "raw" / CAMPAIGN
    raw.mkdir(parents=True)
    (raw / "021709_0003.log").write_text("(0.000000) can0 18FEF100#FFFFFFFFFFFFFFFF\n")
    (raw / "manifest.toml").write_text(
        '[campaign]\nname = "camp_report"\nvehicle = "fmtv_m1078_a1r"\ndbc = "fmtv_j1939"\ntrack = "apg_oval"\n\n'
        '[[test]]\nid = "021709_0003"\nkind = "drive_cycle"\ncycle = "ftp72"\ndate = 2009-02-17\n'
        'can_log = "021709_0003.log"\nweather = "weather_20090217.csv"\n')  # the weather file is missing
    build = root / "build" / CAMPAIGN
    src = artifacts.source_entries([raw / "021709_0003.log", raw / "manifest.toml"])
    dec = pd.DataFrame({"time_s": np.arange(5) * 0.1, "vehicle_speed_kph": np.linspace(0, 4, 5)})
    _write(dec.assign(test="021709_0003"), build / "decoded" / "021709_0003.parquet", "decoded/1", sources=src,
           config={"test": "021709_0003", "kind": "drive_cycle", "vehicle": "fmtv_m1078_a1r", "dbc": "fmtv_j1939",
                   "track": "apg_oval"},
           meta={"start_utc": "2009-02-17T17:13:20.000000Z", "period_s": 0.1, "clock_offset_s": -0.25,
                 "weather_means": {"ambient_temp_c": 10.5, "baro_kpa": 94.2}})
    dsrc = artifacts.source_entries([build / "decoded" / "021709_0003.parquet"])
    cfg = {"vehicle": "fmtv_m1078_a1r", "track": "apg_oval", "settings": "j2263", "use": "campaign"}
    params = build / "params"
    _write(pd.DataFrame({
        "scope": ["2009-02-17", "2009-02-18", "campaign"], "selected": [False, False, True],
        "status": ["fitted"] * 3, "reason": [""] * 3,
        "f0_n": [741.234, 738.5, 739.876], "f1_n_per_kph": [17.4321, 17.2, 17.3456],
        "f2_n_per_kph2": [0.28765, 0.29, 0.28912], "f0_se_n": [1.1, 1.2, 0.8], "f1_se_n_per_kph": [0.05] * 3,
        "f2_se_n_per_kph2": [0.0006] * 3, "mech_a_n": [741.2, 738.5, 739.9], "mech_b_n_per_kph": [17.4] * 3,
        "mech_c_n_per_kph2": [0.04] * 3, "a0": [0.92] * 3, "residual_sd_n": [6.5] * 3, "precision_pct": [0.3] * 3,
        "ambient_temp_c": [10.8, 16.2, np.nan], "baro_kpa": [94.2, 93.4, np.nan], "k_m": [0.93, 0.97, np.nan],
        "k_a": [1.01, 1.04, np.nan], "effective_mass_kg": [9098.86] * 3, "runs_accepted": [9, 10, 19],
        "runs_rejected": [1, 0, 1]}), params / "roadload.parquet", "roadload/1", sources=dsrc, config=cfg)
    _write(pd.DataFrame({
        "file": ["a_run01.parquet", "a_run02.parquet", "b_run01.parquet"], "day": ["2009-02-17"] * 2 + ["2009-02-18"],
        "status": ["fitted"] * 3, "duration_s": [80.5, 84.5, 90.0], "points_analysed": [800, 820, 700],
        "mech_a_n": [735.0, 737.0, 736.0], "mech_b_n_per_kph": [17.1, 17.2, 17.3],
        "mech_c_n_per_kph2": [0.05, 0.06, 0.04], "a0": [0.85, 0.86, 0.9], "a1": [np.nan] * 3, "a2": [1e-4] * 3,
        "a3": [np.nan] * 3, "a4": [1e-7] * 3, "yaw_abs_max_deg": [15.0, 19.0, 12.0]}),
        params / "roadload_runs.parquet", "roadload_runs/1", sources=dsrc, config=cfg)
    _write(pd.DataFrame({
        "day": ["2009-02-17"], "rel_wind_factor": [1.046], "rel_wind_factor_se": [0.003], "angle_factor": [0.82],
        "angle_factor_se": [0.04], "angle_offset_deg": [-0.2], "angle_offset_se_deg": [0.4],
        "wind_speed_mps": [1.4], "wind_from_deg": [310.0], "station_wind_speed_mps": [1.3],
        "station_wind_from_deg": [309.0], "points": [8000]}), params / "anemometer.parquet", "anemometer/1",
        sources=dsrc, config=cfg)
    _write(pd.DataFrame({
        "test": ["a", "a", "b"], "run": [1, 2, 1], "day": ["2009-02-17", "2009-02-17", "2009-02-18"],
        "window_hi_kph": [90.0] * 3, "window_lo_kph": [20.0] * 3, "experimental_s": [70.25, 74.75, 81.5],
        "analytical_s": [70.3, 74.7, 81.4], "delta_s": [0.05, -0.05, -0.1], "delta_pct": [0.07, -0.07, -0.12],
        "analytical_std_s": [77.0, 77.0, 77.0], "delta_std_s": [6.75, 2.25, -4.5],
        "delta_std_pct": [8.766, 2.922, -5.844]}), params / "coastdown_check.parquet", "coastdown_check/1",
        sources=dsrc, config=cfg)
    _write(pd.DataFrame({
        "test": ["021709_0003", "021709_0005", "021909_0001"], "duration_s": [1369.0] * 3,
        "distance_km": [11.9, 11.88, 11.91], "fuel_meter_g": [3767.8, 4160.5, 3729.2],
        "fuel_ecu_g": [3769.6, 4162.0, 3730.9], "fuel_g": [3767.8, 4160.5, 3729.2], "source": ["meter"] * 3,
        "fuel_economy_mpg": [6.3034, 5.7014, 6.3702]}), params / "fuel_economy.parquet", "fuel_economy/1",
        sources=dsrc, config={"fuel": "df2"},
        meta={"all": {"n": 3, "mean_mpg": 6.125, "std_mpg": 0.3683, "cov_pct": 6.013, "min_mpg": 5.7014,
                      "max_mpg": 6.3702},
              "grubbs": {"alpha": 0.05, "critical": 1.15, "outlier": True, "statistic": 1.153, "test": "021709_0005"},
              "without_most_extreme": {"n": 2, "mean_mpg": 6.3368, "std_mpg": 0.0473, "cov_pct": 0.746,
                                       "test": "021709_0005"}})
    terms = ["const", "N", "N^2", "T", "T^2", "N*T", "N*T^2", "N^2*T", "N^2*T^2"]
    steps = [{"step": "combined", "rows": 95837, "kept_pct": 100.0},
             {"step": "|d(%TQ)/dt| <= 4.9 %/s", "rows": 53088, "kept_pct": 55.39},
             {"step": "% torque >= 10", "rows": 39186, "kept_pct": 40.89},
             {"step": "speed < 90 km/h", "rows": 39100, "kept_pct": 40.8}]
    bcfg = {"derivative_decimals": 3, "max_speed_kph": 90.0, "min_torque_pct": 10.0,
            "torque_rate_max_pct_per_s": 4.9}
    _write(pd.DataFrame({"term": terms, "coef": np.linspace(-1.0, 1.0, 9), "std_err": [0.01] * 9,
                         "t": np.linspace(-5, 5, 9), "p": [1e-5] * 9}), params / "bsfc_fit.parquet", "bsfc_fit/1",
           sources=dsrc, config=bcfg,
           meta={"steps": steps, "n_obs": 39100, "r_squared": 0.987654, "r_squared_adj": 0.98765, "s_kgph": 0.23456,
                 "meter_lag": {"time_constant_s": 1.65}, "warnings": ["a warning of the fit"]})
    _write(pd.DataFrame({"engine_speed_rpm": [1000.0, 1300.0, 1600.0], "engine_torque_nm": [500.0, 1100.0, 800.0],
                         "fuel_kgph": [20.0, 30.0, 35.0], "bsfc_gpkwh": [230.0, 204.5, 260.0],
                         "cell": ["fitted", "fitted", "extrapolated"]}), params / "bsfc_map.parquet", "bsfc_map/1",
           sources=dsrc, config=bcfg)
    _write(pd.DataFrame({
        "direction": ["up", "up", "down", "down"], "from_gear": [2, 3, 3, 4], "to_gear": [3, 4, 2, 3],
        "speed_kph": [11.5678, 21.7123, 8.9258, 16.7291], "median_kph": [11.6, 21.7, 9.0, 16.75],
        "std_kph": [0.17, 0.14, 0.23, 0.18], "count": [126, 126, 126, 126]}), params / "shift_schedule.parquet",
        "shift_schedule/1", sources=dsrc, config={"tests": ["021709_0003"], "transmission": "allison_3700sp"},
        meta={"latency_s": 0.2016, "skipped": ["up 1-2", "down 2-1"], "order_problems": []})
    gcfg = {"model": "fmtv_allison_baseline", "fitted": True, "primary_cycle": "ftp72"}
    per = pd.DataFrame({"test": ["t1", "t2"] * 2, "cycle": ["ftp72"] * 4, "model": ["before"] * 2 + ["after"] * 2,
                        "fuel_measured_g": [3800.0, 3810.0] * 2, "fuel_model_g": [3500.0, 3510.0, 3790.0, 3800.0],
                        "fuel_gap_pct": [-7.89, -7.87, -0.26, -0.26],
                        "fuel_model_dynamic_g": [3490.0, 3500.0, 3780.0, 3790.0],
                        "fuel_gap_dynamic_pct": [-8.16, -8.14, -0.53, -0.52],
                        "torque_rmse_nm": [40.0, 41.0, 27.0, 28.0]})
    _write(per, build / "gap" / "gap_per_test.parquet", "gap_per_test/1", sources=dsrc, config=gcfg)
    _write(pd.DataFrame({"effect": ["accessory"], "measure": ["torque"], "round": [1], "win_rate": [1.0],
                         "shrink_pct": [67.8], "params": ["power_kw=4.374"], "interval": ["power_kw=[4.1, 4.6]"]}),
           build / "gap" / "accepted.parquet", "gap_accepted/1", sources=dsrc, config=gcfg)
    _write(pd.DataFrame({"cycle": ["ftp72"], "start_s": [200.0], "end_s": [310.0], "fuel_gap_g": [95.5],
                         "significant": [True]}), build / "gap" / "windows.parquet", "gap_windows/1", sources=dsrc,
           config=gcfg)
    names = ["allison_opt", "zf_opt", "eaton_fdr"]
    _write(pd.DataFrame({
        "cycle": ["ftp72"] * 3, "variant": names, "label": ["Allison", "ZF", "Eaton FDR"],
        "transmission": ["allison_3700sp", "zf_astronic_12_implied", "eaton_ultrashift_plus_10"],
        "axle_ratio_overall": [7.8, 7.8, 4.5], "fuel_g": [3293.1, 3134.7, 2955.2], "delta_g": [0.0, 158.4, 337.9],
        "reduction_pct": [0.0, 4.8099, 10.2612], "reduction_lo_pct": [0.0, 3.56, 8.74],
        "reduction_hi_pct": [0.0, 6.21, 11.51], "fuel_economy_mpg": [7.2066, 7.4928, 7.9330],
        "mpg_gain_pct": [0.0, 3.97, 10.08], "distance_vs_baseline_pct": [0.0, -1.0, -1.2],
        "power_limited_s": [15.7, 54.3, 67.4], "rms_error_kph": [0.8, 1.26, 1.3]}), build / "sim" / "variants.parquet",
        "variants/1", sources=dsrc, config={"study": "study_s7", "baseline": "allison_opt"})
    _write(pd.DataFrame({"variant": ["zf_opt", "zf_opt"], "event": ["u5-6", "d6-5"], "direction": ["up", "down"],
                         "from_gear": [5, 6], "to_gear": [6, 5], "speed_kph": [10.6875, 5.8608],
                         "engine_speed_from_rpm": [1772.7, 750.0]}), build / "sim" / "variants_schedules.parquet",
           "variant_schedules/1", sources=dsrc, config={"study": "study_s7"})
    _write(pd.DataFrame({"assumption": ["converter_capacity", "amt_shift_s"],
                         "transmission": ["allison_3700sp", "zf_astronic_12_implied"],
                         "label": ["converter K, allison_3700sp", "AMT shift, zf_astronic_12_implied"],
                         "unit": ["", "s"], "variant": ["zf_opt", "zf_opt"], "cycle": ["ftp72", "ftp72"],
                         "sd": [0.08, 0.1], "source": ["stated", "stated"],
                         "reduction_nominal_pct": [4.81, 4.81], "fuel_at_low_g": [3134.7, 3150.2],
                         "fuel_at_high_g": [3134.7, 3141.0], "reduction_at_low_pct": [5.11, 4.16],
                         "reduction_at_high_pct": [4.61, 3.82], "mpg_gain_at_low_pct": [4.2, 3.1],
                         "mpg_gain_at_high_pct": [3.7, 3.3], "swing_pct": [0.5, 0.34],
                         "sigmas_to_study": [-57.5, -83.0]}), build / "sim" / "variants_sensitivity.parquet",
           "variant_sensitivity/1", sources=dsrc, config={"study": "study_s7"})
    _png(params / "bsfc_map.png", 1)
    _png(params / "figures" / "shift_schedule.png", 2)
    _png(build / "sim" / "variants" / "cumulative_fuel_ftp72.png", 3)
    return build, raw / "manifest.toml"


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    build, manifest = _synthetic_build(root)
    assert run(["report", str(build), "--manifest", str(manifest)]) == 0
    return build, manifest


def _page(build: Path) -> str:
    return (build / "report" / "index.html").read_text(encoding="utf-8")


def _row(page: str, quantity: str) -> list[str]:
    """The cells of the first HTML table row whose first cell is ``quantity``."""
    m = re.search(r"<tr><td>" + re.escape(quantity) + r"</td>(.*?)</tr>", page)
    assert m, f"no row {quantity!r}"
    return [re.sub(r"<[^>]+>", "", c) for c in re.findall(r"<td[^>]*>(.*?)</td>", m.group(1))]


def _source(page: str, quantity: str) -> str:
    """The study source of a comparison row: its footnote mark resolved in the "Sources:" note under its table."""
    mark = _row(page, quantity)[4]
    assert re.fullmatch(r"\[\d+\]", mark), mark
    at = re.search(r"<tr><td>" + re.escape(quantity) + r"</td>", page).end()
    note = re.search(r'<p class="tnote">(.*?)</p>', page[at:], re.S).group(1)
    found = re.search(re.escape(mark) + r" (.*?)(?:; \[\d+\] |\.$)", note)
    assert found, (mark, note)
    return found.group(1)


def _unescape(text: str) -> str:
    return html.unescape(text)


# ---------------------------------------------------------------------------------------------------------------
# the config of the study's figures
# ---------------------------------------------------------------------------------------------------------------
def _own_keys(path: Path) -> set[str]:
    """Dotted keys of the sourced values the report config itself carries (not the reused configs')."""
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    out = set()

    def walk(node, prefix):
        for k, v in node.items():
            if isinstance(v, dict) and "value" in v:
                out.add(f"{prefix}{k}")
            elif isinstance(v, dict) and k != "reuse":
                walk(v, f"{prefix}{k}.")

    walk(data, "")
    return out


def test_study_tables_match_the_study_text(study):
    """Every figure of configs/report/study_tables.toml against the study text, as printed (exact)."""
    st = load_study_tables()
    cd, fe, bs = study.coastdown_text(), study.fuel_economy_text(), study.bsfc_filter_text()
    spread, reg, corr, amt = study.fuel_figures(), study.bsfc_regression(), study.correlation_text(), study.amt_text()
    shifts = study.shift_text()
    expected = {
        "road_load.effective_mass_kg": study.effective_mass_text()["effective_mass_kg"],
        "road_load.min_runs_per_day": cd["min_runs_per_day"],
        "coastdown.window_hi_kph": cd["window_hi_kph"], "coastdown.window_lo_kph": cd["window_lo_kph"],
        **{f"fuel_economy.{k}": spread[k] for k in ("mean_mpg", "min_mpg", "max_mpg", "std_mpg", "cov_pct")},
        **{f"fuel_economy.{k}": v for k, v in fe.items()},
        **{f"bsfc.{k}": v for k, v in bs.items()},
        "bsfc.r_squared_adj_pct": reg["rsq_adj_pct"], "bsfc.s_kgph": reg["S"],
        "shifts.source_test": shifts["source_test"], "shifts.skipped": tuple(shifts["skipped"]),
        "correlation.experimental_fuel_g": spread["exp_g"], "correlation.model_mpg": spread["model_mpg"],
        "correlation.end_of_cycle_difference_g": corr["end_of_cycle_difference_g"],
        "correlation.unresolved_window_s": corr["unresolved_window_s"],
        "amt.average_reduction_base_axle_pct": amt["average_reduction_base_axle_pct"],
        "amt.average_reduction_revised_fd_pct": amt["average_reduction_revised_fd_pct"],
        **{f"amt.mpg_gain_mpg.{k}": v for k, v in amt["mpg_gain_mpg"].items()},
    }
    assert reg["rsq_pct"] == bs["r_squared_pct"] and len(reg["coefficients"]) == bs["terms"]  # §4.4 = Appendix 1
    own = _own_keys(st.path)
    checked = own - {"correlation.accepted_effects"}  # a statement, checked below
    assert set(expected) == checked, f"unchecked: {checked - set(expected)}, unknown: {set(expected) - checked}"
    for key, value in expected.items():
        assert st.values[key].value == value, key
        assert st.values[key].source.startswith("study "), key
    assert corr["resolved"] is False and "not resolved" in st.values["correlation.accepted_effects"].value
    for day, fig in zip(st.coastdown_days, (24, 25), strict=True):
        rows = study.coastdown_times(fig)
        assert day.runs == tuple(r[0] for r in rows)
        assert day.experimental_s == tuple(r[1] for r in rows) and day.analytical_s == tuple(r[2] for r in rows)
        assert day.analytical_average_s == study.coastdown_average(fig)[1]
        assert f"Figure {fig}" in day.source
    assert [d.date for d in st.coastdown_days] == ["2009-02-17", "2009-02-18"]  # the captions' 02-17-09, 02-18-09


def test_reused_study_values_match_the_study_text(study):
    """What the report takes from other configs (vehicle, variant study) and computes from them (Figure 52's
    reductions, to the printed 0.01 %; the §6.4 gap from its two printed masses)."""
    st = load_study_tables()
    rl = study.road_load_61()
    assert [st.values[f"road_load.{k}"].value for k in ("f0_n", "f1_n_per_kph", "f2_n_per_kph2")] == \
        [rl["A"], rl["B"], rl["C"]]
    fig52 = study.figure52_rows()
    names = {"allison_opt": "Allison_opt", "zf_opt": "ZF_opt", "eaton_opt": "Eaton_opt", "zf_fdr": "ZF_FDR study",
             "eaton_fdr": "Eaton_FDR study"}
    base = st.values["variants.allison_opt.fuel_g"].value
    for v, printed in names.items():
        fuel, _, pct = fig52[printed]
        assert st.values[f"variants.{v}.fuel_g"].value == fuel
        if pct is not None:
            assert 100.0 * (base - fuel) / base == pytest.approx(pct, abs=0.005)
    assert st.values["variants.allison_exp.fuel_g"].value == study.fuel_figures()["model_g"]
    # §6.4's 114 g is the difference of its two printed masses, rounded to the gram
    assert round(study.fuel_figures()["model_g"] - study.fuel_figures()["exp_g"]) == \
        st.values["correlation.end_of_cycle_difference_g"].value


def test_study_tables_config_errors_name_file_and_key(tmp_path):
    text = (configs_root() / "report" / "study_tables.toml").read_text(encoding="utf-8")
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('mean_mpg = { value = 6.29, source = "study §4.4', 'mean_mpg = 6.29\nx = { source = "'),
                   encoding="utf-8")
    with pytest.raises(ConfigError) as err:
        load_study_tables(bad)
    assert str(bad) in err.value.message() and "fuel_economy.mean_mpg" in err.value.message()
    assert "has no source" in err.value.message()
    bad.write_text(text.replace("[bsfc]\n", "[bsfc]\nrows_typo = { value = 1, source = \"x\" }\n"), encoding="utf-8")
    with pytest.raises(ConfigError, match=r"key 'bsfc.rows_typo': unknown key"):
        load_study_tables(bad)
    bad.write_text(text.replace("zf_opt = \"zf_base_fd\"", "zf_nope = \"zf_base_fd\""), encoding="utf-8")
    with pytest.raises(ConfigError, match=r"reuse.optimized_schedules.zf_nope': names no variant"):
        load_study_tables(bad)


# ---------------------------------------------------------------------------------------------------------------
# the report on the synthetic build
# ---------------------------------------------------------------------------------------------------------------
def test_tables_carry_the_campaigns_numbers(synthetic):
    build, _ = synthetic
    page = _unescape(_page(build))
    st = load_study_tables()
    rl = artifacts.read_table(build / "params" / "roadload.parquet").table
    sel = rl[rl.selected].iloc[0]
    cells = _row(page, "f0 still air, standard conditions, campaign (selected)")
    assert cells[:3] == ["N", R.fmt(sel.f0_n, 1), "819.135"]  # the study's value as printed (§6.1)
    assert "study §6.1" in _source(page, "f0 still air, standard conditions, campaign (selected)")
    assert _row(page, "f1, 2009-02-17")[1] == R.fmt(rl.f1_n_per_kph.iloc[0], 3)
    fe = artifacts.read_table(build / "params" / "fuel_economy.parquet")
    cells = _row(page, "fuel economy, mean")
    assert cells[1:3] == [R.fmt(fe.meta["all"]["mean_mpg"], 2), "6.29"]
    assert cells[3] == R._difference(fe.meta["all"]["mean_mpg"], 6.29, 2, "mi/gal")
    assert _row(page, "outlier (Grubbs, two-sided)")[1:4] == ["021709_0005", "021709_0005", "same"]
    fit = artifacts.read_table(build / "params" / "bsfc_fit.parquet")
    for i, (step, study_rows) in enumerate(zip(fit.meta["steps"], ("127,353", "71,331", "51,950", "47,774"),
                                               strict=True)):
        cells = _row(page, f"rows after step {i + 1}: {step['step']}")
        assert cells[1:3] == [R.fmt(step["rows"]), study_rows]
    assert _row(page, "R²")[1:3] == [R.fmt(100 * fit.meta["r_squared"], 2), "92.30"]
    sched = artifacts.read_table(build / "params" / "shift_schedule.parquet").table
    up34 = sched[(sched.direction == "up") & (sched.from_gear == 3)].speed_kph.iloc[0]
    cells = _row(page, "up 3-4")
    assert cells[1:3] == [R.fmt(up34, 2), "22.46"] and "printed 28.23" in cells[5]  # §4.4, 3-4/4-5 transposed
    check = artifacts.read_table(build / "params" / "coastdown_check.parquet").table
    day = check[check.day == "2009-02-17"]
    study_exp = np.mean(st.coastdown_days[0].experimental_s)
    assert _row(page, "2009-02-17: experimental time, mean")[1:3] == [R.fmt(day.experimental_s.mean(), 2),
                                                                      R.fmt(study_exp, 2)]
    var = artifacts.read_table(build / "sim" / "variants.parquet").table
    zf = var[var.variant == "zf_opt"].iloc[0]
    cells = _row(page, "zf_opt: fuel-mass reduction against allison_opt")
    assert cells[1:3] == [R.fmt(zf.reduction_pct, 2), "12.16"]  # Figure 52: (3857.14 − 3388.22) / 3857.14
    assert _row(page, "zf_opt: fuel")[2] == "3,388.22" == R.fmt_study(st.values["variants.zf_opt.fuel_g"], 1)
    gap = artifacts.read_table(build / "gap" / "gap_per_test.parquet").table
    before = gap[gap.model == "before"]
    cells = _row(page, "model fuel over the cycle (dynamic), before")
    assert cells[1:3] == [R.fmt(before.fuel_model_dynamic_g.mean(), 1), "3,921.26"]
    assert _row(page, "effects accepted")[1].startswith("accessory (power_kw=4.374)")
    assert _row(page, "significant disagreement windows")[1:3] == ["200-310 s, 95.5 g", "200-300"]
    # the assumptions one at a time, widest first as the stage sorted them
    assert "What each assumption alone moves (ftp72, its 2.5 and 97.5 % values)" in page
    assert re.search(r"<td>zf_opt</td><td>converter K, allison_3700sp</td><td[^>]*>0.08</td><td[^>]*>4.81</td>"
                     r"<td[^>]*>5.11</td>", page)
    assert re.search(r"<td>zf_opt</td><td>AMT shift, zf_astronic_12_implied</td><td[^>]*>0.1 s</td>", page)


def test_study_values_have_sources_and_missing_sections_are_named(synthetic):
    build, _ = synthetic
    page = _unescape(_page(build))
    for source in ("study Figure 24", "study §4.4 BSFC step 1", "study Appendix 1", "study §6.4",
                   "study Figure 44/52, ZF_opt", "study §7.1 Figure 39"):
        assert source in page, source
    assert f"not run (no build/{CAMPAIGN}/sim/<model>_<cycle>.parquet; run fmtvproc simulate)" in \
        re.sub(r"</?code>", "", page)
    md = (build / "report" / "summary.md").read_text(encoding="utf-8")
    # outside a code span '<model>' would be an HTML tag to a Markdown renderer (and vanish): it is escaped
    assert f"> not run (no build/{CAMPAIGN}/sim/&lt;model&gt;_&lt;cycle&gt;.parquet; run `fmtvproc simulate`)" in md
    assert "| f0 still air, standard conditions, campaign (selected) | N | 739.9 | 819.135 |" in md


def test_every_figure_is_embedded_and_nothing_external(synthetic):
    build, _ = synthetic
    page = _page(build)
    pngs = sorted(p.relative_to(build).as_posix() for p in build.rglob("*.png"))
    assert page.count(DATA_URI) == len(pngs) == 3
    for rel in pngs:  # embedded as the file is, captioned with what it shows and its path
        data = base64.b64encode((build / rel).read_bytes()).decode()
        assert re.search(f'src="{re.escape(DATA_URI + data)}"><figcaption>[^<]*<code>{re.escape(rel)}</code>'
                         "</figcaption>", page), rel
    assert not re.search(r'(src|href)="(?!data:image/png;base64,|#)', page)
    assert not re.search(r"<script|<link|@import|url\(|https?://", page, re.I)
    md = (build / "report" / "summary.md").read_text(encoding="utf-8")
    assert all(f"[{rel}](../{rel})" in md for rel in pngs)


def _section(page: str, key: str) -> str:
    m = re.search(f'<section id="sec-{key}">(.*?)</section>', page, re.S)
    assert m, key
    return m.group(1)


def test_figures_sit_in_their_sections_with_what_they_show(synthetic, tmp_path):
    """Each figure in the section whose results it shows, captioned with what it shows and the study figure it
    answers, at its own pixel width; a figure no section shows is kept under "Other figures" (issue 23)."""
    build, _ = synthetic
    page = _page(build)
    for key, rel, study in (("bsfc", "params/bsfc_map.png", "study Figure 12"),
                            ("shifts", "params/figures/shift_schedule.png", "study Figure 28"),
                            ("amt", "sim/variants/cumulative_fuel_ftp72.png", "study Figures 42, 43, 51")):
        sec = _section(page, key)
        assert f'<figure id="{RR.figure_anchor(rel)}">' in sec and f"({study}). <code>{rel}</code>" in sec, key
        assert 'width="16"' in sec  # the test PNGs are 16 px wide: shown at their size, not stretched
    assert "is shown in its section (3 figures)" in _section(page, "figures")
    assert RR.figure_caption("sim/variants/optimizer_zf_fdr.png")[0].startswith("Shift-schedule optimization of "
                                                                               "zf_fdr:")
    caption, study = RR.figure_caption("params/coastdown/runs_2009-02-17.png")
    assert caption.startswith("The coast-down runs of 2009-02-17, a panel each") and study == "study Appendix 3"
    assert RR.figure_caption("misc/x.png") == ("misc/x.png", "")
    copy = tmp_path / "build" / CAMPAIGN
    shutil.copytree(build, copy)
    _png(copy / "extra" / "odd.png", 4)
    assert run(["report", str(copy)]) == 0
    other = _section(_page(copy), "figures")
    assert "(1 of 4)" in other and '<figure id="fig-extra-odd-png">' in other and "<code>extra/odd.png</code>" in other
    md = (copy / "report" / "summary.md").read_text(encoding="utf-8")
    fuel_map = next(s for s in md.split("\n## ") if s.startswith("Fuel map"))
    assert "![The fitted fuel map: BSFC [g/kWh] contours" in fuel_map and "(../params/bsfc_map.png)" in fuel_map


def test_which_model_is_which(synthetic):
    """Every section's model of the study's baseline, named and set against the study's one figure (issue 23:
    three baselines compared with 3921.26 g without saying which is which)."""
    build, _ = synthetic
    page = _unescape(_page(build))
    sec = _section(page, "models")
    gap = artifacts.read_table(build / "gap" / "gap_per_test.parquet").table
    for model in ("before", "after"):
        cells = _row(sec, f"Correlation gap, {model} (<code>gap/gap_per_test.parquet</code>)")
        mean = gap[gap.model == model].fuel_model_dynamic_g.mean()
        assert cells[1:3] == [R.fmt(mean, 1), "3,921.26"], cells
    assert "each test's own conditions" in sec and "the same with the effects the gap accepted" in sec
    assert "AMT comparison" not in sec  # the synthetic variants have no allison_exp row: nothing is made up


def test_provenance_lists_inputs_configs_and_versions(synthetic):
    build, manifest = synthetic
    page = _unescape(_page(build))
    log = manifest.parent / "021709_0003.log"
    assert f"<td>{CAMPAIGN}/021709_0003.log</td>" in page and artifacts.sha256_of(log) in page
    assert _row(page, f"{CAMPAIGN}/weather_20090217.csv") == ["—", "—", "missing"]
    assert _row(page, f"{CAMPAIGN}/manifest.toml")[2] == "as recorded"
    vehicle = configs_root() / "vehicles" / "fmtv_m1078_a1r.toml"
    assert _row(page, "vehicles")[:2] == ["configs/vehicles/fmtv_m1078_a1r.toml", artifacts.sha256_of(vehicle)]
    roadload = build / "params" / "roadload.parquet"
    cells = _row(page, "params/roadload.parquet")
    assert cells[0] == "roadload/1" and cells[3] == artifacts.sha256_of(roadload)
    for package in ("fmtvproc", "numpy", "pandas", "scipy", "statsmodels", "pyarrow", "matplotlib"):
        assert f"<td>{package}</td>" in page
    assert str(build.parent.parent) not in page  # no absolute path


def test_rerun_is_byte_identical_and_json_summary(synthetic, capsys):
    build, manifest = synthetic
    before = [(build / "report" / n).read_bytes() for n in ("index.html", "summary.md")]
    capsys.readouterr()
    assert run(["--json", "report", str(build), "--manifest", str(manifest)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert [(build / "report" / n).read_bytes() for n in ("index.html", "summary.md")] == before
    assert summary["sections"]["simulations"] == "not run" and summary["sections"]["road_load"] == "present"
    assert summary["figures"] == 3 and Path(summary["index_html"]) == build / "report" / "index.html"
    assert any("fmtvproc simulate" in m for m in summary["missing"])


def test_partial_build_names_each_missing_stage(synthetic, tmp_path):
    build, _ = synthetic
    part = tmp_path / "build" / CAMPAIGN
    (part / "params").mkdir(parents=True)
    shutil.copy(build / "params" / "roadload.parquet", part / "params")
    out = tmp_path / "elsewhere"
    assert run(["report", str(part), "--out", str(out)]) == 0
    md = (out / "summary.md").read_text(encoding="utf-8")
    for rel, stage in (("params/roadload_runs.parquet", "coastdown"), ("params/fuel_economy.parquet", "economy"),
                       ("params/bsfc_fit.parquet", "bsfc"), ("params/shift_schedule.parquet", "shifts"),
                       ("gap/gap_per_test.parquet", "gap"), ("sim/variants.parquet", "variants"),
                       ("decoded/*.parquet", "decode")):
        assert f"not run (no build/{CAMPAIGN}/{rel}; run `fmtvproc {stage}`)" in md, rel
    assert "Road load (coast-down, SAE J2263): partial" in md
    assert "not at hand" in md  # no manifest beside this build


def test_empty_or_missing_build_is_a_usage_error(tmp_path, capsys):
    empty = tmp_path / "build" / "nothing"
    empty.mkdir(parents=True)
    assert run(["report", str(empty)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {empty}: no fmtvproc artifact in the build folder (run the pipeline first")
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert run(["report", str(tmp_path / "absent")]) == 2
    assert "build folder not found" in capsys.readouterr().err


def test_corrupt_artifact_is_one_error_naming_the_file(synthetic, tmp_path, capsys):
    build, _ = synthetic
    copy = tmp_path / "build" / CAMPAIGN
    shutil.copytree(build, copy, ignore=shutil.ignore_patterns("report"))
    target = copy / "params" / "roadload.parquet"
    target.write_bytes(target.read_bytes()[:200])
    capsys.readouterr()
    assert run(["report", str(copy)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {target}: not a readable Parquet file") and "Traceback" not in err
    shutil.copy(build / "params" / "roadload.parquet", target)
    fe = copy / "params" / "fuel_economy.parquet"
    art = artifacts.read_table(fe)
    artifacts.write_table(art.table.drop(columns=["fuel_economy_mpg"]), fe, schema="fuel_economy/1", meta=art.meta)
    assert run(["report", str(copy)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: build/{CAMPAIGN}/params/fuel_economy.parquet: unexpected content: KeyError")
    assert not (copy / "report" / "index.html").exists()


def _chromium() -> str | None:
    for name in ("/usr/bin/chromium", "chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


def test_page_renders_in_a_headless_browser(synthetic, tmp_path):
    browser = _chromium()
    if browser is None:
        pytest.skip("Chromium not installed: apt-get install chromium to run the browser check")
    build, _ = synthetic
    shot = tmp_path / "shot.png"
    proc = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", f"--screenshot={shot}",
                           "--window-size=1280,2000", (build / "report" / "index.html").resolve().as_uri()],
                          capture_output=True, text=True, timeout=120)
    assert shot.is_file(), proc.stderr[-2000:]
    img = mpimg.imread(shot)
    colours = np.unique(img.reshape(-1, img.shape[-1]), axis=0)
    assert img.shape[:2] == (2000, 1280) and len(colours) > 16  # text, table shading and badges, not a blank page


def test_figures_render_inside_the_page_at_a_legible_size(synthetic, tmp_path):
    """In a 1280 px window a figure wider than the page (the optimizer grids are 1100-1650 px) fills the page's
    width and no more; a small one keeps its own size (issue 23: every figure was 590 px before)."""
    browser = _chromium()
    if browser is None:
        pytest.skip("Chromium not installed: apt-get install chromium to run the browser check")
    build, _ = synthetic
    copy = tmp_path / "build" / CAMPAIGN
    shutil.copytree(build, copy)
    wide, small = np.zeros((300, 1650, 3)), np.zeros((120, 400, 3))
    wide[..., [0, 2]] = 1.0  # magenta
    small[..., [1, 2]] = 1.0  # cyan
    mpimg.imsave(copy / "sim" / "variants" / "cumulative_fuel_ftp72.png", wide)
    mpimg.imsave(copy / "params" / "bsfc_map.png", small)
    assert run(["report", str(copy)]) == 0
    shot = tmp_path / "shot.png"
    proc = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", f"--screenshot={shot}",
                           "--window-size=1280,12000", "--hide-scrollbars",
                           (copy / "report" / "index.html").resolve().as_uri()],
                          capture_output=True, text=True, timeout=120)
    assert shot.is_file(), proc.stderr[-2000:]
    img = mpimg.imread(shot)[..., :3]

    def extent(rgb):
        cols = np.flatnonzero(np.all(np.abs(img - np.array(rgb)) < 0.05, axis=2).any(axis=0))
        return (int(cols[0]), int(cols[-1])) if cols.size else None

    left, right = extent((1, 0, 1))
    assert right < 1280 - 16 and right - left + 1 >= 1100, (left, right)  # inside the page, near its width
    left, right = extent((0, 1, 1))
    assert right - left + 1 == 400, (left, right)


# ---------------------------------------------------------------------------------------------------------------
# end to end on the shipped sample campaign (decode, coastdown, bsfc, shifts; the rest not run)
# ---------------------------------------------------------------------------------------------------------------
def test_report_on_the_sample_campaign(sample_params, tmp_path):
    out_root, params = sample_params
    manifest = REPO / "sample_logs" / "fmtv_m1078_2009" / "manifest.toml"
    out = out_root / "report"
    assert run(["report", str(out_root), "--manifest", str(manifest)]) == 0
    page = _unescape((out / "index.html").read_text(encoding="utf-8"))
    rl = artifacts.read_table(params / "roadload.parquet").table
    sel = rl[rl.selected.astype(bool)].iloc[0]
    assert _row(page, f"f0 still air, standard conditions, {sel.scope} (selected)")[1] == R.fmt(sel.f0_n, 1)
    fit = artifacts.read_table(params / "bsfc_fit.parquet")
    assert _row(page, "observations in the regression")[1:3] == [R.fmt(fit.meta["n_obs"]), "47,774"]
    assert page.count(DATA_URI) == len(list(out_root.rglob("*.png"))) > 0
    for stage in ("economy", "gap", "variants", "simulate"):
        assert f"run fmtvproc {stage})" in re.sub(r"</?code>", "", page), stage
    assert _row(page, "fmtv_m1078_2009/manifest.toml")[2] == "as recorded"


def test_each_section_says_what_its_artifacts_were_made_with(synthetic):
    """A result of other options than the pipeline's (written into the build folder with --out) must show as
    such: each section ends with its artifacts' options (issue 19)."""
    build, _ = synthetic
    md = (build / "report" / "summary.md").read_text(encoding="utf-8")
    gap = next(s for s in md.split("\n## ") if s.startswith("Correlation gap"))
    assert "Made with: fitted = True; model = fmtv_allison_baseline; primary_cycle = ftp72." in gap
