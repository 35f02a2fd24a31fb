"""CAN log readers and writers (fmtvproc.canlog): round trips, python-can agreement, real CANedge files, errors.

Tolerances. Text formats (candump, ASC, TRC) carry microseconds: a written-and-read timestamp differs from the
original by at most 0.5 us of rounding plus float64 rounding of epoch seconds (one ulp at 1.7e9 s is 2.4e-7 s),
so 1e-6 s is asserted for epoch frames and 5e-7 s + 1e-9 s for relative ones. BLF stores nanoseconds and MF4
float64 offsets: 1e-6 s (epoch, float64 bound) and 1e-8 s (relative). Against python-can's readers the same
numbers are compared after both parsed the same text: 1e-9 s relative, 1e-6 s epoch (python-can divides TRC
milliseconds by 1000 after parsing, one more rounding).
"""

from __future__ import annotations

import gzip
import os
import tempfile
from pathlib import Path

import can
import numpy as np
import pytest
from conftest import CAN_DATA
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fmtvproc.canlog import read as R
from fmtvproc.canlog import text as TX
from fmtvproc.canlog.frames import FrameArrays
from fmtvproc.canlog.read import ReadReport, iter_log, read_log, write_log
from fmtvproc.errors import ArtifactError, InputDataError, UsageError

SUFFIX = {"candump": ".log", "candump-console": ".txt", "asc": ".asc", "blf": ".blf", "trc": ".trc", "mf4": ".mf4"}
TEXT = ("candump", "candump-console", "asc", "trc")
#: formats whose timestamps are offsets from a header start (epoch back only with header_utc)
HEADER_TIME = ("asc", "blf", "trc")
EPOCH0 = 1_700_000_000.0  # 2023-11-14, a CANedge-like epoch start


def random_frames(n: int = 1500, *, epoch: bool = False, seed: int = 1) -> FrameArrays:
    """Random classic frames: 11- and 29-bit ids, dlc 0..8 (zero padding past dlc), increasing timestamps on
    the microsecond grid (so every format can represent them exactly up to float rounding)."""
    rng = np.random.default_rng(seed)
    ext = rng.random(n) < 0.7
    can_id = np.where(ext, rng.integers(0, 0x1FFFFFFF, n, endpoint=True), rng.integers(0, 0x7FF, n, endpoint=True))
    dlc = rng.integers(0, 9, n).astype(np.uint8)
    data = rng.integers(0, 256, (n, 8)).astype(np.uint8)
    data[np.arange(8)[None, :] >= dlc[:, None]] = 0
    us = np.cumsum(rng.integers(0, 3000, n))  # steps of 0..3 ms, some equal timestamps
    ts = us * 1e-6 + (EPOCH0 + 0.123456 if epoch else 12.5)
    ts = np.round(ts, 6)
    return FrameArrays(ts, can_id.astype(np.uint32), ext, dlc, data, epoch)


def assert_same_frames(got: FrameArrays, want: FrameArrays, atol: float) -> None:
    assert len(got) == len(want)
    np.testing.assert_array_equal(got.can_id, want.can_id)
    np.testing.assert_array_equal(got.extended, want.extended)
    np.testing.assert_array_equal(got.dlc, want.dlc)
    np.testing.assert_array_equal(got.data, want.data)
    np.testing.assert_allclose(got.timestamp_s, want.timestamp_s, rtol=0, atol=atol)
    assert got.epoch == want.epoch


def frames_from_messages(msgs) -> FrameArrays:
    data = [m for m in msgs if not (m.is_remote_frame or m.is_error_frame or m.is_fd)]
    n = len(data)
    buf = np.zeros((n, 8), np.uint8)
    for k, m in enumerate(data):
        buf[k, :len(m.data)] = np.frombuffer(bytes(m.data), np.uint8)
    ts = np.array([m.timestamp for m in data])
    return FrameArrays(ts, np.array([m.arbitration_id for m in data], np.uint32),
                       np.array([m.is_extended_id for m in data], bool), np.array([m.dlc for m in data], np.uint8),
                       buf, bool(n and ts[0] > R.EPOCH_THRESHOLD_S))


