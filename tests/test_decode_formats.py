"""For each CAN log format, what our readers and bulk decoder return equals a cantools per-frame reference decode
of the same frames (issue: "For each format, decoded values equal a cantools per-frame reference decode").

The frames are a minute of the emulator's bus; each format writes and reads them back; the reference decodes the
original frames one by one with cantools ``Message.decode`` and applies the J1939 ranges of docs/contract.md §3."""

from __future__ import annotations

import math
from pathlib import Path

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


# --------------------------------------------------------------------------------------------------------------
# two buses (issue 21): one bus is decoded, never the two merged
# --------------------------------------------------------------------------------------------------------------

def _two_buses(frames, trailer_pgns: bool):
    """The truck's frames on bus 1 and a second bus 2 beside them, 0.3 ms later: the same J1939 messages with
    other bytes (a trailer bus carrying EEC1/CCVS of its own), or only 11-bit frames (a body bus)."""
    from fmtvproc.canlog.frames import FrameArrays

    n = len(frames)
    if trailer_pgns:
        other = FrameArrays(frames.timestamp_s + 3e-4, frames.can_id, frames.extended, frames.dlc,
                            frames.data ^ np.uint8(0x5A), frames.epoch)
    else:
        other = FrameArrays(frames.timestamp_s + 3e-4, np.full(n, 0x123, np.uint32), np.zeros(n, bool),
                            np.full(n, 8, np.uint8), np.zeros((n, 8), np.uint8), frames.epoch)
    both = FrameArrays.concat([FrameArrays(f.timestamp_s, f.can_id, f.extended, f.dlc, f.data, f.epoch, buses=(b,))
                               for f, b in ((frames, "1"), (other, "2"))])
    return both.select(np.argsort(both.timestamp_s, kind="stable"))


def _table(path, db, bus=None):
    from fmtvproc.canlog.read import ReadReport
    from fmtvproc.config import load_engine
    from fmtvproc.decode.stage import table_from_decoded
    from fmtvproc.decode.stream import StreamCounts, decoded_chunks

    counts = StreamCounts(ReadReport(path=str(path)))
    res = table_from_decoded(decoded_chunks(path, db, chunk_frames=5_001, counts=counts, bus=bus),
                             start_epoch_s=None, lapdaq=None, engine=load_engine("cat_c7"), lap_length_m=1.0)
    return res.table, counts


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".mf4"])
def test_two_buses_decode_the_named_bus_or_the_only_one_with_the_dbc(frames, db, tmp_path, suffix):
    """A log of two buses: the 10 Hz table of bus 1 is the table of bus 1's frames alone, whichever bus the
    other frames are on; two buses with the DBC's messages are refused unless one is named."""
    from fmtvproc.canlog.frames import FrameArrays
    from fmtvproc.errors import InputDataError

    alone = write_log(tmp_path / f"alone{suffix}", FrameArrays(frames.timestamp_s, frames.can_id, frames.extended,
                                                                frames.dlc, frames.data, frames.epoch, buses=("1",)))
    want, _ = _table(alone, db)
    body = write_log(tmp_path / f"body{suffix}", _two_buses(frames, trailer_pgns=False))
    got, counts = _table(body, db)  # the body bus has none of the DBC's messages: bus 1 is the one
    assert counts.bus == "1" and counts.frames == len(frames) and not counts.other_bus_frames
    pd_equal(got, want)
    trailer = write_log(tmp_path / f"trailer{suffix}", _two_buses(frames, trailer_pgns=True))
    with pytest.raises(InputDataError, match="2 buses carry the database's messages") as err:
        _table(trailer, db)
    assert "--bus" in str(err.value.hint)
    got, counts = _table(trailer, db, bus="1")
    pd_equal(got, want)
    other, counts = _table(trailer, db, bus="2")
    assert counts.bus == "2" and not np.allclose(other["vehicle_speed_kph"], want["vehicle_speed_kph"],
                                                 equal_nan=True)
    with pytest.raises(InputDataError, match="no frames on bus '7'"):
        _table(trailer, db, bus="7")


def pd_equal(got, want):
    assert list(got.columns) == list(want.columns) and len(got) == len(want)
    for column in want.columns:
        np.testing.assert_allclose(got[column], want[column], rtol=0, atol=1e-9, err_msg=column)


