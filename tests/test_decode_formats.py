"""For each CAN log format, what our readers and bulk decoder return equals a cantools per-frame reference decode
of the same frames (issue: "For each format, decoded values equal a cantools per-frame reference decode").

The frames are a minute of the emulator's bus; each format writes and reads them back; the reference decodes the
original frames one by one with cantools ``Message.decode`` and applies the J1939 ranges of DESIGN.md §3."""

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
    """Chunked decoding (decode_stream, as the CLI runs it) keeps the same samples as one decode of the whole log:
    times within the 0.1 ms tick, values within float32 rounding (1e-7 relative, far below every SPN's LSB)."""
    from fmtvproc.decode.stream import TICK_S, decode_stream

    path = write_log(tmp_path / "bus.log", frames)
    whole = j1939.decode(read_log(path)[0], db)
    streamed, report, n, epoch = decode_stream(path, db, chunk_frames=7_000)
    assert n == len(frames) and epoch and report.frames == len(frames)
    for column in SIGNALS:
        a, b = whole[column], streamed[column]
        assert b.source_address == a.source_address
        np.testing.assert_allclose(b.values, a.values, rtol=1e-7, atol=0, err_msg=column)
        assert np.abs(b.time_s - a.time_s).max() <= TICK_S / 2 + 1e-9
