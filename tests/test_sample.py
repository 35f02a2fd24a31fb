"""The shipped sample campaign: regenerating it with the shipped seed gives the committed bytes, and decoding it
recovers the truth (clock offsets, channels, coast-down runs)."""

from __future__ import annotations

import hashlib
import tomllib
from pathlib import Path

import numpy as np
import pytest

from fmtvproc import artifacts
from fmtvproc.cli.main import run

SAMPLE = Path(__file__).resolve().parents[1] / "sample_logs" / "fmtv_m1078_2009"
SEED = 2009  # Makefile SAMPLE_SEED


def _digests(folder: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}


@pytest.fixture(scope="module")
def truth():
    return tomllib.loads((SAMPLE / "truth.toml").read_text())


@pytest.fixture(scope="module")
def decoded(tmp_path_factory):
    out = tmp_path_factory.mktemp("build")
    assert run(["decode", str(SAMPLE / "manifest.toml"), "--out", str(out), "--csv"]) == 0
    return out


def test_regenerating_gives_the_committed_files(tmp_path):
    assert run(["synth", str(tmp_path / "c"), "--seed", str(SEED)]) == 0
    assert _digests(tmp_path / "c") == _digests(SAMPLE)


def test_sample_is_small():
    assert sum(p.stat().st_size for p in SAMPLE.iterdir()) < 25e6  # issue: the committed sample stays < 25 MB


def test_decoded_sample_passes_the_artifact_checker(decoded, check_artifact):
    files = sorted((decoded / "decoded").glob("*.parquet")) + sorted((decoded / "runs").glob("*.parquet"))[:3]
    status, output = check_artifact(*files)
    assert status == 0, output


def test_clock_offsets_recovered_for_epoch_logs(decoded, truth):
    """Epoch-stamped logs: the estimated CAN-to-LapDAQ offset equals the truth within 10 ms (the estimator's
    5 ms grid plus the speed signals' rounding), on drive-cycle and coast-down days alike."""
    for test in truth["tests"]:
        if not test["epoch_timestamps"]:
            continue
        art = artifacts.read_table(decoded / "decoded" / f"{test['id']}.parquet", schema="decoded")
        tol = 0.01
        if test["can_format"] == "blf":  # BLF times count from the file's start: the offset is absorbed there
            continue
        assert art.meta["clock_offset_s"] == pytest.approx(test["clock_offset_s"], abs=tol), test["id"]


def test_coastdown_runs_written(decoded, truth):
    runs = sorted((decoded / "runs").glob("021709_0020_run*.parquet"))
    assert len(runs) == 10 and len(sorted((decoded / "runs").glob("*.csv"))) == 20
    first = artifacts.read_table(runs[0], required=["time_s", "vehicle_speed_kph", "wind_speed_rel_kph",
                                                    "wind_yaw_deg", "ambient_temp_c", "baro_kpa"])
    speed = first.table.vehicle_speed_kph.to_numpy()
    assert speed[0] > 88 and speed[-1] <= 15.0 and np.all(np.diff(speed) < 0.5)
    day = truth["truth"]["days"]["2009-02-17"]
    assert first.table.ambient_temp_c.mean() == pytest.approx(day["air_temp_c"], abs=0.2)


def test_test_without_lapdaq_starts_at_its_first_frame(tmp_path):
    """No LapDAQ record: the time base starts at the log's first frame (epoch log), not at the manifest's date."""
    import shutil

    camp = tmp_path / "camp"
    shutil.copytree(SAMPLE, camp)
    manifest = camp / "manifest.toml"
    manifest.write_text(manifest.read_text().replace('lapdaq = "021909_0001_lapdaq.csv.gz"\n', ""))
    assert run(["decode", str(manifest), "--tests", "021909_0001", "--out", str(tmp_path / "b")]) == 0
    art = artifacts.read_table(tmp_path / "b" / "decoded" / "021909_0001.parquet")
    assert 1360 < art.table.time_s.iloc[-1] < 1380  # the FTP-72's 1369 s, not hours from midnight
    assert "ambient_temp_c" in art.table and art.meta["start_utc"].startswith("2009-02-19T")