# --------------------------------------------------------------------------------------------------------------
# round trips
# --------------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("fmt", list(SUFFIX))
@pytest.mark.parametrize("epoch", [False, True])
def test_round_trip(tmp_path, fmt, epoch):
    frames = random_frames(epoch=epoch)
    path = write_log(tmp_path / f"x{SUFFIX[fmt]}", frames)
    got, report = read_log(path, header_utc=True)
    atol = (1e-6 if epoch else 5e-7 + 1e-9) if fmt in TEXT else (1e-6 if epoch else 1e-8)
    assert_same_frames(got, frames, atol)
    assert report.format == fmt and report.frames == len(frames) and report.epoch == epoch
    assert report.bad_lines_skipped == 0 and report.backwards_timestamps == 0
    if fmt in HEADER_TIME and epoch:
        # without header_utc the same file reads as offsets from its header start (floored to the millisecond)
        rel, rep = read_log(path)
        start = R.timestamps_origin(frames)
        assert not rel.epoch and rep.start_time is not None
        np.testing.assert_allclose(rel.timestamp_s + start, frames.timestamp_s, rtol=0, atol=1e-6)


@pytest.mark.parametrize("fmt", TEXT)
def test_round_trip_gzip(tmp_path, fmt):
    frames = random_frames(400, epoch=True)
    path = write_log(tmp_path / f"x{SUFFIX[fmt]}.gz", frames)
    assert path.read_bytes()[:2] == b"\x1f\x8b"
    got, report = read_log(path, header_utc=True)
    assert report.compressed and report.format == fmt
    assert_same_frames(got, frames, 1e-6)
    plain = write_log(tmp_path / f"y{SUFFIX[fmt]}", frames)
    assert gzip.decompress(path.read_bytes()) == plain.read_bytes()


@pytest.mark.parametrize("fmt", list(SUFFIX))
def test_writers_are_deterministic_and_atomic(tmp_path, fmt):
    frames = random_frames(300, epoch=True)
    a = write_log(tmp_path / f"a{SUFFIX[fmt]}", frames)
    b = write_log(tmp_path / f"b{SUFFIX[fmt]}", frames)
    assert a.read_bytes() == b.read_bytes()
    write_log(a, random_frames(10, epoch=True))  # replaces the file
    assert len(read_log(a, header_utc=True)[0]) == 10
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([a.name, b.name])  # no temporary files left
    with pytest.raises(ArtifactError):
        write_log(tmp_path / "missing" / f"c{SUFFIX[fmt]}", frames)


def test_writers_refuse_frames_they_cannot_represent(tmp_path):
    frames = random_frames(5)
    bad = FrameArrays(frames.timestamp_s, frames.can_id, np.zeros(5, bool), frames.dlc, frames.data)
    bad.can_id[0] = 0x800
    with pytest.raises(ValueError, match="out of range"):
        write_log(tmp_path / "x.log", bad)
    with pytest.raises(UsageError, match="supported formats"):
        write_log(tmp_path / "x.csv", frames)


def test_candump_writer_matches_candump_layout(tmp_path):
    frames = FrameArrays(np.array([1436509052.249713, 1436509052.25]), np.array([0x18FEF100, 0x123], np.uint32),
                         np.array([True, False]), np.array([8, 2], np.uint8),
                         np.array([[255, 255, 60, 60, 255, 255, 255, 255], [1, 2, 0, 0, 0, 0, 0, 0]], np.uint8), True)
    log = write_log(tmp_path / "x.log", frames).read_text()
    assert log == "(1436509052.249713) can0 18FEF100#FFFF3C3CFFFFFFFF\n(1436509052.250000) can0 123#0102\n"
    txt = write_log(tmp_path / "x.txt", frames).read_text()
    assert txt.splitlines() == [" (1436509052.249713)  can0  18FEF100   [8]  FF FF 3C 3C FF FF FF FF",
                                " (1436509052.250000)  can0       123   [2]  01 02"]


# --------------------------------------------------------------------------------------------------------------
# agreement with python-can
# --------------------------------------------------------------------------------------------------------------

def python_can_messages(n: int = 800, seed: int = 3, epoch: bool = True) -> list[can.Message]:
    frames = random_frames(n, epoch=epoch, seed=seed)
    msgs = [can.Message(timestamp=float(t), arbitration_id=int(i), is_extended_id=bool(x), dlc=int(d),
                        data=bytes(row[:d]), channel=0)
            for t, i, x, d, row in zip(frames.timestamp_s, frames.can_id, frames.extended, frames.dlc, frames.data,
                                       strict=True)]
    t = float(frames.timestamp_s[-1])
    msgs.append(can.Message(timestamp=t + 0.001, arbitration_id=0x123, is_remote_frame=True, dlc=2, channel=0))
    msgs.append(can.Message(timestamp=t + 0.002, is_error_frame=True, channel=0))
    msgs.append(can.Message(timestamp=t + 0.003, arbitration_id=0x18FEF100, is_extended_id=True, dlc=8,
                            data=bytes(range(8)), channel=0))
    return msgs


