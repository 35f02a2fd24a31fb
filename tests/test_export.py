"""Every signal of a DBC to a table per message (`decode FILE --dbc X --all-signals`, fmtvproc.decode.export,
issue 21), checked against cantools decoding each frame on its own: on real CANedge J1939 recordings published by
CSS Electronics (tests/data/can, MIT) and on random frames of a DBC of 11- and 29-bit messages that are not
J1939 (Motorola and Intel order, signed, float, multiplexed, value tables, short frames)."""

from __future__ import annotations

import math
from pathlib import Path

import cantools
import numpy as np
import pandas as pd
import pytest
from conftest import CAN_DATA

from fmtvproc import artifacts
from fmtvproc.canlog.frames import FrameArrays
from fmtvproc.canlog.read import read_log, write_log
from fmtvproc.cli.main import run
from fmtvproc.decode import export as X

CSS_DBC = CAN_DATA / "CSS-Electronics-SAE-J1939-DEMO.dbc"
CSS_LOGS = sorted(CAN_DATA.glob("*.MF4"))

#: a non-J1939 database: 11-bit Motorola, signed and float signals, a multiplexed message, value tables, and a
#: 29-bit message that is not J1939 (no protocol attribute: matched by its exact id)
PLAIN_DBC = '''VERSION ""
NS_ :
BS_:
BU_: ECU
BO_ 291 Body: 8 ECU
 SG_ DoorState : 0|2@1+ (1,0) [0|3] "" ECU
 SG_ Temp : 15|12@0- (0.1,-20) [-220|200] "degC" ECU
 SG_ Level : 16|4@1+ (2,1) [1|31] "%" ECU
 SG_ Pressure : 39|16@0+ (0.01,0) [0|655.35] "bar" ECU
BO_ 1024 Mux: 8 ECU
 SG_ Page M : 0|8@1+ (1,0) [0|255] "" ECU
 SG_ A m1 : 8|16@1- (0.5,0) [-16384|16383] "V" ECU
 SG_ B m2 : 8|32@1+ (1,0) [0|0] "" ECU
 SG_ C m2 : 40|8@1+ (1,-40) [-40|215] "degC" ECU
BO_ 2566848000 Wide: 8 ECU
 SG_ Speed : 0|32@1- (0.001,0) [0|0] "m/s" ECU
 SG_ Ratio : 32|32@1+ (1,0) [0|0] "" ECU
SIG_VALTYPE_ 2566848000 Ratio : 1;
VAL_ 291 DoorState 0 "closed" 1 "open" 2 "ajar" 3 "error" ;
'''


def _plain_db(tmp_path: Path) -> Path:
    path = tmp_path / "plain.dbc"
    path.write_text(PLAIN_DBC)
    return path


def _random_frames(db, n: int, seed: int) -> FrameArrays:
    """Frames of every message of ``db`` with random payloads and data lengths, and frames of other ids."""
    rng = np.random.default_rng(seed)
    ids = [(m.frame_id, m.is_extended_frame) for m in db.messages] + [(0x7FF, False), (0x18FEF100, True)]
    pick = rng.integers(0, len(ids), n)
    can_id = np.array([ids[k][0] for k in pick], np.uint32)
    extended = np.array([ids[k][1] for k in pick], bool)
    dlc = np.where(rng.random(n) < 0.1, rng.integers(0, 8, n), 8).astype(np.uint8)
    data = rng.integers(0, 256, (n, 8), dtype=np.uint8)
    data[np.arange(8)[None, :] >= dlc[:, None]] = 0
    return FrameArrays(np.cumsum(rng.random(n) * 0.01), can_id, extended, dlc, data)


def _cantools_rows(db, frames: FrameArrays, message, *, by_pgn: bool) -> list[dict]:
    """cantools' decode of each frame of ``message`` (raw numbers, no value-table names); by PGN for J1939."""
    from fmtvproc.j1939 import pgn_of

    out = []
    want = pgn_of(message.frame_id)[0] if by_pgn else None
    for i in range(len(frames)):
        ext = bool(frames.extended[i])
        cid = int(frames.can_id[i])
        if by_pgn:
            if not ext or pgn_of(cid)[0] != want:
                continue
        elif ext != message.is_extended_frame or cid != message.frame_id:
            continue
        data = bytes(frames.data[i, :frames.dlc[i]])
        try:
            out.append(message.decode(data, decode_choices=False, scaling=True, allow_truncated=True,
                                      allow_excess=True))
        except cantools.database.errors.DecodeError:  # a page the DBC does not define: only the page itself,
            out.append({"Page": data[0]} if data else {})  # an unsigned byte 0 (the test DBC's Mux message)
    return out