def test_the_cli_names_the_buses_and_decodes_the_one_asked(frames, tmp_path, capsys):
    """`decode LOG --dbc X` on a two-bus log whose buses both carry the DBC's messages exits 2 with one line
    naming both and the option; with --bus it decodes that bus and records it in the table's metadata."""
    from fmtvproc import artifacts
    from fmtvproc.cli.main import run

    log = write_log(tmp_path / "two.asc", _two_buses(frames, trailer_pgns=True))
    out = tmp_path / "out"
    capsys.readouterr()
    assert run(["decode", str(log), "--dbc", "fmtv_j1939", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bus 1" in err[0] and "bus 2" in err[0] and "--bus" in err[0]
    assert not (out / "decoded" / "two.parquet").exists()
    assert run(["decode", str(log), "--dbc", "fmtv_j1939", "--out", str(out), "--bus", "2"]) == 0
    art = artifacts.read_table(out / "decoded" / "two.parquet")
    assert art.meta["bus"] == "2" and art.meta["read"]["buses"] == {"1": len(frames), "2": len(frames)}


# --------------------------------------------------------------------------------------------------------------
# channel maps (issue 21): a truck without CCVS decoded by config alone
# --------------------------------------------------------------------------------------------------------------

#: [km/h per output-shaft rpm] of the study truck: 2π × 0.574 m (study §5.2.2 rolling radius) / 60 s/min × 3.6
#: km/h per m/s / (1.2 × 0.84 × 3.9 × 2.0 = 7.8624, the transfer cases, final drive and wheel ends of §5.2.2, §7.3)
KPH_PER_SHAFT_RPM = 2 * math.pi * 0.574 / 60.0 * 3.6 / (1.2 * 0.84 * 3.9 * 2.0)

NO_CCVS_MAP = f'''name = "no_ccvs"
description = "a truck that does not broadcast CCVS: its speed from the transmission's output shaft"
source = "docs/contract.md §3; the scale from study §5.2.2 and §7.3"

[[vehicle_speed_kph]]
pgn = 65265
spn = 84

[[vehicle_speed_kph]]
pgn = 61442
spn = 191
scale = {{ value = {KPH_PER_SHAFT_RPM!r}, source = "2 pi r / 60 x 3.6 / axle ratio 7.8624 (study §5.2.2, §7.3)" }}

''' + "".join(f"\n[[{c.column}]]\npgn = {c.pgn}\nspn = {c.spn}\n" for c in j1939.CANONICAL_SIGNALS
              if c.column != "vehicle_speed_kph")  # the rest as the study truck's map has it


def test_a_truck_without_ccvs_decodes_by_its_channel_map(tmp_path, capsys):
    """The emulator's bus without its CCVS frames: the default map stops (exit 2, naming where it looked); a map
    whose speed falls back to ETC1's output shaft speed (SPN 191) scaled by the study truck's driveline gives the
    speed that the same log's CCVS gives, and every other channel as the default map does. Tolerances: CCVS is
    1/256 km/h at 10 Hz and ETC1 0.125 rpm (0.0034 km/h) at 100 Hz, both sampled off the emulator's 10 Hz trace,
    so the median differs by the resolution and the largest by a 10 ms broadcast offset at the truck's peak acceleration
    (about 1 m/s²: 0.04 km/h; 0.15 allowed)."""
    from fmtvproc import artifacts
    from fmtvproc.cli.main import run

    rec = C.build_campaign(5, tests=["021909_0001"])[1][0]
    f = rec.frames.select(rec.frames.timestamp_s < rec.frames.timestamp_s[0] + 300.0)
    pgn = j1939.pgn_of(f.can_id)[0]
    first = int(np.argmax(pgn != 65265))  # both logs start with the same frame: the same 10 Hz grid
    f, pgn = f.select(slice(first, None)), pgn[first:]
    full = write_log(tmp_path / "full.log", f)
    bare = write_log(tmp_path / "bare.log", f.select(pgn != 65265))
    (tmp_path / "no_ccvs.toml").write_text(NO_CCVS_MAP)
    capsys.readouterr()
    assert run(["decode", str(bare), "--dbc", "fmtv_j1939", "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert "no frame carries vehicle_speed_kph (PGN 65265 SPN 84, channel map fmtv_m1078)" in err and \
        "--channels" in err
    assert run(["decode", str(full), "--dbc", "fmtv_j1939", "--out", str(tmp_path / "b")]) == 0
    assert run(["decode", str(bare), "--dbc", "fmtv_j1939", "--out", str(tmp_path / "c"),
                "--channels", str(tmp_path / "no_ccvs.toml")]) == 0
    want = artifacts.read_table(tmp_path / "b" / "decoded" / "full.parquet").table
    got = artifacts.read_table(tmp_path / "c" / "decoded" / "bare.parquet")
    assert sorted(got.table.columns) == sorted(want.columns)
    assert got.meta["sources"]["vehicle_speed_kph"]["spn"] == 191
    assert "channel map" in got.meta["sources"]["vehicle_speed_kph"]["chosen_by"]
    n = min(len(want), len(got.table))
    diff = np.abs(got.table["vehicle_speed_kph"].to_numpy()[:n] - want["vehicle_speed_kph"].to_numpy()[:n])
    assert np.isfinite(diff).sum() > 0.9 * n and float(np.nanmax(want["vehicle_speed_kph"])) > 60.0
    assert np.nanmedian(diff) <= 0.005 and np.nanmax(diff) <= 0.15
    for column in want.columns.drop("vehicle_speed_kph"):
        np.testing.assert_array_equal(got.table[column].to_numpy()[:n], want[column].to_numpy()[:n], column)


def test_a_channel_maps_source_address_takes_that_sender_only(frames, db):
    """LFE sent by the engine (0x00) and by a second controller (0x01, other bytes, twice as often): the automatic
    choice takes the one with more valid samples; a map that names 0x00 takes the engine's; one PGN asked from two
    senders is refused."""
    from fmtvproc.canlog.frames import FrameArrays
    from fmtvproc.config.channels import ChannelMap, ChannelSource
    from fmtvproc.decode import channel_map as CM
    from fmtvproc.errors import ConfigError

    pgn = j1939.pgn_of(frames.can_id)[0]
    lfe = frames.select(pgn == 65266)
    other = [FrameArrays(lfe.timestamp_s + dt, (lfe.can_id & ~np.uint32(0xFF)) | np.uint32(0x01), lfe.extended,
                         lfe.dlc, lfe.data ^ np.uint8(0x0F), lfe.epoch) for dt in (1e-3, 2e-3)]
    both = FrameArrays.concat([frames, *other])
    both = both.select(np.argsort(both.timestamp_s, kind="stable"))

    def fuel(sources):
        cmap = ChannelMap("t", "t", {"fuel_rate_lph": sources}, {}, None)
        return CM.apply(j1939.decode(both, db, source_address=CM.plan(db, cmap).source_addresses or None),
                        CM.plan(db, cmap))["fuel_rate_lph"]

    assert fuel((ChannelSource(65266, 183, None),)).source_address == 0x01
    engine = fuel((ChannelSource(65266, 183, None, source_address=0x00),))
    assert engine.source_address == 0x00
    ref_values, ref_sources, _ = reference(frames, db, "fuel_rate_lph")
    np.testing.assert_array_equal(engine.values, ref_values[ref_sources == 0x00])
    two = ChannelMap("t", "t", {"fuel_rate_lph": (ChannelSource(65266, 183, None, source_address=0),),
                                "engine_speed_rpm": (ChannelSource(65266, 183, None, source_address=1),)}, {}, None)
    with pytest.raises(ConfigError, match="two source addresses"):
        CM.plan(db, two)


def test_a_real_two_bus_recording_decodes_its_j1939_bus(tmp_path, capsys):
    """The CANedge recording of CSS Electronics (tests/data/can, MIT): J1939 on CAN1, the logger's 11-bit frames on
    CAN9 (shared/data/README.md counts). The decode takes bus 1, the only one with the DBC's messages, says so,
    and keeps the bus and the frames per bus in the table's metadata."""
    from conftest import CAN_DATA

    from fmtvproc import artifacts
    from fmtvproc.cli.main import run

    capsys.readouterr()
    assert run(["decode", str(CAN_DATA / "css_asammdf_basics_00000001.MF4"), "--dbc",
                str(CAN_DATA / "CSS-Electronics-SAE-J1939-DEMO.dbc"), "--out", str(tmp_path)]) == 0
    assert "decoded bus '1' of the log's buses ('9' 11,275 frames, '1' 139,136 frames)" in capsys.readouterr().err
    art = artifacts.read_table(tmp_path / "decoded" / "css_asammdf_basics_00000001.parquet")
    assert art.meta["bus"] == "1" and art.meta["read"]["buses"] == {"9": 11_275, "1": 139_136}
    # cantools reads 0 rpm and 0 km/h in every one of the recording's 3993 EEC1 and CCVS1 frames (a truck at rest)
    speed = art.table["engine_speed_rpm"].to_numpy()
    assert np.isfinite(speed).sum() > 3900 and np.nanmax(np.abs(speed)) == 0.0


def test_the_study_trucks_map_changes_no_byte_of_the_decode(db, tmp_path):
    """The channel map fmtv_m1078 over the sample's test 021909_0001 gives the table and metadata of the
    database's own §3 mapping (the decode before channel maps), value for value and bit for bit."""
    from fmtvproc.canlog.read import ReadReport
    from fmtvproc.config import load_engine
    from fmtvproc.config.channels import load_channel_map
    from fmtvproc.decode import channel_map as CM
    from fmtvproc.decode.stage import table_from_decoded
    from fmtvproc.decode.stream import StreamCounts, decoded_chunks

    path = Path(__file__).resolve().parents[1] / "sample_logs" / "fmtv_m1078_2009" / "021909_0001.log.gz"
    plan = CM.plan(db, load_channel_map("fmtv_m1078"))
    assert not plan.notes and not plan.source_addresses

    def table(channels):
        counts = StreamCounts(ReadReport(path=str(path)))
        return table_from_decoded(decoded_chunks(path, db, counts=counts, channels=channels), start_epoch_s=None,
                                  lapdaq=None, engine=load_engine("cat_c7"), lap_length_m=1.0)

    mapped, own = table(plan), table(None)
    assert list(mapped.table.columns) == list(own.table.columns)
    for column in own.table.columns:
        np.testing.assert_array_equal(mapped.table[column].to_numpy().view(np.uint64)
                                      if mapped.table[column].dtype == np.float64 else mapped.table[column],
                                      own.table[column].to_numpy().view(np.uint64)
                                      if own.table[column].dtype == np.float64 else own.table[column], column)
    assert mapped.meta == own.meta