@pytest.mark.parametrize("suffix,writer", [(".log", can.CanutilsLogWriter), (".asc", can.ASCWriter),
                                           (".blf", can.BLFWriter), (".trc", can.TRCWriter)])
def test_reads_python_can_files_like_python_can(tmp_path, suffix, writer):
    path = tmp_path / f"pc{suffix}"
    with writer(str(path)) as w:
        for m in python_can_messages():
            w.on_message_received(m)
    want = frames_from_messages(list(can.LogReader(str(path))))
    # python-can adds TRC and BLF header start times as UTC; it returns ASC times from the start of measurement
    got, report = read_log(path, header_utc=suffix in (".trc", ".blf"))
    assert_same_frames(got, want, 1e-6 if want.epoch else 1e-9)
    if suffix != ".trc":  # python-can's TRCWriter drops remote and error frames
        assert report.remote_frames == 1 and report.error_frames == 1


@pytest.mark.parametrize("fmt", ["candump", "asc", "blf", "trc", "mf4"])
def test_python_can_reads_our_files(tmp_path, fmt):
    frames = random_frames(500, epoch=True)
    path = write_log(tmp_path / f"x{SUFFIX[fmt]}", frames)
    reader = can.MF4Reader if fmt == "mf4" else can.LogReader
    got = frames_from_messages(list(reader(str(path))))
    want = frames
    if fmt == "asc":  # python-can returns ASC times from the start of measurement
        want = FrameArrays(frames.timestamp_s - R.timestamps_origin(frames), frames.can_id, frames.extended,
                           frames.dlc, frames.data, False)
    assert_same_frames(got, want, 1e-6)


# --------------------------------------------------------------------------------------------------------------
# buses (issue 21): each frame keeps the bus its log names, two buses are never one stream
# --------------------------------------------------------------------------------------------------------------

#: python-can's channel of a frame -> the label the file itself writes: python-can counts ASC and BLF channels from
#: 0 (the files from 1), TRC buses from 1 as the file does, and keeps candump's interface names
PC_TO_LABEL = {".log": str, ".asc": lambda ch: str(ch + 1), ".blf": lambda ch: str(ch + 1), ".trc": str}


@pytest.mark.parametrize("suffix,writer", [(".log", can.CanutilsLogWriter), (".asc", can.ASCWriter),
                                           (".blf", can.BLFWriter), (".trc", can.TRCWriter)])
def test_two_buses_kept_apart_like_python_can(tmp_path, suffix, writer):
    """A log of two buses written by python-can, the same identifiers on both with other data: every frame
    comes back on the bus python-can reads it on, and one bus alone is exactly python-can's frames of it."""
    rng = np.random.default_rng(7)
    path = tmp_path / f"two{suffix}"
    channels = ["can0", "vcan1"] if suffix == ".log" else [0, 1]
    with writer(str(path)) as w:
        for k in range(600):
            ch = channels[int(rng.random() < 0.4)]
            w.on_message_received(can.Message(timestamp=1.7e9 + k * 1e-3, arbitration_id=0x18FEF100 + (k % 3),
                                              is_extended_id=True, data=bytes(rng.integers(0, 256, 8).tolist()),
                                              channel=ch))
    msgs = list(can.LogReader(str(path)))
    got, report = read_log(path, header_utc=suffix in (".trc", ".blf"))
    labels = [PC_TO_LABEL[suffix](m.channel) for m in msgs]
    assert got.bus_of().tolist() == labels
    assert report.buses == {b: labels.count(b) for b in dict.fromkeys(labels)} and len(report.buses) == 2
    assert "buses" in report.summary()
    for label in report.buses:
        mine = [m for m, b in zip(msgs, labels, strict=True) if b == label]
        assert_same_frames(got.on_bus(label), frames_from_messages(mine), 1e-6)
    assert len(got.on_bus("no such bus")) == 0


@pytest.mark.parametrize("fmt", list(SUFFIX))
def test_our_writers_keep_the_buses(tmp_path, fmt):
    """Frames of three buses through our writer and reader: each frame on its bus, labelled as the format
    labels buses (numbers; candump the interface names)."""
    frames = random_frames(900, epoch=True, seed=5)
    rng = np.random.default_rng(2)
    channel = rng.integers(0, 3, len(frames)).astype(np.uint16)
    named = fmt in ("candump", "candump-console")
    buses = ("can0", "can1", "vcan7") if named else ("1", "2", "9")
    three = FrameArrays(frames.timestamp_s, frames.can_id, frames.extended, frames.dlc, frames.data, True,
                        channel=channel, buses=buses)
    got, report = read_log(write_log(tmp_path / f"x{SUFFIX[fmt]}", three), header_utc=True)
    assert got.bus_of().tolist() == three.bus_of().tolist()
    assert set(report.buses) == set(buses)
    for b in buses:
        assert_same_frames(got.on_bus(b), three.on_bus(b), 2e-6)