def _compare(ours: dict, theirs: list[dict], message, *, j1939: bool) -> int:
    """Every sample equal to cantools' (to 1e-12 relative), missing exactly where cantools gives no value or,
    for J1939 unsigned signals, where the raw value is in the J1939 error / not-available / indicator ranges."""
    n_checked = 0
    assert len(ours[X.TIME]) == len(theirs)
    for sig in message.signals:
        mine = ours[sig.name]
        for k, row in enumerate(theirs):
            if sig.name not in row:
                assert math.isnan(mine[k]), (sig.name, k)
                continue
            value = float(row[sig.name])
            if j1939 and not sig.is_signed and not sig.is_float:
                raw = round((value - sig.offset) / sig.scale)
                top = raw >> (sig.length - 8) if sig.length >= 8 else raw
                flagged = top >= 0xFB if sig.length >= 8 else (sig.length >= 2 and raw >= (1 << sig.length) - 2)
                if flagged:
                    assert math.isnan(mine[k]), (sig.name, k, raw)
                    continue
            if math.isnan(value):  # random float bits: a NaN pattern is a value like any other
                assert math.isnan(mine[k]), (sig.name, k)
            else:
                assert mine[k] == pytest.approx(value, rel=1e-12, abs=1e-12), (sig.name, k)
            n_checked += 1
    return n_checked


@pytest.mark.parametrize("log", CSS_LOGS, ids=[p.name for p in CSS_LOGS])
def test_real_j1939_recordings_decode_as_cantools_does(log):
    """Every frame of the DBC's PGNs, from every source address: the same values as cantools (which matches one
    exact id, so here each frame is decoded with its message), the J1939 ranges as missing."""
    db = cantools.database.load_file(str(CSS_DBC))
    frames, _ = read_log(log)
    specs = X.message_specs(db)
    assert all(s.j1939 for s in specs)
    got = X.decode_all(frames, specs)
    assert set(got) == {m.name for m in db.messages}  # both messages are in both recordings
    checked = 0
    for message in db.messages:
        checked += _compare(got[message.name], _cantools_rows(db, frames, message, by_pgn=True), message, j1939=True)
        assert X.SOURCE in got[message.name]
    assert checked > 1000


def test_a_plain_database_decodes_as_cantools_does(tmp_path):
    """Random frames of every message (and of ids the DBC lacks): exact ids, Motorola and Intel, signed, float,
    multiplexed signals missing where their page does not select them, short frames missing what they lack,
    and no J1939 range rule (a plain DBC's 0xFF is a value)."""
    db = cantools.database.load_file(str(_plain_db(tmp_path)))
    frames = _random_frames(db, 8000, seed=3)
    specs = X.message_specs(db)
    assert not any(s.j1939 for s in specs)
    got = X.decode_all(frames, specs)
    checked = 0
    for message in db.messages:
        checked += _compare(got[message.name], _cantools_rows(db, frames, message, by_pgn=False), message,
                            j1939=False)
        assert X.SOURCE not in got[message.name]
    assert checked > 10_000
    body = next(s for s in specs if s.name == "Body")
    assert body.choices["DoorState"] == {0: "closed", 1: "open", 2: "ajar", 3: "error"}
    assert body.units["Temp"] == "degC"


def test_the_cli_writes_a_table_per_message_with_units_and_choices(tmp_path, capsys):
    """`decode LOG --dbc X --all-signals`: one Parquet table per message found, units and value tables in its
    metadata, the same values as the pure decode; a second export of a log without one of the messages removes
    that message's old table."""
    dbc = _plain_db(tmp_path)
    db = cantools.database.load_file(str(dbc))
    frames = _random_frames(db, 3000, seed=5)
    log = write_log(tmp_path / "bus.log", frames)
    out = tmp_path / "out"
    assert run(["decode", str(log), "--dbc", str(dbc), "--all-signals", "--out", str(out)]) == 0
    folder = out / "signals" / "bus"
    assert sorted(p.name for p in folder.glob("*.parquet")) == ["Body.parquet", "Mux.parquet", "Wide.parquet"]
    art = artifacts.read_table(folder / "Body.parquet", schema="signals")
    assert art.units["Temp"] == "degC" and art.units["time_s"] == "s"
    assert art.meta["choices"]["DoorState"] == {"0": "closed", "1": "open", "2": "ajar", "3": "error"}
    assert art.meta["frame_id"] == 291 and art.meta["j1939"] is False
    frames_back, _ = read_log(log)
    want = X.decode_message(frames_back, next(s for s in X.message_specs(db) if s.name == "Body"))
    pd.testing.assert_frame_equal(art.table[["time_s", "Temp", "Pressure"]],
                                  pd.DataFrame({k: want[k] for k in ("time_s", "Temp", "Pressure")}))
    body_only = frames.select(frames.can_id == 291)
    write_log(tmp_path / "bus.log", body_only)
    capsys.readouterr()
    assert run(["--json", "decode", str(log), "--dbc", str(dbc), "--all-signals", "--out", str(out)]) == 0
    assert sorted(p.name for p in folder.glob("*.parquet")) == ["Body.parquet"]


