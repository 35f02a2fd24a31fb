"""J1939 decoding (fmtvproc.j1939): PGN matching, validity ranges, source choice, TP.BAM, real CANedge logs.

Expected values come from: cantools decoding frame by frame (an independent decoder) with the docs/contract.md §3
validity rule written out here again; cantools.j1939 for identifiers; the docs/contract.md §3 table parsed from the
shared docs/contract.md; hand-built frames whose raw bytes are chosen in the test; and, for the real recordings,
shared/data/README.md ("engine idling ~650 rpm, fuel 2.45-2.85 L/h"; which sources send which PGN) with the
recordings read by asammdf, not by the project's readers.
"""

from __future__ import annotations

import math
import re

import cantools
import numpy as np
import pytest
from cantools import j1939 as cj
from conftest import CAN_DATA, REPO

from fmtvproc import j1939
from fmtvproc.canlog.frames import FrameArrays
from fmtvproc.errors import ConfigError, FmtvprocError, UsageError
from fmtvproc.units import CANONICAL_UNITS

DBC = REPO / "configs" / "dbc" / "fmtv_j1939.dbc"
CAN_DIR = CAN_DATA
IDLE_MF4 = CAN_DIR / "css_matlab_basics_00000012_00000001.MF4"
OFF_MF4 = CAN_DIR / "css_asammdf_basics_00000001.MF4"
CSS_DBC = CAN_DIR / "CSS-Electronics-SAE-J1939-DEMO.dbc"


def make_id(pgn: int, source: int, priority: int = 6, destination: int = 0xFF) -> int:
    """29-bit id written out from J1939-21 (priority, PGN, source; PDU1 carries a destination in PS)."""
    if ((pgn >> 8) & 0xFF) < 240:
        pgn = (pgn & 0x3FF00) | destination
    return (priority << 26) | (pgn << 8) | source


def frames_of(rows, t0: float = 0.0, dt: float = 0.01) -> FrameArrays:
    """FrameArrays from (can_id, data bytes) pairs, 29-bit, DLC = len(data), evenly spaced in time."""
    n = len(rows)
    data = np.zeros((n, 8), np.uint8)
    for i, (_, payload) in enumerate(rows):
        data[i, :len(payload)] = list(payload)
    return FrameArrays(t0 + dt * np.arange(n), np.array([r[0] for r in rows], np.uint32), np.ones(n, bool),
                       np.array([len(r[1]) for r in rows], np.uint8), data)


@pytest.fixture(scope="module")
def db():
    return j1939.load_database("fmtv_j1939")


# ----------------------------------------------------------------------------------------------------------
# Identifiers


def test_pgn_of_agrees_with_cantools_j1939_on_random_ids():
    """Random 29-bit ids: PGN, source and priority as cantools.j1939 computes them one id at a time."""
    rng = np.random.default_rng(1)
    ids = rng.integers(0, 1 << 29, 5000, dtype=np.uint32)
    pgn, sa, prio = j1939.pgn_of(ids)
    for i, p, s, q in zip(ids.tolist(), pgn.tolist(), sa.tolist(), prio.tolist(), strict=True):
        unpacked = cj.frame_id_unpack(i)
        assert (p, s, q) == (cj.pgn_from_frame_id(i), unpacked.source_address, unpacked.priority)


def test_pgn_of_drops_priority_source_and_pdu1_destination():
    # PDU2 (PF 0xFE >= 240): CCVS at priority 6 and 3, from two sources, and the DBC style id with bit 31 set
    assert j1939.pgn_of(0x18FEF100) == (65265, 0x00, 6)
    assert j1939.pgn_of(0x0CFEF117) == (65265, 0x17, 3)
    assert j1939.pgn_of(0x98FEF1FE) == (65265, 0xFE, 6)
    # PDU1 (PF 0xEA < 240): request PGN 59904 whatever the destination in PS
    assert j1939.pgn_of(0x18EAFF00)[0] == j1939.pgn_of(0x18EA1700)[0] == 59904
    # the data page bit is part of the PGN (0x1FEF1 = 130801, as cantools gives)
    assert j1939.pgn_of(0x19FEF100)[0] == 130801 == cj.pgn_from_frame_id(0x19FEF100)


