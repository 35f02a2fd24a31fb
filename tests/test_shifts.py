"""Shift schedule extraction against the emulator's truth (study §4.4; issue: every true shift speed within
0.5 km/h, skipped gears named, a load-dependent truth detected, the gear sequence reproduced on >= 95 %)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fmtvproc import artifacts
from fmtvproc.cli.main import run
from fmtvproc.errors import InputDataError
from fmtvproc.shifts import analyse, gear_agreement, request_events, schedule_arrays
from fmtvproc.sim.model import load_sim_model

SAMPLE = Path(__file__).resolve().parents[1] / "sample_logs" / "fmtv_m1078_2009"
DRIVE = ["021709_0003", "021709_0009", "021909_0001", "021909_0006"]


def _decode(campaign: Path, out: Path, tests) -> list:
    args = ["decode", str(campaign / "manifest.toml"), "--out", str(out)]
    for t in tests:
        args += ["--tests", t]
    assert run(args) == 0
    return [artifacts.read_table(out / "decoded" / f"{t}.parquet") for t in tests]


@pytest.fixture(scope="module")
def sample_tables(tmp_path_factory):
    return _decode(SAMPLE, tmp_path_factory.mktemp("b"), DRIVE)


@pytest.fixture(scope="module")
def truth():
    return tomllib.loads((SAMPLE / "truth.toml").read_text())["truth"]


def _events(tables):
    return pd.concat([request_events(a.table, test_id=a.config["test"], n_gears=7) for a in tables],
                     ignore_index=True)


def test_true_shift_speeds_recovered_within_half_a_kph(sample_tables, truth):
    result = analyse(_events(sample_tables), n_gears=7)
    for r in result.table.itertuples():
        key = f"{r.from_gear}-{r.to_gear}"
        true = truth["up_kph" if r.direction == "up" else "down_kph"][key]
        assert r.speed_kph == pytest.approx(true, abs=0.5), (r.direction, key)
    assert result.skipped == ("up 1-2", "down 2-1")  # the Allison skips 1st (study §3.1)
    assert result.order_problems == () and result.speed_based
    assert 0.05 < result.latency_s < 0.4  # ETC2 100 ms + the 10 Hz time base + the truth's own step


def test_a_naive_reading_at_the_sample_is_off(sample_tables, truth):
    """Without the latency correction at least one pair is off by more than the 0.5 km/h the issue allows."""
    ev = _events(sample_tables)
    naive = ev.groupby(["direction", "from_gear", "to_gear"])["raw_speed_kph"].mean()
    worst = max(abs(v - truth["up_kph" if d == "up" else "down_kph"][f"{a}-{b}"]) for (d, a, b), v in naive.items())
    assert worst > 0.5


def test_extracted_schedule_reproduces_the_gear_sequence(sample_tables):
    """The measured speed trace driven kinematically with the extracted schedule gives the measured gear on
    at least 95 % of the moving samples (issue)."""
    result = analyse(_events(sample_tables), n_gears=7)
    up, down = schedule_arrays(result.table, 7)
    params = load_sim_model("fmtv_allison_baseline").params()
    for art in sample_tables:
        _, agree = gear_agreement(params, art.table, up, down)
        assert agree >= 0.95, (art.config["test"], agree)
    # and it can fail: a schedule 5 km/h too high disagrees far more often
    _, worse = gear_agreement(params, sample_tables[0].table, up + 5.0, down + 5.0)
    assert worse < 0.9


def test_load_dependent_truth_is_detected(tmp_path):
    """A truth whose shift speeds rise 6 km/h from released to full pedal is reported as load-dependent."""
    camp = tmp_path / "c"
    assert run(["synth", str(camp), "--seed", "5", "--effect", "shift_load_gain_kph=6", "--tests", "021709_0003",
                "--tests", "021709_0009"]) == 0
    tables = _decode(camp, tmp_path / "b", ["021709_0003", "021709_0009"])
    assert not analyse(_events(tables), n_gears=7).speed_based


def test_order_break_is_reported_naming_the_pairs():
    """Extracted speeds that break the order (as the study's printed §4.4 table does) are named."""
    rows = [("up", 3, 4, 28.23), ("up", 4, 5, 22.46), ("down", 5, 4, 24.05), ("down", 4, 3, 16.95)]
    ev = pd.DataFrame([{"test": "x", "time_s": float(i), "direction": d, "from_gear": a, "to_gear": b,
                        "raw_speed_kph": v + 0.01 * (i % 3), "accel_kph_per_s": 0.0, "engine_torque_pct": np.nan,
                        "accel_pedal_pct": np.nan} for i, (d, a, b, v) in enumerate(rows * 5)])
    result = analyse(ev, n_gears=7)
    text = "; ".join(result.order_problems)
    assert "up 3-4" in text and "up 4-5" in text and "down 5-4" in text


def test_missing_gear_channel_is_a_clear_error():
    with pytest.raises(InputDataError, match="no gear_current channel"):
        request_events(pd.DataFrame({"time_s": [0.0, 0.1], "vehicle_speed_kph": [1.0, 2.0],
                                     "gear_selected": [2, 3]}))


def test_shifts_command_writes_a_checked_artifact(sample_tables, tmp_path, check_artifact, capsys):
    import json

    files = [str(a.path) for a in sample_tables]
    assert run(["--json", "shifts", *files, "--out", str(tmp_path)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["skipped"] == ["up 1-2", "down 2-1"] and summary["speed_based"]
    status, output = check_artifact(tmp_path / "shift_schedule.parquet", tmp_path / "shift_events.parquet")
    assert status == 0, output
    assert (tmp_path / "figures" / "shift_histograms.png").stat().st_size > 10_000


def test_shift_timing_of_the_sample(sample_tables):
    """The sample is made by the analysis simulator, which shifts where it passes its speed (no delay) and whose
    current gear lags the selected one while it shifts, 0.6 s (configs/transmissions/allison_3700sp.toml,
    ``synth.campaign.bus_channels``). The request's 0.2 s latency is the logging's (ETC2's period, the time base,
    the simulator's step): all of it is the decode lag. Tolerances: the delay within 0.05 s; the duration within
    0.08 s (the emulator's current gear turns at the first 10 Hz sample after the shift: 0.05 s late on average;
    0.658 s measured)."""
    timing = analyse(_events(sample_tables), n_gears=7).timing
    assert timing is not None and timing.onset_events >= 10
    assert timing.delay_s == pytest.approx(0.0, abs=0.05)
    assert timing.duration_s == pytest.approx(0.6, abs=0.08)


@pytest.mark.parametrize("seed", range(260, 266))
def test_shift_timing_of_a_truck_that_is_not_the_model(seed):
    """The independent truck (``synth.truck``) requests a shift once its speed has been past the threshold for
    its ``shift_delay_s`` (0.1-0.4 s, drawn per seed) and blends the ratio over its ``shift_s`` (0.55-0.85 s),
    neither of which the stage is told. Tolerances: the delay within 0.08 s (the shift's start is read from
    the engine-speed peak at 10 Hz, averaged over 20-80 hard upshifts; seeds 260-265 came out -0.002 … +0.061 s),
    the duration within 0.04 s (the mean of 480 completions, each a 0.1 s step; -0.015 … +0.004 s)."""
    from fmtvproc.synth.independent import campaign

    c = campaign(seed, ())
    ev = pd.concat([request_events(t.table, test_id=t.test, n_gears=7) for t in c.tests], ignore_index=True)
    timing = analyse(ev, n_gears=7).timing
    assert timing is not None and timing.onset_events >= 10
    assert timing.delay_s == pytest.approx(c.truck.shift_delay_s, abs=0.08)
    assert timing.duration_s == pytest.approx(c.truck.shift_s, abs=0.04)