def test_the_export_decodes_each_bus_alone(tmp_path):
    """A two-bus log with the same messages on both (python-can's ASC writer, channels 0 and 1 = ASC channels 1
    and 2): each table's rows carry their bus, each bus's rows are the decode of that bus's frames alone, and
    --bus keeps one bus; a bus the log lacks is refused."""
    import can

    dbc = _plain_db(tmp_path)
    db = cantools.database.load_file(str(dbc))
    frames = _random_frames(db, 2000, seed=8)
    rng = np.random.default_rng(1)
    on = rng.integers(0, 2, len(frames))
    log = tmp_path / "two.asc"
    with can.ASCWriter(str(log)) as w:
        for t, i, x, d, row, ch in zip(frames.timestamp_s, frames.can_id, frames.extended, frames.dlc, frames.data,
                                       on, strict=True):
            w.on_message_received(can.Message(timestamp=1.7e9 + float(t), arbitration_id=int(i),
                                              is_extended_id=bool(x), dlc=int(d), data=bytes(row[:d]),
                                              channel=int(ch)))
    out = tmp_path / "out"
    assert run(["decode", str(log), "--dbc", str(dbc), "--all-signals", "--out", str(out)]) == 0
    back, _ = read_log(log)
    spec = next(s for s in X.message_specs(db) if s.name == "Body")
    table = artifacts.read_table(out / "signals" / "two" / "Body.parquet", schema="signals").table
    assert set(table["bus"].astype(str)) == {"1", "2"}
    for bus in ("1", "2"):
        want = X.decode_message(back.on_bus(bus), spec)
        mine = table[table["bus"].astype(str) == bus]
        assert len(mine) == len(want["time_s"]) > 100
        np.testing.assert_array_equal(mine["Temp"].to_numpy(), want["Temp"])
        np.testing.assert_array_equal(mine["time_s"].to_numpy(), want["time_s"])
    assert run(["decode", str(log), "--dbc", str(dbc), "--all-signals", "--out", str(out), "--bus", "2"]) == 0
    only = artifacts.read_table(out / "signals" / "two" / "Body.parquet", schema="signals").table
    assert set(only["bus"].astype(str)) == {"2"} and len(only) == int((table["bus"].astype(str) == "2").sum())
    assert run(["decode", str(log), "--dbc", str(dbc), "--all-signals", "--out", str(out), "--bus", "3"]) == 2


def test_candump_without_timestamps_decodes_with_a_given_period(tmp_path, capsys):
    """candump console output recorded without -t: refused with a hint naming the option, and numbered with
    --untimed-period-s when given (issue 21: the reader could, the CLI had no option)."""
    dbc = _plain_db(tmp_path)
    log = tmp_path / "untimed.txt"
    log.write_text("  can0  123   [8]  01 02 03 04 05 06 07 08\n  can0  123   [8]  01 02 03 04 05 06 07 09\n"
                   "  can0  123   [8]  01 02 03 04 05 06 07 0A\n")
    assert run(["decode", str(log), "--dbc", str(dbc), "--all-signals", "--out", str(tmp_path / "o")]) == 2
    assert "--untimed-period-s" in capsys.readouterr().err
    assert run(["decode", str(log), "--dbc", str(dbc), "--all-signals", "--out", str(tmp_path / "o"),
                "--untimed-period-s", "0.02"]) == 0
    t = artifacts.read_table(tmp_path / "o" / "signals" / "untimed" / "Body.parquet").table
    assert t["time_s"].tolist() == pytest.approx([0.0, 0.02, 0.04]) and len(t) == 3


def _tp_id(pgn: int, source: int) -> int:
    """A TP.CM / TP.DT frame id (PDU1, to the global address 0xFF), priority 7."""
    return (7 << 26) | ((pgn >> 8) << 16) | (0xFF << 8) | source