def test_frames_match_by_pgn_whatever_priority_source_and_destination(db):
    speed_raw = 5200  # 650 rpm at 0.125 rpm/bit
    payload = [0xFF, 0x7D, 0x7D, speed_raw & 0xFF, speed_raw >> 8, 0xFF, 0xFF, 0xFF]
    rows = [(make_id(61444, 0x00, prio), payload) for prio in (3, 6, 7, 0)]
    decoded = j1939.decode(frames_of(rows), db, signals=["engine_speed_rpm"])
    np.testing.assert_array_equal(decoded["engine_speed_rpm"].values, [650.0] * 4)

    # a PDU1 message of a user DBC (proprietary A, PGN 61184 = 0xEF00) matches frames to any destination
    user = cantools.database.load_string(
        'VERSION ""\nBS_:\nBU_:\n'
        'BO_ 2565865214 PropA: 8 Vector__XXX\n SG_ Counter : 0|8@1+ (1,0) [0|250] "" Vector__XXX\n', "dbc")
    rows = [(make_id(61184, 0x21, 6, destination=da), [da % 200]) for da in (0x00, 0x17, 0xFF)]
    got = j1939.decode(frames_of(rows), user)
    np.testing.assert_array_equal(got["Counter"].values, [0.0, 0x17 % 200, 0xFF % 200])


def test_11_bit_frames_never_match(db):
    f = frames_of([(make_id(61444, 0), [0xFF, 0x7D, 0x7D, 0x00, 0x10, 0xFF, 0xFF, 0xFF])] * 3)
    f = FrameArrays(f.timestamp_s, f.can_id, np.array([True, False, True]), f.dlc, f.data)
    assert len(j1939.decode(f, db, signals=["engine_speed_rpm"])["engine_speed_rpm"]) == 2


# ----------------------------------------------------------------------------------------------------------
# The DBC against docs/contract.md §3


def design_table():
    """Rows of the docs/contract.md §3 table: column, pgn, spn, start bit, length, scale, offset."""
    text = (REPO / "docs" / "contract.md").read_text(encoding="utf-8").split("## 3.")[1].split("## 4.")[0]
    rows = []
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 6 or not re.match(r"\d+ ", cells[1]):
            continue
        column = cells[0].split()[0]
        pgn = int(cells[1].split()[0])
        spn = int(cells[2].split()[0])
        if cells[3].startswith("bytes"):  # "bytes 20–21, 16": 1-based first byte
            start, length = (int(re.findall(r"\d+", cells[3])[0]) - 1) * 8, int(cells[3].split(",")[1])
        else:
            start, length = (int(x) for x in cells[3].split(","))
        scale_text, offset_text = (x.strip().replace("\u2212", "-") for x in cells[4].split(","))
        num, _, den = scale_text.partition("/")
        rows.append((column, pgn, spn, start, length, float(num) / float(den or 1), float(offset_text)))
    assert len(rows) == 17, "docs/contract.md §3 table changed shape"
    return rows


def test_dbc_and_canonical_table_follow_design_section_3(db):
    """Every §3 row is a signal of configs/dbc/fmtv_j1939.dbc with that PGN, SPN attribute and layout."""
    by_column = {s.column: s for s in db.signals if s.column}
    messages = {m.name: m for m in db.db.messages}
    canonical = {c.column: c for c in j1939.CANONICAL_SIGNALS}
    for column, pgn, spn, start, length, scale, offset in design_table():
        spec = by_column[column]
        signal = messages[spec.message].get_signal_by_name(spec.signal)
        assert (spec.pgn, signal.spn, signal.start, signal.length, signal.byte_order) == \
            (pgn, spn, start, length, "little_endian"), column
        assert math.isclose(signal.scale, scale) and signal.offset == offset, column
        c = canonical[column]
        assert (c.pgn, c.spn, c.start_bit, c.length_bits, c.offset) == (pgn, spn, start, length, offset)
        assert math.isclose(c.scale, scale)
    assert {m.protocol for m in db.db.messages} == {"j1939"}  # VFrameFormat J1939PG on every message
    assert len(db.db.messages) == 10 and db.notes == ()


def test_dbc_header_states_its_source():
    text = DBC.read_text(encoding="utf-8")
    header = re.search(r'^CM_ "([^"]*)";', text, re.M).group(1)
    assert "SAE J1939-71" in header and "docs/contract.md" in header and "not copied" in header


# ----------------------------------------------------------------------------------------------------------
# Vectorised decode against cantools frame by frame


def reference_status(raw: int, length: int, spn: int | None) -> str:
    """docs/contract.md §3 written out: 0xFA / 0xFAFF the last data values, 2-bit 2 error / 3 not available; SPN 899
    (4 bits) 15 not available (14 is the mode "other", J1939-71 SPN 899: modes 0001b-1110b); gear 0xFB Park."""
    if length == 8:
        return "park" if (spn in (523, 524) and raw == 0xFB) else ("valid" if raw <= 0xFA else "invalid")
    if length == 16:
        return "valid" if raw <= 0xFAFF else "invalid"
    if length == 2:
        return "valid" if raw <= 1 else "invalid"
    if length == 4:
        return "valid" if raw <= 14 else "invalid"
    raise AssertionError(f"no reference rule for {length} bits")


