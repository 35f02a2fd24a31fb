"""Fuel economy statistics: hand computations, the study's conversions and figures, the outlier test."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from fmtvproc.config import load_cycle, load_fuel
from fmtvproc.economy import campaign_economy, describe, economy_of_test, grubbs, savings


def test_study_conversions_round_trip(study):
    """Study §6.4: 3807.39 g over FTP-72 -> 6.29 mi/gal, 3921.26 g -> 6.10 (within 0.005, their rounding)."""
    fuel, km = load_fuel("df2"), load_cycle("ftp72").distance_km
    f = study.fuel_figures()
    assert fuel.mpg(f["exp_g"], km) == pytest.approx(f["exp_mpg"], abs=0.005)
    assert fuel.mpg(f["model_g"], km) == pytest.approx(f["model_mpg"], abs=0.005)


def test_study_figure_44_in_both_bases(study):
    """Figure 44: ZF 12.16 % and Eaton 14.47 % less fuel mass than the optimized Allison (printed to 0.01 %)."""
    g = study.fuel_figures()["fig52_fuel_g"]
    zf = savings(g["Allison_opt"], g["ZF_opt"])
    assert zf["fuel_reduction_pct"] == pytest.approx(12.16, abs=0.005)
    assert zf["economy_gain_pct"] == pytest.approx(100 * (3857.14 / 3388.22 - 1), abs=1e-9)  # 13.84 %
    assert savings(g["Allison_opt"], g["Eaton_opt"])["fuel_reduction_pct"] == pytest.approx(14.47, abs=0.005)


def test_grubbs_does_not_flag_the_studys_5_80():
    """Issue: at n = 7 Grubbs does not flag the study's 5.80 (mean 6.29, s 0.27: G = 1.8 < 2.02)."""
    values = np.array([5.80, 6.62, 6.38, 6.25, 6.40, 6.31, 6.27])
    g = grubbs(values)
    assert g["index"] == 0 and not g["outlier"]
    assert g["critical"] == pytest.approx(2.02, abs=0.005)  # ASTM E178 table, n = 7, two-sided 5 %


def test_describe_matches_hand_computation():
    x = [6.0, 6.5, 7.0]
    d = describe(x)
    assert d["mean_mpg"] == 6.5 and d["std_mpg"] == pytest.approx(0.5) and d["cov_pct"] == pytest.approx(100 / 13)


def test_test_economy_integrates_fuel_and_distance():
    """1 h at 36 km/h with 10 kg/h on the meter and 12 L/h on the ECU: 36 km, 10 kg, 12 L x 0.8486 kg/L."""
    t = np.arange(0, 3600.01, 0.1)
    table = pd.DataFrame({"time_s": t, "vehicle_speed_kph": 36.0, "fuel_flow_kgph": 10.0, "fuel_rate_lph": 12.0})
    r = economy_of_test(table, load_fuel("df2"), test_id="x")
    assert r["distance_km"] == pytest.approx(36.0) and r["fuel_meter_g"] == pytest.approx(10_000.0)
    assert r["fuel_ecu_g"] == pytest.approx(12 * 848.6)
    assert r["fuel_economy_mpg"] == pytest.approx(36 / 1.609344 / (10 / 0.8486 / 3.785411784))


def test_campaign_flags_the_planted_outlier_only(tmp_path):
    """The shipped campaign's outlier 021709_0005 (a larger accessory load) is flagged, and nothing else."""
    from fmtvproc import artifacts
    from fmtvproc.cli.main import run

    sample = __import__("pathlib").Path(__file__).resolve().parents[1] / "sample_logs" / "fmtv_m1078_2009"
    assert run(["decode", str(sample / "manifest.toml"), "--out", str(tmp_path)]) == 0
    rows = []
    for f in sorted((tmp_path / "decoded").glob("*.parquet")):
        art = artifacts.read_table(f)
        if art.config["kind"] == "drive_cycle":
            rows.append(economy_of_test(art.table, load_fuel("df2"), test_id=art.config["test"]))
    table, summary = campaign_economy(rows)
    assert summary["grubbs"]["outlier"] and summary["grubbs"]["test"] == "021709_0005"
    rest = table[table.test != "021709_0005"]["fuel_economy_mpg"].to_numpy()
    assert not grubbs(rest)["outlier"]
    assert summary["without_most_extreme"]["n"] == 6 and not math.isnan(summary["without_most_extreme"]["std_mpg"])


def test_economy_command_reports_and_writes(tmp_path, capsys, check_artifact):
    """The command on the sample's decoded tests: per-test fuel equal to the emulator's truth fuel within 0.5 %
    (meter lag and 10 Hz integration), the artifact passes the checker, a bad file is reported, not fatal."""
    import json
    import tomllib
    from pathlib import Path

    from fmtvproc.cli.main import run

    sample = Path(__file__).resolve().parents[1] / "sample_logs" / "fmtv_m1078_2009"
    build = tmp_path / "b"
    assert run(["decode", str(sample), "--out", str(build), "--tests", "021709_0009", "--tests", "021909_0001",
                "--tests", "021909_0004"]) == 0
    capsys.readouterr()  # the decode's own lines
    (build / "decoded" / "junk.parquet").write_bytes(b"not parquet")
    assert run(["--json", "economy", str(build / "decoded" / "*.parquet"), "--out", str(tmp_path / "p")]) == 0
    out = json.loads(capsys.readouterr().out)
    truth = tomllib.loads((sample / "truth.toml").read_text())["summary"]["mpg"]
    for row in out["tests"]:
        assert row["fuel_economy_mpg"] == pytest.approx(truth[row["test"]], rel=0.005)
    assert out["all"]["n"] == 3
    status, output = check_artifact(tmp_path / "p" / "fuel_economy.parquet")
    assert status == 0, output