def test_frame_arrays_concat_matches_buses_by_label():
    a = FrameArrays(np.arange(3.0), np.zeros(3, np.uint32), np.ones(3, bool), np.zeros(3, np.uint8),
                    np.zeros((3, 8), np.uint8), channel=np.array([0, 1, 0], np.uint16), buses=("1", "2"))
    b = FrameArrays(np.arange(2.0), np.zeros(2, np.uint32), np.ones(2, bool), np.zeros(2, np.uint8),
                    np.zeros((2, 8), np.uint8), channel=np.array([0, 1], np.uint16), buses=("2", "3"))
    c = FrameArrays.concat([a, b])
    assert c.bus_of().tolist() == ["1", "2", "1", "2", "3"] and c.buses == ("1", "2", "3")
    with pytest.raises(ValueError):
        FrameArrays(np.arange(1.0), np.zeros(1, np.uint32), np.ones(1, bool), np.zeros(1, np.uint8),
                    np.zeros((1, 8), np.uint8), channel=np.array([2], np.uint16), buses=("1", "2"))


# --------------------------------------------------------------------------------------------------------------
# real CANedge MF4 files (CSS Electronics, MIT licence; see tests/data/can/README.md)
# --------------------------------------------------------------------------------------------------------------

def real_mf4(name: str) -> Path:
    return CAN_DATA / name


def test_real_mf4_asammdf_basics():
    frames, report = read_log(real_mf4("css_asammdf_basics_00000001.MF4"))
    # counts: shared/data/README.md (150,411 frames, 139,136 of them 29-bit)
    assert len(frames) == 150_411 and int(frames.extended.sum()) == 139_136
    assert frames.epoch and report.epoch and report.backwards_timestamps == 0
    # two channel groups (CAN1_Rx_IDE, CAN9_Rx) merged in time order
    assert (np.diff(frames.timestamp_s) >= 0).all()
    assert report.start_time.isoformat() == "2023-11-30T17:02:04+00:00"
    assert 401 < frames.timestamp_s[-1] - frames.timestamp_s[0] < 402  # README: 401.6 s
    ids = frames.can_id[frames.extended].astype(np.int64)
    pgn = np.where((ids >> 16) & 0xFF < 240, (ids >> 8) & 0x3FF00, (ids >> 8) & 0x3FFFF)
    assert {61444, 61443, 61445, 65265} <= set(pgn.tolist())  # EEC1, EEC2, ETC2, CCVS (README)
    chunks = list(iter_log(real_mf4("css_asammdf_basics_00000001.MF4"), chunk_frames=20_000))
    assert max(len(c) for c in chunks) <= 20_000
    assert_same_frames(FrameArrays.concat(chunks), frames, 0)
    # two buses (README): the J1939 frames on CAN1, the logger's 11-bit frames on CAN9, as python-can reads them
    assert report.buses == {"9": 11_275, "1": 139_136}
    assert FrameArrays.concat(chunks).bus_of().tolist() == frames.bus_of().tolist()
    on_1 = frames.on_bus("1")
    assert len(on_1) == 139_136 and on_1.extended.all()
    pc = [m for m in can.MF4Reader(str(real_mf4("css_asammdf_basics_00000001.MF4"))) if m.channel == 1]
    assert_same_frames(on_1, frames_from_messages(pc), 1e-6)


def test_real_mf4_matlab_equals_python_can():
    path = real_mf4("css_matlab_basics_00000012_00000001.MF4")
    frames, report = read_log(path)
    assert len(frames) == 57_849  # shared/data/README.md
    assert report.start_time.utcoffset().total_seconds() == 6 * 3600  # header in UTC+6, epoch time regardless
    msgs = list(can.MF4Reader(str(path)))
    want = frames_from_messages(msgs)
    assert_same_frames(frames, want, 0)
    assert frames.bus_of().tolist() == [str(m.channel) for m in msgs]  # buses 1 and 2
    assert report.buses == {"1": 45_571, "2": 12_278}


# --------------------------------------------------------------------------------------------------------------
# errors, skip-bad, reports
# --------------------------------------------------------------------------------------------------------------

def garble(path: Path, line_no: int, text: bytes) -> None:
    lines = path.read_bytes().split(b"\n")
    lines[line_no - 1] = text
    path.write_bytes(b"\n".join(lines))