def random_payloads(rng, n: int) -> np.ndarray:
    """Random bytes, a third of them from the top of the range (0xF8..0xFF) to exercise the validity rules."""
    data = rng.integers(0, 256, (n, 8), dtype=np.uint8)
    top = rng.random((n, 8)) < 0.35
    data[top] = rng.integers(0xF8, 0x100, top.sum(), dtype=np.uint8)
    return data


def test_vectorised_decode_equals_cantools_frame_by_frame(db):
    rng = np.random.default_rng(7)
    single = [p for p, m in db.messages.items() if m.length <= 8]
    n = 6000
    pgns = rng.choice(single, n)
    ids = np.array([make_id(int(p), 0x00, int(rng.integers(0, 8))) for p in pgns], np.uint32)
    data = random_payloads(rng, n)
    frames = FrameArrays(np.arange(n) * 1e-3, ids, np.ones(n, bool), np.full(n, 8, np.uint8), data)
    decoded = j1939.decode(frames, db)

    expected: dict[str, list[float]] = {}
    parks: dict[str, list[bool]] = {}
    for i in range(n):
        message = db.messages[int(pgns[i])]
        raw = message.decode(data[i].tobytes(), decode_choices=False, scaling=False)
        phys = message.decode(data[i].tobytes(), decode_choices=False)
        for signal in message.signals:
            spec = next(s for s in db.signals if s.message == message.name and s.signal == signal.name)
            state = reference_status(raw[signal.name], signal.length, signal.spn)
            expected.setdefault(spec.key, []).append(phys[signal.name] if state == "valid" else math.nan)
            parks.setdefault(spec.key, []).append(state == "park")
    assert set(decoded) == set(expected)
    for key, values in expected.items():
        np.testing.assert_array_equal(decoded[key].values, np.array(values), err_msg=key)
        np.testing.assert_array_equal(decoded[key].park, parks[key], err_msg=key)
        assert decoded[key].unit == CANONICAL_UNITS[key]


USER_DBC = """VERSION ""
BS_:
BU_:
BO_ 2566852862 Mixed: 8 Vector__XXX
 SG_ BigEnd12 : 7|12@0+ (0.5,-10) [0|0] "" Vector__XXX
 SG_ OneBit : 8|1@1+ (1,0) [0|1] "" Vector__XXX
 SG_ Odd3 : 9|3@1+ (1,0) [0|0] "" Vector__XXX
 SG_ Low3 : 16|3@1+ (1,0) [0|0] "" Vector__XXX
 SG_ Signed13 : 19|13@1- (0.1,0) [0|0] "" Vector__XXX
 SG_ BigEndSigned9 : 39|9@0- (1,0) [0|0] "" Vector__XXX
 SG_ Odd7 : 40|7@1+ (1,0) [0|0] "" Vector__XXX
 SG_ Word16 : 48|16@1+ (0.01,5) [0|0] "" Vector__XXX
BO_ 2566853118 Wide: 8 Vector__XXX
 SG_ Whole64 : 0|64@1+ (1,0) [0|0] "" Vector__XXX
BO_ 2566853374 Flt: 8 Vector__XXX
 SG_ F32 : 8|32@1- (2,1) [0|0] "" Vector__XXX
BO_ 2566853630 Muxed: 8 Vector__XXX
 SG_ Mux M : 0|8@1+ (1,0) [0|0] "" Vector__XXX
 SG_ OnlyOne m1 : 8|16@1+ (1,0) [0|0] "" Vector__XXX
 SG_ OnlyTwo m2 : 8|16@1+ (0.5,0) [0|0] "" Vector__XXX
SIG_VALTYPE_ 2566853374 F32 : 1;
BA_DEF_ "ProtocolType" STRING ;
BA_DEF_ BO_ "VFrameFormat" ENUM "StandardCAN","ExtendedCAN","reserved","J1939PG";
BA_DEF_DEF_ "ProtocolType" "";
BA_DEF_DEF_ "VFrameFormat" "J1939PG";
BA_ "ProtocolType" "J1939";
"""  # a J1939 DBC (its ProtocolType): the J1939 ranges apply to its unsigned integer signals


