"""For each CAN log format, what our readers and bulk decoder return equals a cantools per-frame reference decode
of the same frames (issue: "For each format, decoded values equal a cantools per-frame reference decode").

The frames are a minute of the emulator's bus; each format writes and reads them back; the reference decodes the
original frames one by one with cantools ``Message.decode`` and applies the J1939 ranges of docs/contract.md §3."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fmtvproc import j1939
from fmtvproc.canlog.read import read_log, write_log
from fmtvproc.synth import campaign as C

SIGNALS = ["vehicle_speed_kph", "engine_speed_rpm", "accel_pedal_pct", "fuel_rate_lph", "gear_selected",
           "tc_lockup", "engine_torque_pct", "friction_torque_pct"]
#: timestamp resolution of each format as written [s]
RESOLUTION_S = {".log": 1e-6, ".log.gz": 1e-6, ".txt": 1e-6, ".asc": 1e-6, ".blf": 1e-5, ".trc": 1e-4}


@pytest.fixture(scope="module")
def frames():
    rec = C.build_campaign(5, tests=["021909_0001"])[1][0]
    f = rec.frames
    t0 = f.timestamp_s[0]
    return f.select(f.timestamp_s < t0 + 60.0)


@pytest.fixture(scope="module")
def db():
    return j1939.load_database("fmtv_j1939")


def reference(frames, db, column):
    """Per-frame cantools decode of one canonical column from the frames of its chosen source address."""
    spec = next(s for s in db.signals if s.column == column)
    message = db.messages[spec.pgn]
    pgn, sa, _ = j1939.pgn_of(frames.can_id)
    rows = np.flatnonzero((pgn == spec.pgn) & frames.extended)
    values, sources = [], []
    for i in rows:
        payload = bytes(frames.data[i, : frames.dlc[i]])
        raw = message.decode(payload, decode_choices=False, scaling=False)[spec.signal]
        phys = message.decode(payload, decode_choices=False)[spec.signal]
        n = spec.layout.length_bits
        if n >= 8:
            ok = (int(raw) >> (n - 8)) <= 0xFA
        elif n == 2:
            ok = int(raw) < 2
        else:
            ok = int(raw) < (1 << n) - 1
        values.append(float(phys) if ok else math.nan)
        sources.append(int(sa[i]))
    return np.array(values), np.array(sources), frames.timestamp_s[rows]


@pytest.mark.parametrize("suffix", list(RESOLUTION_S))
def test_format_round_trip_equals_cantools_reference(frames, db, tmp_path, suffix):
    path = write_log(tmp_path / f"bus{suffix}", frames)
    back, report = read_log(path)
    assert len(back) == len(frames) and report.bad_lines_skipped == 0
    ours = j1939.decode(back, db)
    for column in SIGNALS:
        series = ours[column]
        ref_values, ref_sources, ref_t = reference(frames, db, column)
        chosen = ref_sources == series.source_address
        np.testing.assert_array_equal(series.values, ref_values[chosen], err_msg=f"{suffix} {column}")
        shift = ref_t[chosen][0] - series.time_s[0]  # relative formats count from the file's start
        assert np.abs(series.time_s + shift - ref_t[chosen]).max() <= RESOLUTION_S[suffix] * 1.01 + 1e-9


def test_streaming_decode_equals_whole_log_decode(frames, db, tmp_path):
    """Chunked decoding (as the CLI runs it) gives the same 10 Hz table as one decode of the whole log: each
    chunk is resampled onto the grid as it comes, bridging chunk borders with the previous chunk's last sample."""
    from fmtvproc.canlog.read import ReadReport
    from fmtvproc.config import load_engine
    from fmtvproc.decode.stage import decode_signals_to_table, table_from_decoded
    from fmtvproc.decode.stream import StreamCounts, decoded_chunks

    path = write_log(tmp_path / "bus.log", frames)
    engine = load_engine("cat_c7")
    common = dict(start_epoch_s=None, lapdaq=None, engine=engine, lap_length_m=1.0)
    whole = decode_signals_to_table(j1939.decode(read_log(path)[0], db), frames_epoch=True, **common).table
    counts = StreamCounts(ReadReport(path=str(path)))
    streamed = table_from_decoded(decoded_chunks(path, db, chunk_frames=3_001, counts=counts), **common).table
    assert counts.frames == len(frames) and counts.epoch
    assert list(streamed.columns) == list(whole.columns) and len(streamed) == len(whole)
    for column in whole.columns:
        np.testing.assert_allclose(streamed[column], whole[column], rtol=1e-12, atol=1e-9, err_msg=column)