def first_frame_line(path: Path, fmt: str) -> int:
    for k, line in enumerate(path.read_bytes().split(b"\n"), start=1):
        text = line.strip()
        if fmt == "asc" and text[:1].isdigit() and b"Start of" not in text:
            return k
        if fmt == "trc" and text and not text.startswith(b";"):
            return k
        if fmt in ("candump", "candump-console") and text:
            return k
    raise AssertionError


GARBLED = {"candump": b"(12.500000) can0 18FEF1ZZ#0011",
           "candump-console": b" (012.500000)  can0  123   [8]  01 02",
           "asc": b"   1.000000 1  18FEF100x       Rx   d 8 FF FF FF",
           "trc": b"     17         1.000 DT  1 18F00503 Rx -"}


@pytest.mark.parametrize("fmt", TEXT)
def test_garbled_line_is_named_and_skipped(tmp_path, fmt):
    frames = random_frames(200)
    path = write_log(tmp_path / f"x{SUFFIX[fmt]}", frames)
    bad_line = first_frame_line(path, fmt) + 36
    garble(path, bad_line, GARBLED[fmt])
    with pytest.raises(InputDataError) as info:
        read_log(path)
    err = info.value
    assert err.line == bad_line and err.path == str(path)
    assert "--skip-bad" in err.hint and f"{path}:{bad_line}:" in str(err)
    got, report = read_log(path, skip_bad=True)
    assert len(got) == 199 and report.bad_lines_skipped == 1 and report.first_bad == bad_line
    keep = np.arange(200) != 36
    assert_same_frames(got, frames.select(keep), 5e-7 + 1e-9)


def test_truncated_last_line(tmp_path):
    path = write_log(tmp_path / "x.asc", random_frames(50))
    raw = path.read_bytes()
    path.write_bytes(raw[:raw.rfind(b"Rx") + 9])  # the last frame cut inside its data bytes, no newline
    with pytest.raises(InputDataError, match="truncated"):
        read_log(path)
    got, report = read_log(path, skip_bad=True)
    assert len(got) == 49 and report.bad_lines_skipped == 1