def test_generic_layouts_equal_cantools():
    """Big-endian, signed, 1-bit, odd-length, 64-bit, IEEE float and multiplexed signals of a user DBC: the bulk
    decode equals cantools frame by frame. The J1939 ranges (unsigned integers only) come from raw_status here:
    the subject is the bit extraction; the ranges are checked against the rule written out above and below."""
    user = cantools.database.load_string(USER_DBC, "dbc")
    jdb = j1939.prepare_database(user)
    rng = np.random.default_rng(3)
    n = 3000
    messages = user.messages
    which = rng.integers(0, len(messages), n)
    data = random_payloads(rng, n)
    data[which == 3, 0] = rng.integers(0, 3, (which == 3).sum())  # multiplexer 0 (neither), 1, 2
    data[which == 2, 1:5] = rng.integers(0, 256, ((which == 2).sum(), 4))  # finite floats mostly
    ids = np.array([messages[k].frame_id for k in which], np.uint32)
    frames = FrameArrays(np.arange(n) * 1e-3, ids, np.ones(n, bool), np.full(n, 8, np.uint8), data)
    decoded = j1939.decode(frames, jdb)
    for k, message in enumerate(messages):
        rows = np.flatnonzero(which == k)
        for signal in message.signals:
            expected_t, expected_v = [], []
            for i in rows:
                try:
                    raw = message.decode(data[i].tobytes(), decode_choices=False, scaling=False)
                except cantools.database.DecodeError:  # multiplexer 0, which the DBC does not define:
                    if signal.multiplexer_ids:  # cantools refuses the frame, we decode the multiplexer only
                        continue
                    raw = {signal.name: int(data[i, 0])}
                if signal.name not in raw:
                    continue  # multiplexed away
                value = float(raw[signal.name]) if signal.is_multiplexer else \
                    message.decode(data[i].tobytes(), decode_choices=False)[signal.name]
                if not (signal.is_signed or signal.is_float or signal.length == 1):
                    value = value if j1939.raw_status(np.array([raw[signal.name]]), signal.length)[0] == 0 \
                        else math.nan
                expected_t.append(frames.timestamp_s[i])
                expected_v.append(value)
            got = decoded[signal.name]
            np.testing.assert_array_equal(got.time_s, expected_t, err_msg=signal.name)
            np.testing.assert_allclose(got.values, expected_v, rtol=1e-15, err_msg=signal.name)


@pytest.mark.parametrize("start,length,order", [(4, 64, "little_endian"), (3, 64, "big_endian"),
                                                (60, 33, "little_endian"), (101, 17, "big_endian")])
def test_bit_extraction_beyond_8_bytes_equals_cantools(start, length, order):
    """Payloads wider than 8 bytes (reassembled messages), including 64-bit signals spanning 9 bytes."""
    sig = cantools.database.can.Signal("S", start, length, byte_order=order)
    message = cantools.database.can.Message(0x18FF00FE, "M", 16, [sig], is_extended_frame=True)
    rng = np.random.default_rng(length)
    payload = rng.integers(0, 256, (200, 16), dtype=np.uint8)
    raw = j1939.extract_raw(payload, j1939.BitLayout.of(start, length, order))
    expected = [message.decode(p.tobytes(), scaling=False)["S"] for p in payload]
    assert raw.tolist() == expected


# ----------------------------------------------------------------------------------------------------------
# Validity: no indicator, error or not-available raw value becomes a number


def test_not_available_and_error_are_missing_not_numbers(db):
    ccvs = [(make_id(65265, 0), [0xFF, lo, hi, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF])
            for lo, hi in ((0xFF, 0xFF), (0x00, 0xFE), (0x00, 0xFB), (0xFF, 0xFA), (0x00, 0x32))]
    raw_cantools = db.db.get_message_by_name("CCVS").decode(bytes(ccvs[0][1]))["WheelBasedVehicleSpeed"]
    assert raw_cantools == pytest.approx(255.996, abs=1e-3)  # cantools alone: a number (docs/contract.md §3)
    got = j1939.decode(frames_of(ccvs), db)["vehicle_speed_kph"]
    S = j1939.Status
    assert got.status.tolist() == [S.NOT_AVAILABLE, S.ERROR, S.INDICATOR, S.VALID, S.VALID]
    # 0xFAFF / 256 = 250.996 km/h is the largest data value; 0x3200 / 256 = 50 km/h
    np.testing.assert_array_equal(got.values, [np.nan, np.nan, np.nan, 0xFAFF / 256, 50.0])


def test_gear_park_is_a_named_state_never_126(db):
    # ETC2: selected gear byte 1, current gear byte 4 (offset -125): 0x7D neutral, 0x7C reverse 1, 0x83 6th
    raws = [0xFB, 0x7D, 0x7C, 0x83, 0xFE, 0xFF, 0xFC]
    rows = [(make_id(61445, 0x03), [r, 0xFF, 0xFF, r, 0xFF, 0xFF, 0xFF, 0xFF]) for r in raws]
    decoded = j1939.decode(frames_of(rows), db)
    S = j1939.Status
    for column in ("gear_selected", "gear_current"):
        got = decoded[column]
        np.testing.assert_array_equal(got.values, [np.nan, 0.0, -1.0, 6.0, np.nan, np.nan, np.nan])
        assert got.status.tolist() == [S.PARK, S.VALID, S.VALID, S.VALID, S.ERROR, S.NOT_AVAILABLE, S.INDICATOR]
        assert got.park.tolist() == [True] + [False] * 6
        assert not np.any(got.values == 126.0) and got.is_state
    assert decoded["gear_ratio_actual"].status.tolist() == [S.NOT_AVAILABLE] * 7


