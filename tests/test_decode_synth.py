"""Round trip: emulated bus -> J1939 decode returns the truth channels within SPN quantization; the decode stage
recovers the logger's clock offset and lays everything on the 10 Hz time base."""

from __future__ import annotations

import numpy as np
import pytest

from fmtvproc import j1939
from fmtvproc.config import load_engine, load_track
from fmtvproc.decode.lapdaq import read_lapdaq
from fmtvproc.decode.runs import split_runs
from fmtvproc.decode.stage import decode_signals_to_table
from fmtvproc.synth import campaign as C
from fmtvproc.synth import truth as T
from fmtvproc.synth.write import lapdaq_text

#: half an LSB of each SPN (docs/contract.md §3 scales) plus float round-off
HALF_LSB = {"engine_speed_rpm": 0.0625, "vehicle_speed_kph": 0.5 / 256, "accel_pedal_pct": 0.2,
            "fuel_rate_lph": 0.025, "engine_torque_pct": 0.5, "friction_torque_pct": 0.5,
            "output_shaft_speed_rpm": 0.0625}


@pytest.fixture(scope="module")
def drive():
    truth, recs = C.build_campaign(2009, tests=["021709_0009"])
    return truth, recs[0]


@pytest.fixture(scope="module")
def signals(drive):
    return j1939.decode(drive[1].frames, j1939.load_database("fmtv_j1939"))


def test_decoded_frames_equal_truth_within_quantization(drive, signals):
    """Each decoded sample equals the truth trace at the frame's true time (frame time minus the logger's clock
    offset, back from epoch) within half an LSB; the emulator samples the trace linearly, so does this test."""
    _, rec = drive
    tr = rec.truth_trace
    shift = rec.start_utc.timestamp() if rec.frames.epoch else 0.0
    for column, half in HALF_LSB.items():
        s = signals[column]
        t_true = s.time_s - shift - rec.clock_offset_s
        inside = (t_true > 0.5) & (t_true < tr["time_s"].iloc[-1] - 0.5) & s.valid
        truth_values = np.interp(t_true[inside], tr["time_s"], C.bus_channels(_params(rec), tr)[column]
                                 if column != "vehicle_speed_kph" else tr["vehicle_speed_kph"])
        expected = np.clip(truth_values, 0, None) if column.endswith("_pct") and "torque" in column else truth_values
        assert np.abs(s.values[inside] - expected).max() <= half + 2e-6 * max(1.0, np.abs(expected).max()), column
    assert signals["vehicle_speed_kph"].source_address == 0x00  # not the 'not available' copy from 0x17
    assert signals["accel_pedal_pct"].source_address == 0x00  # not the 0x21 copy
    assert np.nanmedian(signals["reference_torque_nm"].values) == 1169.0  # EC1 by TP.BAM


def _params(rec):
    truth = T.sample_truth(2009)
    p, _ = C.truth_params(truth, truth.days[rec.date], drive_day=True, start_lap_m=rec.start_lap_m)
    return p


def test_stage_recovers_clock_offset_and_time_base(drive, signals, tmp_path):
    truth, rec = drive
    path = tmp_path / "lapdaq.csv"
    path.write_text(lapdaq_text(rec))
    track = load_track("apg_oval")
    lap = read_lapdaq(path, track)
    result = decode_signals_to_table(signals, frames_epoch=rec.frames.epoch, start_epoch_s=rec.start_utc.timestamp(),
                                     lapdaq=lap, engine=load_engine("cat_c7"), lap_length_m=T.track(truth).lap_length_m)
    # offset resolution 5 ms (the estimator's fine grid); the truth draws 0.2-0.8 s
    assert result.meta["clock_offset_s"] == pytest.approx(rec.clock_offset_s, abs=0.01)
    table = result.table
    assert np.allclose(np.diff(table.time_s), 0.1)
    err = np.abs(table.vehicle_speed_kph - rec.truth_trace.vehicle_speed_kph[: len(table)])
    # resampled twice (frames at 100 ms, grid at 100 ms): within 0.3 km/h, median far below
    assert np.nanmax(err) < 0.3 and np.nanmedian(err) < 0.02
    torque_err = np.abs(table.engine_torque_nm - rec.truth_trace.engine_torque_nm[: len(table)])
    assert np.nanmedian(torque_err) < 6.0  # 1 % of 1169 N·m per SPN LSB, twice
    assert result.meta["sources"]["engine_torque_nm"]["reference_from"].startswith("EC1")


def test_coastdown_recording_splits_into_runs():
    truth, recs = C.build_campaign(2009, tests=["021709_0020"])
    rec = recs[0]
    runs = split_runs(rec.truth_trace)
    assert len(runs) == len(rec.facts["runs"]) == C.COAST_RUNS_PER_DAY
    for run, fact in zip(runs, rec.facts["runs"], strict=True):
        assert run.vehicle_speed_kph.iloc[0] == pytest.approx(fact["release_kph"], abs=0.5)
        assert run.vehicle_speed_kph.iloc[-1] <= 15.0 and run.vehicle_speed_kph.iloc[-2] > 15.0


def test_offset_at_the_search_limit_is_reported(drive, signals, tmp_path):
    """A log 8 s off its LapDAQ record cannot be aligned within ±5 s: the stage says so instead of guessing."""
    truth, rec = drive
    path = tmp_path / "lapdaq.csv"
    path.write_text(lapdaq_text(rec))
    lap = read_lapdaq(path, load_track("apg_oval"))
    result = decode_signals_to_table(signals, frames_epoch=rec.frames.epoch,
                                     start_epoch_s=rec.start_utc.timestamp() - 8.0, lapdaq=lap,
                                     engine=load_engine("cat_c7"), lap_length_m=T.track(truth).lap_length_m)
    assert any("at the limit" in w for w in result.warnings)
    assert any("differ by" in w for w in result.warnings)