def test_a_multi_packet_message_is_reassembled_and_decoded_as_cantools_decodes_its_bytes():
    """Issue 21: the export skipped a J1939 message longer than a frame (EC1, 39 bytes, sent with TP.BAM). Two
    sources send EC1 with random bytes, interleaved with each other and with EEC1 frames; one session of a third
    source loses a packet. Each reassembled message is one row at its last packet's time, with its source, and
    decodes as cantools decodes the same 39 bytes; the broken session gives no row."""
    db = cantools.database.load_file(str(Path(__file__).resolve().parents[1] / "configs" / "dbc" / "fmtv_j1939.dbc"))
    ec1 = db.get_message_by_name("EC1")
    rng = np.random.default_rng(21)
    rows, sent = [], []
    t = 0.0
    for k in range(6):
        sources = [(0x00, None), (0x17, None)] + ([(0x21, 3)] if k == 2 else [])  # 0x21 drops its 3rd packet
        sessions = []
        for source, drop in sources:
            payload = bytes(rng.integers(0, 256, 39, dtype=np.uint8))
            cm = [32, 39, 0, 6, 0xFF, 0xE3, 0xFE, 0x00]  # TP.CM_BAM: 39 bytes, 6 packets, PGN 65251
            packets = [(_tp_id(60416, source), cm)]
            padded = payload + b"\xff" * 3
            packets += [(_tp_id(60160, source), [seq, *padded[7 * (seq - 1):7 * seq]]) for seq in range(1, 7)
                        if seq != drop]
            sessions.append((source, drop, payload, packets))
        for i in range(7):  # the sessions' packets interleaved, an EEC1 frame between
            for source, drop, payload, packets in sessions:
                if i < len(packets):
                    t += 0.01
                    rows.append((t, *packets[i]))
                    if i == len(packets) - 1 and drop is None:
                        sent.append((t, source, payload))
            t += 0.01
            rows.append((t, 0x0CF00400, [0xFF, 0x7D, 0x7D, 0x00, 0x10, 0xFF, 0xFF, 0xFF]))
        t += 1.0
    n = len(rows)
    data = np.zeros((n, 8), np.uint8)
    for i, (_, _, d) in enumerate(rows):
        data[i, :len(d)] = d
    frames = FrameArrays(np.array([r[0] for r in rows]), np.array([r[1] for r in rows], np.uint32),
                         np.ones(n, bool), np.full(n, 8, np.uint8), data)
    got = X.decode_all(frames, X.message_specs(db))
    table = got["EC1"]
    assert len(table[X.TIME]) == len(sent) == 12
    assert np.allclose(table[X.TIME], [s[0] for s in sent])
    assert table[X.SOURCE].tolist() == [s[1] for s in sent]
    for sig in ec1.signals:
        theirs = [float(db.decode_message("EC1", s[2], decode_choices=False)[sig.name]) for s in sent]
        ours = table[sig.name]
        valid = np.isfinite(ours)  # the J1939 ranges leave out raw 0xFAxx-0xFFFF, which cantools reads as numbers
        assert valid.sum() >= 10 and np.allclose(ours[valid], np.array(theirs)[valid]), sig.name
    assert "EEC1" in got and len(got["EEC1"][X.TIME]) == 42


def test_the_export_holds_one_chunk_at_a_time_and_gives_the_whole_logs_tables(tmp_path):
    """Issue 21: the export gathered every message's columns over the whole log before writing. It now spools each
    reader chunk's rows and writes each table from its spool a row group at a time. Exported in chunks of 20 000
    frames, a CANedge recording gives, message by message, the tables of decoding the whole log at once, each in
    as many row groups as the chunks that carried it; no spool is left behind."""
    import pyarrow.parquet as pq

    from fmtvproc import j1939
    from fmtvproc.stages.decode import export_log as _export_all

    log = CSS_LOGS[0]
    db = j1939.load_database(str(CSS_DBC))
    frames, _ = read_log(log)
    assert len(frames) > 60_000  # several chunks of 20 000
    whole = X.decode_all(frames, X.message_specs(db.db))
    got = _export_all(log, db, tmp_path, chunk_frames=20_000)
    assert got["messages"] == sorted(whole)
    folder = Path(got["folder"])
    for name, cols in whole.items():
        path = folder / f"{name}.parquet"
        table = artifacts.read_table(path, schema="signals").table
        assert len(table) == len(cols[X.TIME])
        for key, values in cols.items():
            np.testing.assert_array_equal(table[key].to_numpy(), values, err_msg=f"{name}.{key}")
        assert pq.ParquetFile(path).num_row_groups == len(np.unique(np.searchsorted(
            frames.timestamp_s[::20_000][1:], cols[X.TIME], side="right")))
    assert sorted(p.name for p in folder.parent.iterdir()) == [folder.name]  # no spool left