def test_2_bit_and_4_bit_states(db):
    # ETC1 byte 1 bits 3-4 (start bit 2) = SPN 573; other bits of the byte set to 1
    rows = [(make_id(61442, 0x03, 3), [0xF3 | (v << 2), 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF]) for v in range(4)]
    got = j1939.decode(frames_of(rows), db)["tc_lockup"]
    np.testing.assert_array_equal(got.values, [0.0, 1.0, np.nan, np.nan])
    assert got.status.tolist() == [j1939.Status.VALID] * 2 + [j1939.Status.ERROR, j1939.Status.NOT_AVAILABLE]
    # EEC1 byte 1 low nibble = SPN 899 torque mode: 14 is the mode "other" (data), 15 not available
    rows = [(make_id(61444, 0x00, 3), [0xF0 | v, 0x7D, 0x7D, 0, 0, 0xFF, 0xFF, 0xFF]) for v in (0, 1, 13, 14, 15)]
    got = j1939.decode(frames_of(rows), db)["torque_mode"]
    np.testing.assert_array_equal(got.values, [0.0, 1.0, 13.0, 14.0, np.nan])


def test_raw_status_rule_for_other_lengths():
    S = j1939.Status
    assert j1939.raw_status(np.array([0xFAFFFFFF, 0xFB000000, 0xFEFFFFFF, 0xFFFFFFFF]), 32).tolist() == \
        [S.VALID, S.INDICATOR, S.ERROR, S.NOT_AVAILABLE]
    assert j1939.raw_status(np.array([5, 6, 7]), 3).tolist() == [S.VALID, S.ERROR, S.NOT_AVAILABLE]
    assert j1939.raw_status(np.array([0, 1]), 1).tolist() == [S.VALID, S.VALID]


def test_signal_past_the_dlc_is_not_decoded(db):
    rows = [(make_id(61444, 0), [0xFF, 0x7D, 0x7D, 0x00, 0x10, 0xFF, 0xFF, 0xFF]),
            (make_id(61444, 0), [0xFF, 0x7D, 0x7D, 0x00])]  # DLC 4: engine speed (bytes 4-5) missing
    decoded = j1939.decode(frames_of(rows), db)
    assert len(decoded["engine_torque_pct"]) == 2 and decoded["engine_speed_rpm"].time_s.tolist() == [0.0]


# ----------------------------------------------------------------------------------------------------------
# Source choice


def eec2_two_sources():
    """EEC2 from the engine (0x00: pedal 40 %, load not available) and from 0x21 (pedal not available, load 30 %),
    interleaved, as in the CANedge recording."""
    rows = []
    for _ in range(20):
        rows.append((make_id(61443, 0x00, 3), [0xFF, 100, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF]))
        rows.append((make_id(61443, 0x21, 3), [0xFF, 0xFF, 30, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF]))
    return frames_of(rows)


def test_source_with_most_valid_values_is_chosen_and_others_do_not_leak(db):
    decoded = j1939.decode(eec2_two_sources(), db)
    pedal, load = decoded["accel_pedal_pct"], decoded["engine_load_pct"]
    assert pedal.source_address == 0x00 and load.source_address == 0x21
    np.testing.assert_array_equal(pedal.values, np.full(20, 40.0))  # 100 × 0.4 %
    np.testing.assert_array_equal(load.values, np.full(20, 30.0))
    assert set(load.source_addresses.tolist()) == {0x21} and load.valid_by_source == {0x00: 0, 0x21: 20}
    assert any("engine_load_pct" in note and "took 0x21" in note for note in decoded.notes)


def test_source_given_per_pgn_or_for_all(db):
    frames = eec2_two_sources()
    given = j1939.decode(frames, db, source_address={61443: 0x00})
    assert given["engine_load_pct"].chosen_by == "given"
    assert np.isnan(given["engine_load_pct"].values).all()
    assert (given["engine_load_pct"].status == j1939.Status.NOT_AVAILABLE).all()
    assert j1939.decode(frames, db, source_address=0x21)["accel_pedal_pct"].source_address == 0x21
    absent = j1939.decode(frames, db, source_address=0x42)
    assert len(absent) == 0 and any("0x42" in note for note in absent.notes)


def test_decode_does_not_mutate_frames(db):
    frames = eec2_two_sources()
    before = [a.copy() for a in (frames.timestamp_s, frames.can_id, frames.data, frames.dlc)]
    j1939.decode(frames, db)
    for a, b in zip(before, (frames.timestamp_s, frames.can_id, frames.data, frames.dlc), strict=True):
        np.testing.assert_array_equal(a, b)


# ----------------------------------------------------------------------------------------------------------
# TP.BAM