def test_damaged_blf_names_byte_offset(tmp_path):
    path = write_log(tmp_path / "x.blf", random_frames(6000))
    raw = bytearray(path.read_bytes())
    raw[144 + 40] ^= 0xFF  # inside the compressed data of the first container
    path.write_bytes(bytes(raw))
    with pytest.raises(InputDataError, match="byte offset 144"):
        read_log(path)
    got, report = read_log(path, skip_bad=True)
    assert 0 < len(got) < 6000 and report.bad_lines_skipped >= 1 and report.first_bad == 144
    path.write_bytes(bytes(raw[:len(raw) // 2]))
    with pytest.raises(InputDataError):
        read_log(path)


def test_truncated_gzip(tmp_path):
    path = write_log(tmp_path / "x.log.gz", random_frames(20000, epoch=True))
    raw = path.read_bytes()
    path.write_bytes(raw[:len(raw) // 2])
    with pytest.raises(InputDataError, match="compressed data is damaged or truncated"):
        read_log(path)
    got, report = read_log(path, skip_bad=True)
    assert 0 < len(got) < 20000 and report.bad_lines_skipped >= 1


def test_unknown_suffix_empty_and_frameless_files(tmp_path):
    with pytest.raises(UsageError) as info:
        read_log(tmp_path / "x.csv")
    assert all(name in str(info.value) for name in ("candump", "asc", "blf", "trc", "mf4", ".log.gz"))
    with pytest.raises(UsageError, match="unknown CAN log format"):
        read_log(tmp_path / "x.log", fmt="pcap")
    (tmp_path / "e.log").write_bytes(b"")
    with pytest.raises(InputDataError, match="empty"):
        read_log(tmp_path / "e.log")
    with pytest.raises(InputDataError, match="not found"):
        read_log(tmp_path / "missing.blf")
    (tmp_path / "h.asc").write_text("date Thu Jan 01 12:00:00.000 am 1970\nbase hex  timestamps absolute\n")
    with pytest.raises(InputDataError, match="no CAN data frames"):
        read_log(tmp_path / "h.asc")
    (tmp_path / "n.blf").write_bytes(b"NOT A BLF FILE" * 20)
    with pytest.raises(InputDataError, match="LOGG"):
        read_log(tmp_path / "n.blf")
    (tmp_path / "n.mf4").write_bytes(b"NOT AN MDF FILE" * 20)
    with pytest.raises(InputDataError, match="MDF"):
        read_log(tmp_path / "n.mf4")


@pytest.mark.parametrize("fmt", list(SUFFIX))
def test_backwards_timestamps_are_reported(tmp_path, fmt):
    frames = random_frames(100)
    ts = frames.timestamp_s.copy()
    ts[40] = ts[39] - 0.25  # frame 40 (0-based) steps back by 0.25 s
    frames = FrameArrays(ts, frames.can_id, frames.extended, frames.dlc, frames.data)
    path = write_log(tmp_path / f"x{SUFFIX[fmt]}", frames)
    got, report = read_log(path)
    assert report.backwards_timestamps == 1
    assert report.largest_backwards_s == pytest.approx(0.25, abs=2e-6)
    expected = 40 if fmt in ("blf", "mf4") else first_frame_line(path, fmt) + 40
    assert report.first_backwards == expected
    assert "go backwards" in report.summary()


def test_iter_log_chunks(tmp_path):
    frames = random_frames(1000, epoch=True)
    path = write_log(tmp_path / "x.log", frames)
    report = ReadReport(path=str(path))
    chunks = list(iter_log(path, chunk_frames=97, report=report))
    assert [len(c) for c in chunks] == [97] * 10 + [30]
    assert all(c.epoch for c in chunks) and report.frames == 1000
    assert_same_frames(FrameArrays.concat(chunks), frames, 1e-6)


# --------------------------------------------------------------------------------------------------------------
# format details
# --------------------------------------------------------------------------------------------------------------

def test_candump_log_details(tmp_path):
    path = tmp_path / "x.log"
    path.write_text("(1.000000) can0 123#R\n(1.100000) vcan12 20000080#0000000000000000\n(1.200000) can0 123##1AABB\n"
                    "(1.300000) can1 18FEF100#11.22.33\n(1.400000) can0 1FF#1122334455667788_C\n"
                    "DROPCOUNT: dropped 3 CAN frames on 'can0' socket (total drops 3)\n"
                    "(1.500000) can0 7FF# T\n")
    frames, report = read_log(path)
    assert frames.can_id.tolist() == [0x18FEF100, 0x1FF, 0x7FF] and frames.dlc.tolist() == [3, 8, 0]
    assert (report.remote_frames, report.error_frames, report.fd_frames, report.other_records) == (1, 1, 1, 1)
    assert not frames.epoch
    assert frames.bus_of().tolist() == ["can1", "can0", "can0"]  # vcan12's only frame is an error frame
    # the _C suffix (DLC code 12 of a classic frame) is read as 8 bytes and said so (issue 21: clipped silently)
    assert report.notes == ["1 frame(s) with a data length code of 9 to 15: read as 8 data bytes, which is what "
                            "classic CAN means by them"]


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_a_data_length_code_above_8_is_read_as_8_bytes_with_a_note(tmp_path, suffix):
    """Classic frames with DLC codes 9-15 (python-can writes the code it is given): 8 data bytes, as python-can
    reads them, and a note in the report with their count."""
    path = tmp_path / f"x{suffix}"
    with (can.ASCWriter if suffix == ".asc" else can.BLFWriter)(str(path)) as w:
        for k, dlc in enumerate([8, 12, 15, 3]):
            w.on_message_received(can.Message(timestamp=1.7e9 + k, arbitration_id=0x18FEF100, is_extended_id=True,
                                              dlc=dlc, data=bytes(range(1, 1 + min(dlc, 8))), channel=0))
    frames, report = read_log(path)
    assert frames.dlc.tolist() == [8, 8, 8, 3]
    assert frames.data[1].tolist() == list(range(1, 9))
    assert [len(m.data) for m in can.LogReader(str(path))] == [8, 8, 8, 3]
    assert report.notes == ["2 frame(s) with a data length code of 9 to 15: read as 8 data bytes, which is what "
                            "classic CAN means by them"]


def test_console_sniffing_and_variants(tmp_path):
    text = (" (1436509052.249713)  can0  RX - -  18FEF100   [8]  FF FF 3C 3C FF FF FF FF   '..<<....'\n"
            " (1436509052.249800)  can0  TX B E  123  [12]  01 02 03 04 05 06 07 08 09 0A 0B 0C\n"
            " (1436509052.249900)  can0  RX - -  123   [2]  remote request\n"
            " (1436509052.250000)  can0  RX - -  20000004   [8]  00 04 00 00 00 00 00 00   ERRORFRAME\n"
            "\tcontroller-problem{rx-error-warning}\n"
            " (1436509052.250100)  can0  RX - -  321   [2]  00000001 11111111\n")
    (tmp_path / "c.log").write_text(text)  # console output in a .log file: sniffed
    frames, report = read_log(tmp_path / "c.log")
    assert report.format == "candump-console" and frames.epoch
    assert frames.can_id.tolist() == [0x18FEF100, 0x321] and frames.data[1, :2].tolist() == [1, 255]
    assert (report.fd_frames, report.remote_frames, report.error_frames, report.other_records) == (1, 1, 1, 1)
    (tmp_path / "l.txt").write_text("(1.5) can0 123#01\n")  # -L in a .txt file
    assert read_log(tmp_path / "l.txt")[1].format == "candump"
    (tmp_path / "A.txt").write_text(" (2015-07-10 08:17:32.249713)  can0  123   [1]  01\n")
    with pytest.raises(InputDataError, match="-tA"):
        read_log(tmp_path / "A.txt")


def test_console_without_timestamps(tmp_path):
    path = tmp_path / "plain.txt"
    path.write_text("".join(f"  can0  18FEF1{k:02X}   [2]  01 {k:02X}\n" for k in range(20)))
    with pytest.raises(InputDataError) as info:
        read_log(path)
    assert info.value.line == 1 and "without timestamps" in str(info.value)
    frames, report = read_log(path, untimed_period_s=0.01)
    assert report.timestamps_synthesized and not frames.epoch
    np.testing.assert_allclose(frames.timestamp_s, np.arange(20) * 0.01)  # frame k at k * period, by definition


def test_asc_canoe_dec_relative_fd(tmp_path):
    canoe = ("date Thu Nov 30 05:02:04.500 pm 2023\nbase hex  timestamps absolute\ninternal events logged\n"
             "// version 13.0.0\nBegin Triggerblock Thu Nov 30 05:02:04.500 pm 2023\n"
             "   0.000000 Start of measurement\n"
             "   0.010000 1  18FEF100x       Rx   d 8 FF FF 3C 3C FF FF FF FF  Length = 272000 BitCount = 140 ID = "
             "419361024x\n"
             "   0.011000 1  Statistic: D 0 R 0 XD 0 XR 0 E 0 O 0 B 0.00%\n"
             "   0.012000 2  123             Tx   r\n   0.013000 1  ErrorFrame\n"
             "   0.014000 CANFD   1 Rx        1A3  Msg1                            0 0 2  2 11 22   130000  120"
             "        0  0 0 0 0 0\n"
             "   0.015000 CANFD   1 Rx        1A4                                   1 0 9 12 01 02 03 04 05 06 07 08"
             " 09 0A 0B 0C   130000  120     1000  0 0 0 0 0\n"
             "End TriggerBlock\n")
    (tmp_path / "c.asc").write_text(canoe)
    frames, report = read_log(tmp_path / "c.asc")
    assert frames.can_id.tolist() == [0x18FEF100, 0x1A3] and frames.dlc.tolist() == [8, 2]
    np.testing.assert_allclose(frames.timestamp_s, [0.010, 0.014], atol=1e-12)
    assert (report.other_records, report.remote_frames, report.error_frames, report.fd_frames) == (2, 1, 1, 1)
    assert report.start_time.isoformat() == "2023-11-30T17:02:04.500000"
    epoch, _ = read_log(tmp_path / "c.asc", header_utc=True)
    assert epoch.epoch and epoch.timestamp_s[0] == pytest.approx(1701363724.51, abs=1e-6)
    dec = ("base dec  timestamps relative\n   0.5 1  419361024x  Rx   d 2 255 1\n   0.25 1  Statistic: x\n"
           "   0.25 1  291  Rx   d 1 7\n")
    (tmp_path / "d.asc").write_text(dec)
    frames, _ = read_log(tmp_path / "d.asc")
    assert frames.can_id.tolist() == [0x18FEF100, 291] and frames.data[0, :2].tolist() == [255, 1]
    np.testing.assert_allclose(frames.timestamp_s, [0.5, 1.0])  # relative: sums of the steps of all events


def test_trc_versions(tmp_path):
    v11 = (";$FILEVERSION=1.1\n;$STARTTIME=43549.8675083681\n;\n"
           "     1)      1841.0  Rx         0001  8  00 01 02 03 04 05 06 07\n"
           "     2)      1842.5  Rx     18EFC8E3  2  AA BB\n     3)      1843.0  Warng  FFFFFFFF  4  00 00 00 08\n"
           "     4)      1844.1  Rx         0300  1  RTR\n")
    (tmp_path / "a.trc").write_text(v11)
    frames, report = read_log(tmp_path / "a.trc")
    assert frames.can_id.tolist() == [1, 0x18EFC8E3] and frames.extended.tolist() == [False, True]
    np.testing.assert_allclose(frames.timestamp_s, [1.841, 1.8425], atol=1e-12)
    assert report.remote_frames == 1 and report.other_records == 1
    assert report.start_time.strftime("%Y-%m-%d %H:%M") == "2019-03-25 20:49"
    v20 = (";$FILEVERSION=2.0\n;$STARTTIME=43549.8675083681\n;$COLUMNS=N,O,T,I,d,l,D\n"
           "      1        17.535 DT     0300 Rx 8    00 01 02 03 04 05 06 07\n"
           "      2        17.600 FD     0301 Rx 12   00 01 02 03 04 05 06 07 08 09 0A 0B\n"
           "      3        17.700 ER          Rx 5    01 00 08 00 00\n"
           "      4        17.800 ST          Rx 00000004\n")
    (tmp_path / "b.trc").write_text(v20)
    frames, report = read_log(tmp_path / "b.trc")
    assert frames.can_id.tolist() == [0x300] and (report.fd_frames, report.error_frames, report.other_records) == (
        1, 1, 1)
    v10 = "     1)      1841  0001  8  00 00 00 00 00 00 00 00\n     2)      1842  18EFC8E3  1  07\n"
    (tmp_path / "c.trc").write_text(v10)
    frames, _ = read_log(tmp_path / "c.trc")
    assert frames.can_id.tolist() == [1, 0x18EFC8E3]


def test_epoch_heuristic(tmp_path):
    (tmp_path / "a.log").write_text("(99999999.000000) can0 123#01\n(100000001.000000) can0 123#01\n")
    assert not read_log(tmp_path / "a.log")[0].epoch  # decided by the first frame: 99,999,999 s < 1e8 s
    (tmp_path / "b.log").write_text("(100000001.000000) can0 123#01\n")
    assert read_log(tmp_path / "b.log")[0].epoch


# --------------------------------------------------------------------------------------------------------------
# bulk path equals per-line path; damaged input never escapes as another exception
# --------------------------------------------------------------------------------------------------------------

def mutated(raw: bytes, seed: int, n: int = 30) -> bytes:
    rng = np.random.default_rng(seed)
    b = bytearray(raw)
    for pos in rng.integers(0, len(b), n).tolist():
        b[pos] = int(rng.choice(list(b" 0189AFx#.()[]\n-R")))
    return bytes(b)


@pytest.mark.parametrize("fmt", TEXT)
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_bulk_path_equals_per_line_path(tmp_path, monkeypatch, fmt, seed):
    path = write_log(tmp_path / f"x{SUFFIX[fmt]}", random_frames(600, epoch=seed == 2, seed=seed))
    path.write_bytes(mutated(path.read_bytes(), seed))
    fast, fast_rep = read_log(path, skip_bad=True)
    monkeypatch.setattr(TX, "MIN_BULK_LINES", 10 ** 9)  # every line through the per-line parser
    slow, slow_rep = read_log(path, skip_bad=True)
    assert_same_frames(fast, slow, 0)
    assert fast_rep == slow_rep


_SEEDS: dict[str, bytes] = {}


def seed_file(fmt: str) -> bytes:
    if fmt not in _SEEDS:
        with tempfile.TemporaryDirectory() as tmp:
            path = write_log(Path(tmp) / f"s{SUFFIX[fmt]}", random_frames(60, epoch=True, seed=7))
            _SEEDS[fmt] = path.read_bytes()
    return _SEEDS[fmt]


damage = st.one_of(
    st.tuples(st.just("truncate"), st.floats(0, 1)),
    st.tuples(st.just("mutate"), st.lists(st.tuples(st.floats(0, 1), st.integers(0, 255)), min_size=1, max_size=12)),
)


FUZZ_EXAMPLES = int(os.environ.get("FMTVPROC_FUZZ_EXAMPLES", "40"))  # raise it locally to search harder


@pytest.mark.parametrize("fmt", list(SUFFIX))
@settings(max_examples=FUZZ_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(change=damage)
def test_damaged_logs_give_frames_or_input_data_error(fmt, change):
    raw = bytearray(seed_file(fmt))
    kind, arg = change
    if kind == "truncate":
        raw = raw[:int(arg * len(raw))]
    else:
        for where, value in arg:
            raw[min(int(where * len(raw)), len(raw) - 1)] = value
    fd, name = tempfile.mkstemp(suffix=SUFFIX[fmt])
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(raw)
        for skip_bad in (False, True):
            try:
                frames, report = read_log(name, skip_bad=skip_bad)
            except InputDataError:
                continue
            assert isinstance(frames, FrameArrays) and len(frames) == report.frames > 0
            assert frames.data.shape == (len(frames), 8) and int(frames.dlc.max()) <= 8
    finally:
        os.unlink(name)