def ec1_payload(reference_torque_nm: int) -> bytes:
    """A 39-byte EC1 with SPN 544 in bytes 20-21 (1-based) and every other byte 0xFF."""
    payload = bytearray([0xFF] * 39)
    payload[19:21] = reference_torque_nm.to_bytes(2, "little")
    return bytes(payload)


def bam_rows(payload: bytes, pgn: int, source: int, order=None):
    """TP.CM_BAM then TP.DT packets (sequence numbers in ``order``), last packet padded with 0xFF."""
    count = -(-len(payload) // 7)
    cm = [32, len(payload) & 0xFF, len(payload) >> 8, count, 0xFF, pgn & 0xFF, (pgn >> 8) & 0xFF, pgn >> 16]
    rows = [(make_id(60416, source, 7, destination=0xFF), cm)]
    padded = payload + b"\xff" * (7 * count - len(payload))
    for seq in order or range(1, count + 1):
        rows.append((make_id(60160, source, 7, destination=0xFF), [seq, *padded[7 * (seq - 1):7 * seq]]))
    return rows


def test_bam_reassembly_of_ec1_gives_reference_torque(db):
    eec1 = (make_id(61444, 0x00, 3), [0xFF, 0x7D, 0x7D, 0x00, 0x10, 0xFF, 0xFF, 0xFF])
    # EC1 from 0x00 interleaved with another BAM (DM1-like PGN 65226, 18 bytes) from 0x03 and EEC1 traffic
    a, b = bam_rows(ec1_payload(2386), 65251, 0x00), bam_rows(bytes(range(18)), 65226, 0x03)
    rows = [a[0], b[0], eec1, a[1], b[1], a[2], b[2], eec1, a[3], b[3], a[4], a[5], eec1, a[6]]
    frames = frames_of(rows, dt=0.05)
    result = j1939.reassemble_bam(frames)
    assert result.messages[65251].data.tobytes() == ec1_payload(2386) and result.dropped == ()
    assert result.messages[65226].data.tobytes() == bytes(range(18))
    assert result.messages[65251].timestamp_s.tolist() == [frames.timestamp_s[-1]]  # completed by the 6th packet
    got = j1939.decode(frames, db)["reference_torque_nm"]
    assert got.values.tolist() == [2386.0] and got.unit == "N*m" and got.source_address == 0x00


@pytest.mark.parametrize("order,times,reason", [
    ([1, 2, 4, 3, 5, 6], None, "packet 4 where 3 was expected (missing)"),
    ([1, 2, 3, 5, 6], None, "packet 5 where 4 was expected (missing)"),
    ([1, 2, 2, 3, 4, 5, 6], None, "packet 2 where 3 was expected (out of order or repeated)"),
    ([1, 2, 3], None, "incomplete at the end of the log (3 of 6 packets)"),
    ([1, 2, 3, 4, 5, 6], [0, 0.05, 0.1, 1.0, 1.05, 1.1, 1.15], "timeout"),
])
def test_bam_with_missing_or_out_of_order_packets_is_dropped_and_reported(db, order, times, reason):
    rows = bam_rows(ec1_payload(1000), 65251, 0x00, order)
    frames = frames_of(rows, dt=0.05)
    if times is not None:
        frames = FrameArrays(np.array(times), frames.can_id, frames.extended, frames.dlc, frames.data)
    result = j1939.reassemble_bam(frames)
    assert 65251 not in result.messages
    assert len(result.dropped) == 1 and result.dropped[0].reason.startswith(reason)
    assert result.dropped[0].pgn == 65251 and result.dropped[0].source_address == 0x00
    decoded = j1939.decode(frames, db)
    assert "reference_torque_nm" not in decoded and any("TP.BAM PGN 65251" in note for note in decoded.notes)


def test_bam_interrupted_by_a_new_announcement_keeps_the_new_one():
    first = bam_rows(ec1_payload(1000), 65251, 0x00)[:3]
    second = bam_rows(ec1_payload(1200), 65251, 0x00)
    result = j1939.reassemble_bam(frames_of(first + second))
    assert result.dropped[0].reason.startswith("interrupted")
    assert int.from_bytes(result.messages[65251].data[0, 19:21].tobytes(), "little") == 1200


# ----------------------------------------------------------------------------------------------------------
# Databases


def test_css_demo_dbc_maps_by_spn_attribute():
    if not CSS_DBC.is_file():
        pytest.skip(f"{CSS_DBC} not found (set FMTVPROC_SHARED)")
    css = j1939.load_database(CSS_DBC)
    assert css.columns() == {"engine_speed_rpm": "EngineSpeed", "vehicle_speed_kph": "WheelBasedVehicleSpeed"}
    assert sorted(css.messages) == [61444, 65265]  # full ids 0x8CF004FE / 0x98FEF1FE indexed by PGN


def test_dbc_without_spn_attributes_maps_by_layout():
    user = cantools.database.load_string(
        'VERSION ""\nBS_:\nBU_:\nBO_ 2364539905 EngCtl: 8 Vector__XXX\n'
        ' SG_ Rpm : 24|16@1+ (0.125,0) [0|0] "rpm" Vector__XXX\n', "dbc")
    jdb = j1939.prepare_database(user)
    assert jdb.columns() == {"engine_speed_rpm": "Rpm"} and "no SPN attribute" in jdb.notes[0]


def test_the_j1939_ranges_apply_to_j1939_parameters_only():
    """A plain DBC's 29-bit signal with no SPN: 0xFF and 0xFE are values; the same message in a J1939 DBC (its
    ProtocolType) reads them as not available and error (issue 21: 343 of 46,200 samples of a vehicle DBC were
    lost)."""
    body = ('BO_ 2566848000 Body: 8 Vector__XXX\n SG_ Level : 0|8@1+ (0.5,0) [0|127.5] "%" Vector__XXX\n'
            ' SG_ Count : 8|16@1+ (1,0) [0|65535] "" Vector__XXX\n')
    plain = cantools.database.load_string('VERSION ""\nBS_:\nBU_:\n' + body, "dbc")
    typed = cantools.database.load_string(
        'VERSION ""\nBS_:\nBU_:\n' + body + 'BA_DEF_ "ProtocolType" STRING ;\nBA_DEF_ BO_ "VFrameFormat" ENUM '
        '"StandardCAN","ExtendedCAN","reserved","J1939PG";\nBA_DEF_DEF_ "ProtocolType" "";\nBA_DEF_DEF_ '
        '"VFrameFormat" "J1939PG";\nBA_ "ProtocolType" "J1939";\n', "dbc")
    data = np.zeros((3, 8), np.uint8)
    data[:, 0] = [0x10, 0xFE, 0xFF]
    data[:, 1:3] = [[1, 0], [0xFF, 0xFE], [0xFF, 0xFF]]
    frames = FrameArrays(np.array([0.0, 0.1, 0.2]), np.full(3, 2566848000 & 0x1FFFFFFF, np.uint32),
                         np.ones(3, bool), np.full(3, 8, np.uint8), data)
    got = j1939.decode(frames, plain)
    assert got["Level"].values.tolist() == [8.0, 127.0, 127.5] and got["Count"].values.tolist() == [1, 65279, 65535]
    got = j1939.decode(frames, typed)
    assert got["Level"].values[0] == 8.0 and np.isnan(got["Level"].values[1:]).all()
    assert got["Count"].values[0] == 1 and np.isnan(got["Count"].values[1:]).all()


def test_unknown_signal_and_bad_database_are_reported(db, tmp_path):
    with pytest.raises(UsageError, match="not in the database"):
        j1939.decode(eec2_two_sources(), db, signals=["no_such_signal"])
    with pytest.raises(ConfigError, match="no DBC named"):
        j1939.load_database("no_such_dbc")
    bad = tmp_path / "bad.dbc"
    bad.write_text("BO_ this is not a dbc\n")
    with pytest.raises(ConfigError, match="cannot read the CAN database"):
        j1939.load_database(bad)


# ----------------------------------------------------------------------------------------------------------
# Real CANedge recordings (tests/data/can, CSS Electronics, MIT)


def read_mf4(path) -> FrameArrays:
    """All CAN data frames of an MF4 with asammdf (every channel group with CAN_DataFrame.ID), in time order;
    the project's reader only when asammdf is missing, so that these tests do not depend on it."""
    if not path.is_file():
        pytest.skip(f"{path} not found (set FMTVPROC_SHARED)")
    try:
        from asammdf import MDF
    except ImportError:
        try:
            from fmtvproc.canlog.read import read_log
        except ImportError:
            pytest.skip("neither asammdf nor fmtvproc.canlog.read is available to read MF4")
        try:
            result = read_log(path)
        except (ImportError, FmtvprocError) as exc:  # no MF4 support without asammdf
            pytest.skip(f"cannot read {path.name} without asammdf: {exc}")
        return result[0] if isinstance(result, tuple) else result  # (frames, report)
    parts = []
    with MDF(str(path)) as mdf:
        start_epoch_s = mdf.header.start_time.timestamp()
        for i, group in enumerate(mdf.groups):
            if "CAN_DataFrame.ID" not in [c.name for c in group.channels]:
                continue
            ident = mdf.get("CAN_DataFrame.ID", group=i)
            if ident.samples.size == 0:
                continue
            raw = mdf.get("CAN_DataFrame.DataBytes", group=i).samples
            data = np.zeros((raw.shape[0], 8), np.uint8)
            data[:, :min(8, raw.shape[1])] = raw[:, :8]
            parts.append(FrameArrays(ident.timestamps + start_epoch_s, ident.samples.astype(np.uint32),
                                     mdf.get("CAN_DataFrame.IDE", group=i).samples.astype(bool),
                                     mdf.get("CAN_DataFrame.DLC", group=i).samples.astype(np.uint8), data, True))
    frames = FrameArrays.concat(parts)
    return frames.select(np.argsort(frames.timestamp_s, kind="stable"))


@pytest.fixture(scope="module")
def idle_frames():
    return read_mf4(IDLE_MF4)


@pytest.fixture(scope="module")
def off_frames():
    return read_mf4(OFF_MF4)


def test_idling_engine_recording(db, idle_frames):
    decoded = j1939.decode(idle_frames, db)
    rpm, fuel = decoded["engine_speed_rpm"], decoded["fuel_rate_lph"]
    # README: "engine idling ~650 rpm"; measured median 650.0 rpm, every sample within 646.5-653.75 rpm
    assert len(rpm) == 12719 and np.isfinite(rpm.values).all()
    assert np.median(rpm.values) == pytest.approx(650.0, abs=5.0)
    # README: "fuel 2.45-2.85 L/h" (0.05 L/h steps); measured median 2.65 L/h
    assert len(fuel) == 1272 and fuel.values.min() >= 2.45 - 1e-9 and fuel.values.max() <= 2.85 + 1e-9
    # CCVS is sent at priority 3 there (README): matched by PGN all the same; the full-id lookup of cantools misses it
    assert set(j1939.pgn_of(idle_frames.can_id[idle_frames.extended])[2][
        j1939.pgn_of(idle_frames.can_id[idle_frames.extended])[0] == 65265].tolist()) == {3}
    assert len(decoded["vehicle_speed_kph"]) == 1272
    with pytest.raises(KeyError):
        cantools.database.load_file(str(CSS_DBC)).decode_message(0x0CFEF100, bytes(8))
    # EC1 by TP.BAM from 0x00, every 5 s: SPN 544 = bytes 20-21 read straight from the 3rd TP.DT packet after
    # each announcement of PGN 65251 (payload offset 19 = packet 3, data bytes 6-7 of that frame)
    ref = decoded["reference_torque_nm"]
    assert len(ref) == 25 and not decoded.bam.dropped
    pgn, _, _ = j1939.pgn_of(idle_frames.can_id)
    cm = np.flatnonzero(idle_frames.extended & (pgn == 60416) & (idle_frames.data[:, 5] == 0xE3))
    dt = np.flatnonzero(idle_frames.extended & (pgn == 60160))
    third = [dt[dt > i][2] for i in cm]
    by_hand = idle_frames.data[third, 6].astype(int) | idle_frames.data[third, 7].astype(int) << 8
    np.testing.assert_array_equal(ref.values, by_hand)
    assert set(by_hand.tolist()) == {2386}


def test_engine_off_recording_sources(db, off_frames):
    decoded = j1939.decode(off_frames, db)
    # README: ETC2 from SA 0x03; EEC2 from 0x00 and 0x21
    assert decoded["gear_current"].source_address == 0x03
    assert decoded["gear_selected"].source_address == 0x03
    assert (decoded["gear_selected"].status == j1939.Status.NOT_AVAILABLE).all()  # raw 0xFF in this log
    load = decoded["engine_load_pct"]
    assert set(load.valid_by_source) == {0x00, 0x21}
    # 0x00 sends load 0xFF (not available) in every frame, 0x21 sends numbers: 0x21 is taken, nothing leaks
    assert load.valid_by_source[0x00] == 0 and load.source_address == 0x21 and np.isfinite(load.values).all()
    forced = j1939.decode(off_frames, db, signals=["engine_load_pct"], source_address={61443: 0x00})
    assert np.isnan(forced["engine_load_pct"].values).all() and len(forced["engine_load_pct"]) == 7989
    # the 11-bit frames of the log (ids 0x65-0x6F) are never taken for J1939
    assert len(decoded["engine_speed_rpm"]) == 3993 and (decoded["engine_speed_rpm"].values == 0).all()


@pytest.mark.parametrize("which", ["idle", "off"])
def test_css_demo_dbc_gives_the_same_engine_speed(db, which, request):
    frames = request.getfixturevalue(f"{which}_frames")
    ours = j1939.decode(frames, db, signals=["engine_speed_rpm", "vehicle_speed_kph"])
    theirs = j1939.decode(frames, j1939.load_database(CSS_DBC))
    for column in ("engine_speed_rpm", "vehicle_speed_kph"):
        np.testing.assert_array_equal(theirs[column].values, ours[column].values)
        np.testing.assert_array_equal(theirs[column].time_s, ours[column].time_s)
