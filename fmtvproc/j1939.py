"""J1939 decoding of CAN frames in bulk with a cantools database (docs/contract.md §3).

A frame is matched to a database message by its parameter group number (PGN), never by the whole 29-bit
identifier: the priority and the source address vary between vehicles, and for PDU1 PGNs (PDU format < 240) the
PDU-specific byte is a destination address, not part of the PGN (SAE J1939-21, PDU formats). The source address
is kept and one source is chosen per signal. Raw values outside the J1939 data ranges of docs/contract.md §3
(indicators, error, not available) never become numbers: they decode to NaN with a status code saying which, and
a gear SPN's 0xFB decodes to the named state Park. Multi-packet messages broadcast with the transport protocol
(TP.BAM, SAE J1939-21) are reassembled first, so that EC1's reference torque (SPN 544, bytes 20–21) decodes like
any signal.

Every signal is decoded for all frames of its PGN at once, by numpy bit extraction on the payload bytes; cantools
supplies the layout (start bit, length, byte order, sign, scale, offset) and is never called per frame.

Layers, as in cantools: :func:`load_database` (path → file → parse, the only function here that reads a file),
then pure functions on arrays: :func:`pgn_of`, :func:`reassemble_bam`, :func:`decode`.

Status codes of a decoded sample (:class:`Status`), from the raw value r of an unsigned integer signal of n bits
(SAE J1939-71 parameter ranges, as docs/contract.md §3 states them):

- n ≥ 8: the top byte t = r >> (n − 8) decides: t ≤ 0xFA data, 0xFB–0xFD indicator (or reserved), 0xFE error,
  0xFF not available. For n = 8, 16, 32 this is r > 0xFA, 0xFAFF, 0xFAFFFFFF; docs/contract.md §3 states the 8- and
  16-bit rules, the other lengths ≥ 8 follow the same pattern (an assumption of ours). In a gear SPN (523, 524)
  0xFB is Park.
- 2 ≤ n < 8: all ones is not available and all ones minus one is error (2-bit states: 2 error, 3 not available;
  4-bit: 14 error, 15 not available), except where an SPN defines those codes as data: SPN 899 engine torque mode
  uses 14 (1110b) as a mode (its J1939-71 description: "modes 0001b to 1110b indicate that there is either a
  torque request or the identified function is currently controlling the engine"), so only its 15 is not
  available. The 2..7-bit rule beyond docs/contract.md's 2-bit states is an assumption of ours.
- n = 1, signed and floating-point signals: every raw value is data (J1939 has no reserved codes for them).
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fmtvproc.canlog.frames import FrameArrays
from fmtvproc.config.registry import configs_root
from fmtvproc.errors import ConfigError, UsageError
from fmtvproc.units import CANONICAL_UNITS

if TYPE_CHECKING:  # cantools (and python-can, asammdf under it) load with the first DBC read
    import cantools

# --------------------------------------------------------------------------------------------------------------
# Constants (SAE J1939-21 data link layer, J1939-71 application layer, docs/contract.md §3)

#: PDU formats below this are PDU1: the PDU-specific byte is a destination address (SAE J1939-21).
PDU2_MIN_PF = 240
#: the global destination address (J1939-21): TP.BAM sessions are addressed to it.
GLOBAL_ADDRESS = 0xFF
#: TP.CM, transport protocol connection management (SAE J1939-21), PGN 0x00EC00.
PGN_TP_CM = 60416
#: TP.DT, transport protocol data transfer (SAE J1939-21), PGN 0x00EB00.
PGN_TP_DT = 60160
#: TP.CM control byte of a broadcast announce message (TP.CM_BAM, SAE J1939-21).
TP_CM_BAM = 32
#: [s] receiver timeout T1 between two TP.DT packets of a session (SAE J1939-21 timeout T1, 750 ms).
TP_TIMEOUT_T1_S = 0.75
#: bytes of payload per TP.DT packet (SAE J1939-21): byte 1 is the sequence number.
TP_DT_PAYLOAD_BYTES = 7
#: size limits of a transport-protocol message [bytes] (SAE J1939-21: 9 to 1785 = 255 packets × 7).
TP_MIN_SIZE_BYTES = 9
TP_MAX_SIZE_BYTES = 1785
#: a value no 18-bit PGN takes: the PGN given to 11-bit frames so that they never match
NO_PGN = 0xFFFFFFFF
#: SPNs of the transmission gears, whose raw 0xFB is Park (J1939-71 SPN 523 current gear, SPN 524 selected gear).
GEAR_SPNS = frozenset({523, 524})
#: raw values that an SPN defines as data although the generic rule for its length reserves them (module doc).
SPN_DATA_CODES: Mapping[int, frozenset[int]] = {899: frozenset({14})}
#: the name of the DBC signal attribute that holds the SPN (Vector J1939 convention, as in the CSS demo DBC).
SPN_ATTRIBUTE = "SPN"


class Status(IntEnum):
    """What a decoded sample is (module doc for the rules); only VALID samples carry a number."""

    VALID = 0
    #: 0xFB–0xFD (…FB00–FDFF): a parameter-specific indicator or a reserved value
    INDICATOR = 1
    #: 0xFE (…FExx), or all ones minus one in a 2..7-bit state
    ERROR = 2
    #: 0xFF (…FFxx), or all ones in a 2..7-bit state
    NOT_AVAILABLE = 3
    #: 0xFB in a gear SPN (523, 524): the transmission is in Park
    PARK = 4


@dataclass(frozen=True)
class CanonicalSignal:
    """One row of the J1939 signal table of docs/contract.md §3 (a decoded-table channel of §4).

    start_bit and length_bits are Intel (little-endian) positions in the payload, bit 0 = least significant bit of
    byte 1; physical value = scale × raw + offset in ``unit`` (units strings of docs/contract.md §6).
    ``is_state``: a state (gear, lockup, mode), held and never interpolated on resampling (docs/contract.md §4).
    """

    column: str
    pgn: int
    message: str
    spn: int
    start_bit: int
    length_bits: int
    scale: float
    offset: float
    is_state: bool = False
    optional: bool = False

    @property
    def unit(self) -> str:
        return CANONICAL_UNITS[self.column]


#: docs/contract.md §3, row by row. EC1 "bytes 20–21" are start bit (20 − 1) × 8 = 152 of the reassembled message.
CANONICAL_SIGNALS: tuple[CanonicalSignal, ...] = (
    CanonicalSignal("engine_speed_rpm", 61444, "EEC1", 190, 24, 16, 0.125, 0.0),
    CanonicalSignal("engine_torque_pct", 61444, "EEC1", 513, 16, 8, 1.0, -125.0),
    CanonicalSignal("demand_torque_pct", 61444, "EEC1", 512, 8, 8, 1.0, -125.0),
    CanonicalSignal("accel_pedal_pct", 61443, "EEC2", 91, 8, 8, 0.4, 0.0),
    CanonicalSignal("engine_load_pct", 61443, "EEC2", 92, 16, 8, 1.0, 0.0),
    CanonicalSignal("friction_torque_pct", 65247, "EEC3", 514, 0, 8, 1.0, -125.0),
    CanonicalSignal("fuel_rate_lph", 65266, "LFE", 183, 0, 16, 0.05, 0.0),
    CanonicalSignal("gear_selected", 61445, "ETC2", 524, 0, 8, 1.0, -125.0, is_state=True),
    CanonicalSignal("gear_current", 61445, "ETC2", 523, 24, 8, 1.0, -125.0, is_state=True),
    CanonicalSignal("tc_lockup", 61442, "ETC1", 573, 2, 2, 1.0, 0.0, is_state=True),
    CanonicalSignal("vehicle_speed_kph", 65265, "CCVS", 84, 8, 16, 1.0 / 256.0, 0.0),
    CanonicalSignal("manifold_pressure_kpa", 65270, "IC1", 102, 8, 8, 2.0, 0.0),
    CanonicalSignal("coolant_temp_c", 65262, "ET1", 110, 0, 8, 1.0, -40.0),
    CanonicalSignal("torque_mode", 61444, "EEC1", 899, 0, 4, 1.0, 0.0, is_state=True, optional=True),
    CanonicalSignal("output_shaft_speed_rpm", 61442, "ETC1", 191, 8, 16, 0.125, 0.0, optional=True),
    CanonicalSignal("gear_ratio_actual", 61445, "ETC2", 526, 8, 16, 0.001, 0.0, optional=True),
    CanonicalSignal("reference_torque_nm", 65251, "EC1", 544, 152, 16, 1.0, 0.0),
)
_CANONICAL_BY_PGN_SPN = {(c.pgn, c.spn): c for c in CANONICAL_SIGNALS}
_CANONICAL_BY_LAYOUT = {(c.pgn, c.start_bit, c.length_bits): c for c in CANONICAL_SIGNALS}


# --------------------------------------------------------------------------------------------------------------
# Identifiers


def pgn_of(can_id):
    """PGN, source address and priority of 29-bit J1939 identifiers (SAE J1939-21, PDU formats).

    Parameters
    ----------
    can_id : int or array of int, the 29-bit arbitration ids (a DBC's id with bit 31 set for "extended" is accepted:
        bits above 28 are ignored).

    Returns
    -------
    (pgn, source_address, priority) : uint32 arrays shaped like ``can_id`` (Python ints for a scalar). The PGN keeps
    the extended data page and data page bits; for PDU1 (PDU format < 240) the PDU-specific byte, a destination
    address, is dropped (set to 0).
    """
    ids = np.asarray(can_id).astype(np.uint32, copy=False)
    priority = (ids >> 26) & 0x7
    source = ids & 0xFF
    pgn = (ids >> 8) & 0x3FFFF
    pdu1 = ((ids >> 16) & 0xFF) < PDU2_MIN_PF
    pgn = np.where(pdu1, pgn & 0x3FF00, pgn).astype(np.uint32)
    if pgn.ndim == 0:
        return int(pgn), int(source), int(priority)
    return pgn, source.astype(np.uint32), priority.astype(np.uint32)


# --------------------------------------------------------------------------------------------------------------
# Database


@dataclass(frozen=True)
class BitLayout:
    """Where a signal's raw bits are in a payload (bytes from 0), from a cantools signal's start, length and order.

    cantools numbers a little-endian signal's start from its LSB (bit 0 = LSB of byte 0), a big-endian one's from its
    MSB in DBC "sawtooth" numbering (bit 7 = MSB of byte 0); :meth:`of` turns both into a byte span and a shift.
    """

    little_endian: bool
    first_byte: int  # first payload byte the signal touches (0-based)
    span_bytes: int  # bytes touched, 1..9
    shift: int  # right shift of the span's integer (LE: start % 8; BE: unused bits after the LSB)
    length_bits: int
    end_byte: int  # payload bytes needed: first_byte + span_bytes

    @classmethod
    def of(cls, start: int, length: int, byte_order: str) -> BitLayout:
        if byte_order == "little_endian":
            first, shift = divmod(start, 8)
            span = (shift + length + 7) // 8
        else:  # cantools' big-endian start is the MSB in DBC "sawtooth" numbering; go to MSB-first numbering
            msb0 = 8 * (start // 8) + 7 - start % 8
            first = msb0 // 8
            end = msb0 + length  # exclusive, MSB-first numbering
            span = (end - 1) // 8 - first + 1
            shift = 8 * (first + span) - end
        return cls(byte_order == "little_endian", first, span, shift, length, first + span)


@dataclass(frozen=True)
class SignalSpec:
    """A database signal as the decoder uses it.

    key : the name in the decode result: the canonical column (docs/contract.md §4) when the signal is one of §3, else
        the DBC signal name (``MESSAGE.SIGNAL`` when several messages have a signal of that name).
    column : canonical column or None. spn : from the DBC's SPN attribute, or the §3 row it was matched to.
    unit : canonical unit string when mapped, else the DBC's unit ("" if none).
    """

    key: str
    message: str
    signal: str
    pgn: int
    spn: int | None
    column: str | None
    unit: str
    scale: float
    offset: float
    is_signed: bool
    is_float: bool
    is_state: bool
    layout: BitLayout
    multiplexer: str | None = None  # name of the multiplexer signal (same message), when multiplexed
    multiplexer_ids: tuple[int, ...] = ()
    j1939: bool = True  # a J1939 parameter: its message of the J1939 protocol, an SPN attribute, or a §3 row

    @property
    def j1939_ranges(self) -> bool:
        """True if the J1939 data ranges apply (unsigned integer signals of J1939 parameters: a plain DBC's
        0xFF is a value, issue 21)."""
        return self.j1939 and not (self.is_signed or self.is_float)


@dataclass(frozen=True, eq=False)
class J1939Database:
    """A cantools database prepared for J1939 matching.

    db : the cantools database. messages : PGN → cantools message (29-bit messages only; J1939 is 29-bit).
    signals : every signal of those messages, in database order. path : the file read, if any.
    notes : what was skipped or mapped unexpectedly (11-bit messages, a second message with a PGN already taken,
        signals mapped to §3 by position instead of by SPN, a scale that disagrees with §3).
    """

    db: cantools.database.can.Database
    messages: Mapping[int, cantools.database.can.Message]
    signals: tuple[SignalSpec, ...]
    path: str | None = None
    notes: tuple[str, ...] = ()

    @property
    def by_key(self) -> dict[str, SignalSpec]:
        return {s.key: s for s in self.signals}

    def columns(self) -> dict[str, str]:
        """Canonical column → DBC signal name, for the signals of §3 this database has."""
        return {s.column: s.signal for s in self.signals if s.column is not None}

    def resolve(self, names: Iterable[str]) -> list[SignalSpec]:
        """Specs for names given as result keys, canonical columns, DBC signal names or ``MESSAGE.SIGNAL``."""
        lookup: dict[str, SignalSpec] = {}
        for spec in self.signals:
            for alias in (f"{spec.message}.{spec.signal}", spec.signal, spec.key):
                lookup[alias] = spec
        out, unknown = [], []
        for name in names:
            if name in lookup:
                out.append(lookup[name])
            else:
                unknown.append(name)
        if unknown:
            raise UsageError(f"signal(s) not in the database{' ' + self.path if self.path else ''}: "
                             f"{', '.join(unknown)}", hint=f"use one of: {', '.join(s.key for s in self.signals)}")
        return list(dict.fromkeys(out))


def resolve_dbc(ref: str | os.PathLike) -> Path:
    """The file of a DBC reference: a path to an existing file, or a name under ``configs/dbc/`` (``fmtv_j1939``)."""
    candidate = Path(ref)
    if candidate.suffix or candidate.parent != Path("."):
        if candidate.is_file():
            return candidate
        raise ConfigError("DBC file not found", path=candidate, hint="check the path given with --dbc")
    path = configs_root() / "dbc" / f"{ref}.dbc"
    if path.is_file():
        return path
    names = ", ".join(sorted(p.stem for p in (configs_root() / "dbc").glob("*.dbc"))) or "none"
    raise ConfigError(f"no DBC named '{ref}'", path=configs_root() / "dbc",
                      hint=f"use one of: {names}, or give a path to a .dbc file")


def load_database(ref: str | os.PathLike) -> J1939Database:
    """Read a CAN database (a DBC name under configs/dbc/ or a path) and prepare it for J1939 matching.

    Raises ConfigError naming the file when it is missing or cantools cannot parse it (strict mode: overlapping
    signals or signals outside their message are errors).
    """
    import cantools

    path = resolve_dbc(ref)
    try:
        db = cantools.database.load_file(str(path), strict=True)
    except (cantools.database.errors.Error, cantools.database.UnsupportedDatabaseFormatError, OSError,
            UnicodeDecodeError, ValueError) as exc:
        raise ConfigError(f"cannot read the CAN database: {str(exc).splitlines()[0] if str(exc) else exc!r}",
                          path=path, hint="give a valid DBC file") from exc
    if not isinstance(db, cantools.database.can.Database):
        raise ConfigError("not a CAN database", path=path, hint="give a DBC file")
    return prepare_database(db, path=str(path))


def prepare_database(db: cantools.database.can.Database, *, path: str | None = None) -> J1939Database:
    """Index a cantools database by PGN and map its signals to the canonical columns of docs/contract.md §4.

    A signal maps to a §3 row when its message has the row's PGN and its SPN attribute is the row's SPN; a signal
    without an SPN attribute maps when its message PGN, start bit and length are the row's (Intel byte order).
    """
    notes: list[str] = []
    messages: dict[int, cantools.database.can.Message] = {}
    for message in db.messages:
        if not message.is_extended_frame:
            notes.append(f"message {message.name} (0x{message.frame_id:03X}) has an 11-bit id: not J1939, skipped")
            continue
        pgn = pgn_of(message.frame_id)[0]
        if pgn in messages:
            notes.append(f"message {message.name} has PGN {pgn} of {messages[pgn].name}: skipped")
            continue
        messages[pgn] = message

    raw_specs: list[dict] = []
    taken_columns: set[str] = set()
    for pgn, message in messages.items():
        for signal in message.signals:
            spn = signal.spn if signal.spn else None
            row = _CANONICAL_BY_PGN_SPN.get((pgn, spn)) if spn is not None else None
            if row is None and spn is None and signal.byte_order == "little_endian":
                row = _CANONICAL_BY_LAYOUT.get((pgn, signal.start, signal.length))
                if row is not None:
                    notes.append(f"{message.name}.{signal.name} has no SPN attribute: taken as SPN {row.spn} "
                                 f"({row.column}) by its PGN, start bit and length")
                    spn = row.spn
            if row is not None and row.column in taken_columns:
                notes.append(f"{message.name}.{signal.name}: {row.column} already given by another signal")
                row = None
            if row is not None:
                taken_columns.add(row.column)
                if not (math.isclose(signal.scale, row.scale) and math.isclose(signal.offset, row.offset)):
                    notes.append(f"{message.name}.{signal.name} (SPN {row.spn}): scale/offset {signal.scale}/"
                                 f"{signal.offset} differ from docs/contract.md §3 ({row.scale}/{row.offset}); "
                                 "DBC used")
            raw_specs.append(dict(message=message, signal=signal, pgn=pgn, spn=spn, row=row))

    name_count: dict[str, int] = {}
    for r in raw_specs:
        if r["row"] is None:
            name_count[r["signal"].name] = name_count.get(r["signal"].name, 0) + 1
    specs = []
    for r in raw_specs:
        message, signal, row = r["message"], r["signal"], r["row"]
        if row is not None:
            key = row.column
        elif name_count[signal.name] > 1 or signal.name in taken_columns:
            key = f"{message.name}.{signal.name}"
        else:
            key = signal.name
        mux_ids = tuple(signal.multiplexer_ids or ())
        specs.append(SignalSpec(
            key=key, message=message.name, signal=signal.name, pgn=r["pgn"], spn=r["spn"],
            column=None if row is None else row.column,
            unit=row.unit if row is not None else (signal.unit or ""),
            scale=float(signal.scale), offset=float(signal.offset), is_signed=bool(signal.is_signed),
            is_float=bool(signal.is_float),
            is_state=row.is_state if row is not None else (signal.length <= 4 or bool(signal.choices)),
            layout=BitLayout.of(signal.start, signal.length, signal.byte_order),
            multiplexer=signal.multiplexer_signal if mux_ids else None, multiplexer_ids=mux_ids,
            j1939=message.protocol == "j1939" or r["spn"] is not None or row is not None))
    return J1939Database(db=db, messages=messages, signals=tuple(specs), path=path, notes=tuple(notes))


# --------------------------------------------------------------------------------------------------------------
# Bit extraction and validity


def extract_raw(payload: np.ndarray, layout: BitLayout) -> np.ndarray:
    """Raw unsigned bits of one signal in every row of ``payload`` (uint8, shape (n, width)) as uint64.

    Rows shorter than ``layout.end_byte`` must be handled by the caller (their bits past the width read as 0).
    """
    n, width = payload.shape
    mask = np.uint64((1 << layout.length_bits) - 1)
    if width == 8 and layout.end_byte <= 8 and payload.flags.c_contiguous:
        if layout.little_endian:
            word = payload.view("<u8")[:, 0]
            return (word >> np.uint64(8 * layout.first_byte + layout.shift)) & mask
        word = payload.view(">u8")[:, 0].astype(np.uint64)
        return (word >> np.uint64(8 * (8 - layout.end_byte) + layout.shift)) & mask
    cols = np.zeros((n, layout.span_bytes), np.uint64)
    available = min(layout.end_byte, width) - layout.first_byte
    if available > 0:
        cols[:, :available] = payload[:, layout.first_byte:layout.first_byte + available]
    head = min(layout.span_bytes, 8)
    acc = np.zeros(n, np.uint64)
    if layout.little_endian:
        for k in range(head):
            acc |= cols[:, k] << np.uint64(8 * k)
        raw = acc >> np.uint64(layout.shift)
        if layout.span_bytes == 9:  # only a > 56-bit signal not starting on a byte boundary
            raw |= cols[:, 8] << np.uint64(64 - layout.shift)
    else:
        for k in range(head):
            acc = (acc << np.uint64(8)) | cols[:, k]
        if layout.span_bytes == 9:
            raw = (acc << np.uint64(8 - layout.shift)) | (cols[:, 8] >> np.uint64(layout.shift))
        else:
            raw = acc >> np.uint64(layout.shift)
    return raw & mask


@functools.lru_cache(maxsize=64)
def _status_table(length_bits: int, spn: int | None) -> np.ndarray:
    """Status of every top byte (n ≥ 8) or every raw value (n < 8) of a parameter: the rules of the module doc."""
    if length_bits >= 8:
        table = np.full(256, Status.VALID, np.uint8)
        table[0xFB:0xFE] = Status.INDICATOR
        table[0xFE] = Status.ERROR
        table[0xFF] = Status.NOT_AVAILABLE
        if spn in GEAR_SPNS:
            table[0xFB] = Status.PARK
    else:
        table = np.full(1 << length_bits, Status.VALID, np.uint8)
        if length_bits >= 2:
            table[-1] = Status.NOT_AVAILABLE
            table[-2] = Status.ERROR
        for code in SPN_DATA_CODES.get(spn, ()):
            if code < table.size:
                table[code] = Status.VALID
    table.flags.writeable = False
    return table


def raw_status(raw: np.ndarray, length_bits: int, spn: int | None = None) -> np.ndarray:
    """Status codes (:class:`Status`, uint8) of raw values of an unsigned J1939 parameter of ``length_bits`` bits.

    The rules of the module doc (SAE J1939-71 via docs/contract.md §3); ``spn`` selects Park for the gear SPNs
    (raw 0xFB, or top byte 0xFB for a longer gear parameter) and the SPN-specific data codes (SPN 899's 14).
    """
    raw = np.asarray(raw, dtype=np.uint64)
    table = _status_table(length_bits, spn)
    if length_bits > 8:
        return table[(raw >> np.uint64(length_bits - 8)).astype(np.intp)]
    return table[raw.astype(np.intp)]


def physical_values(raw: np.ndarray, spec: SignalSpec) -> np.ndarray:
    """scale × raw + offset [spec.unit] as float64, raw read as the signal's type (unsigned, signed, IEEE float)."""
    length = spec.layout.length_bits
    if spec.is_float:
        if length == 32:
            with np.errstate(invalid="ignore"):  # NaN bit patterns are values like any other here
                number = raw.astype(np.uint32).view(np.float32).astype(np.float64)
        elif length == 64:
            number = raw.view(np.float64)
        else:
            raise UsageError(f"signal {spec.message}.{spec.signal}: float of {length} bits",
                             hint="a float signal has 32 or 64 bits")
    elif spec.is_signed:
        shift = np.uint64(64 - length)  # sign-extend by shifting the sign bit to bit 63 and back (any length)
        signed = (raw.astype(np.uint64) << shift).view(np.int64) >> shift.astype(np.int64)
        number = signed.astype(np.float64)
    else:
        number = raw.astype(np.float64)
    return number * spec.scale + spec.offset


# --------------------------------------------------------------------------------------------------------------
# Transport protocol (TP.BAM)


@dataclass(frozen=True, eq=False)
class BamMessages:
    """Reassembled TP.BAM messages of one PGN.

    timestamp_s : time of the packet that completed each message [s] (the frames' time base).
    source_address : uint8 sender of each. size_bytes : announced message size (TP.CM_BAM bytes 2–3).
    data : uint8 (n, max size), each message's bytes from byte 1, zero past its size.
    """

    pgn: int
    timestamp_s: np.ndarray
    source_address: np.ndarray
    size_bytes: np.ndarray
    data: np.ndarray

    def __len__(self) -> int:
        return int(self.timestamp_s.shape[0])


@dataclass(frozen=True)
class BamDrop:
    """A TP.BAM message that was announced but not reassembled, and why."""

    timestamp_s: float
    source_address: int
    pgn: int
    reason: str


@dataclass(frozen=True, eq=False)
class BamResult:
    """Output of :func:`reassemble_bam`: messages per PGN, the dropped ones, and TP.DT packets outside a session."""

    messages: Mapping[int, BamMessages]
    dropped: tuple[BamDrop, ...] = ()
    stray_packets: int = 0


def reassemble_bam(frames: FrameArrays, *, pgns: Iterable[int] | None = None) -> BamResult:
    """Reassemble broadcast multi-packet messages (TP.CM_BAM + TP.DT, SAE J1939-21 transport protocol).

    Per source address one BAM session is open at a time: a TP.CM_BAM to the global address (control byte 32,
    bytes 2–3 size, byte 4 packet count, bytes 6–8 the PGN packed) opens it, TP.DT packets to the global address
    (byte 1 sequence number 1..count, bytes 2–8 data) fill it in order. A message is dropped, and reported, when a
    packet is out of order or missing, when more than T1 = 0.75 s pass between packets, when a new TP.CM_BAM from the
    same source interrupts it, when the announcement is malformed, or when the log ends first.

    Parameters
    ----------
    frames : all frames of a log (only 29-bit TP.CM/TP.DT frames are looked at; the loop runs over those only).
    pgns : keep and report only messages of these PGNs (None: all).
    """
    pgn, source, _ = pgn_of(frames.can_id)
    return _reassemble_bam(frames, _j1939_pgns(frames, pgn), source, pgns)


def _j1939_pgns(frames: FrameArrays, pgn: np.ndarray) -> np.ndarray:
    """PGN of each frame, or NO_PGN for an 11-bit frame (which never matches)."""
    return np.where(np.asarray(frames.extended, bool), pgn, np.uint32(NO_PGN))


def _reassemble_bam(frames: FrameArrays, pgn: np.ndarray, source: np.ndarray, pgns) -> BamResult:
    """:func:`reassemble_bam` on PGNs and sources already computed (``pgn`` NO_PGN for 11-bit frames)."""
    wanted = None if pgns is None else {int(p) for p in pgns}
    idx = np.flatnonzero((pgn == PGN_TP_CM) | (pgn == PGN_TP_DT))
    dest = (frames.can_id[idx] >> 8) & 0xFF
    is_cm = (pgn[idx] == PGN_TP_CM) & (frames.data[idx, 0] == TP_CM_BAM)
    keep = (dest == GLOBAL_ADDRESS) & (is_cm | (pgn[idx] == PGN_TP_DT))
    idx, is_cm = idx[keep], is_cm[keep]
    order = np.argsort(frames.timestamp_s[idx], kind="stable")
    idx, is_cm = idx[order], is_cm[order]

    sessions: dict[int, dict] = {}
    done: dict[int, list[tuple[float, int, bytes]]] = {}
    dropped: list[BamDrop] = []
    stray = 0

    def drop(sa: int, session: dict, reason: str) -> None:
        if wanted is None or session["pgn"] in wanted:
            dropped.append(BamDrop(session["t0"], sa, session["pgn"], reason))

    times, data, cm_flags, sources = frames.timestamp_s[idx], frames.data[idx], is_cm, source[idx]
    for t, row, cm, sa in zip(times.tolist(), data, cm_flags.tolist(), sources.tolist(), strict=True):
        if cm:
            if sa in sessions:
                drop(sa, sessions.pop(sa), "interrupted by a new TP.CM_BAM from the same source")
            size = int(row[1]) | int(row[2]) << 8
            count = int(row[3])
            session = {"pgn": int(row[5]) | int(row[6]) << 8 | int(row[7]) << 16, "t0": t, "t": t, "size": size,
                       "count": count, "next": 1, "chunks": []}
            if not (TP_MIN_SIZE_BYTES <= size <= TP_MAX_SIZE_BYTES) or count != -(-size // TP_DT_PAYLOAD_BYTES):
                drop(sa, session, f"malformed TP.CM_BAM: {size} bytes in {count} packets")
            else:
                sessions[sa] = session
            continue
        session = sessions.get(sa)
        if session is None:
            stray += 1
            continue
        seq = int(row[0])
        if t - session["t"] > TP_TIMEOUT_T1_S:
            drop(sa, sessions.pop(sa), f"timeout: {t - session['t']:.3f} s between packets {session['next'] - 1} "
                                       f"and {seq}")
            stray += 1
            continue
        if seq != session["next"]:
            what = "missing" if seq > session["next"] else "out of order or repeated"
            drop(sa, sessions.pop(sa), f"packet {seq} where {session['next']} was expected ({what})")
            continue
        session["chunks"].append(row[1:].tobytes())
        session["t"] = t
        session["next"] += 1
        if seq == session["count"]:
            sessions.pop(sa)
            if wanted is None or session["pgn"] in wanted:
                payload = b"".join(session["chunks"])[:session["size"]]
                done.setdefault(session["pgn"], []).append((t, sa, payload))
    for sa, session in sessions.items():
        drop(sa, session, f"incomplete at the end of the log ({session['next'] - 1} of {session['count']} packets)")

    messages = {}
    for p, items in done.items():
        width = max(len(x[2]) for x in items)
        buf = np.zeros((len(items), width), np.uint8)
        for i, (_, _, payload) in enumerate(items):
            buf[i, :len(payload)] = np.frombuffer(payload, np.uint8)
        messages[p] = BamMessages(p, np.array([x[0] for x in items], np.float64),
                                  np.array([x[1] for x in items], np.uint8),
                                  np.array([len(x[2]) for x in items], np.uint16), buf)
    return BamResult(messages, tuple(sorted(dropped, key=lambda d: d.timestamp_s)), stray)


# --------------------------------------------------------------------------------------------------------------
# Decoding


@dataclass(frozen=True, eq=False)
class SignalSeries:
    """One decoded signal from one source.

    time_s : [s] sample times (the frames' time base: epoch or relative, see DecodedSignals.epoch), ascending.
    values : float64 in ``unit``; NaN wherever status is not VALID (indicator, error, not available, Park).
    status : uint8 :class:`Status` codes. source_addresses : uint8 sender of each sample (all ``source_address``).
    source_address : the source chosen. valid_by_source : source address → number of VALID samples it sent,
        for every source that sent this PGN (the basis of the choice). chosen_by : "most valid" or "given".
    """

    key: str
    message: str
    signal: str
    pgn: int
    spn: int | None
    column: str | None
    unit: str
    is_state: bool
    source_address: int
    valid_by_source: Mapping[int, int]
    chosen_by: str
    time_s: np.ndarray
    values: np.ndarray
    status: np.ndarray
    source_addresses: np.ndarray

    def __len__(self) -> int:
        return int(self.time_s.shape[0])

    @property
    def valid(self) -> np.ndarray:
        """True where the sample is a number."""
        return self.status == Status.VALID

    @property
    def park(self) -> np.ndarray:
        """True where a gear SPN says Park (raw 0xFB); those samples are NaN in ``values``."""
        return self.status == Status.PARK


@dataclass(frozen=True, eq=False)
class DecodedSignals(Mapping[str, SignalSeries]):
    """Decoded signals by key (canonical column of docs/contract.md §4, else DBC signal name), in database order.

    Only signals with at least one sample from the chosen source are present. ``notes`` says why others are not,
    which source was chosen where several sent a PGN, and what the database load noted. ``bam`` is the TP.BAM
    reassembly (its ``dropped`` messages are reported there).
    """

    series: Mapping[str, SignalSeries]
    epoch: bool = False
    notes: tuple[str, ...] = ()
    bam: BamResult = field(default_factory=lambda: BamResult({}))

    def __getitem__(self, key: str) -> SignalSeries:
        return self.series[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self.series)

    def __len__(self) -> int:
        return len(self.series)


def as_database(db) -> J1939Database:
    """``db`` as the decoder's database: a J1939Database as it is, a cantools database prepared (the DBC read
    once, then kept by the caller for every chunk of a log)."""
    if isinstance(db, J1939Database):
        return db
    import cantools

    if isinstance(db, cantools.database.can.Database):
        return prepare_database(db)
    raise TypeError(f"expected a J1939Database or a cantools CAN database, got {type(db).__name__}")


def _present(spec: SignalSpec, rows: _PgnRows, by_name: Mapping[str, SignalSpec], cache: dict) -> np.ndarray | None:
    """Where the row holds the signal (its bytes within the row's length, its multiplexer selecting it); None when
    every row does."""
    ok = None if rows.min_length_bytes >= spec.layout.end_byte else rows.length_bytes >= spec.layout.end_byte
    if spec.multiplexer is not None:
        mux = by_name[spec.multiplexer]
        if mux.signal not in cache:
            cache[mux.signal] = extract_raw(rows.payload, mux.layout)
        selected = np.isin(cache[mux.signal], np.array(spec.multiplexer_ids, np.uint64))
        mux_present = _present(mux, rows, by_name, cache)
        for part in (ok, mux_present):
            if part is not None:
                selected &= part
        ok = selected
    return ok


@dataclass(frozen=True, eq=False)
class _PgnRows:
    """The frames (and reassembled messages) of one PGN, in time order."""

    time_s: np.ndarray
    source_address: np.ndarray  # uint8
    length_bytes: np.ndarray  # DLC, or the reassembled size
    payload: np.ndarray  # uint8 (n, width ≥ 8), C-contiguous
    senders: tuple[int, ...]

    @property
    def min_length_bytes(self) -> int:
        return int(self.length_bytes.min()) if self.length_bytes.size else 0

    @classmethod
    def gather(cls, frames: FrameArrays, rows: np.ndarray, multi: BamMessages | None) -> _PgnRows:
        time_s = frames.timestamp_s[rows]
        sa = (frames.can_id[rows] & 0xFF).astype(np.uint8)
        length = frames.dlc[rows].astype(np.int64)
        payload = np.ascontiguousarray(np.take(frames.data, rows, axis=0))
        if multi is not None:
            merged = np.zeros((rows.size + len(multi), max(8, multi.data.shape[1])), np.uint8)
            merged[:rows.size, :8] = payload
            merged[rows.size:, :multi.data.shape[1]] = multi.data
            payload = merged
            time_s = np.concatenate([time_s, multi.timestamp_s])
            sa = np.concatenate([sa, multi.source_address])
            length = np.concatenate([length, multi.size_bytes.astype(np.int64)])
        if time_s.size > 1 and np.any(time_s[1:] < time_s[:-1]):
            order = np.argsort(time_s, kind="stable")
            time_s, sa, length, payload = time_s[order], sa[order], length[order], payload[order]
        if sa.size and sa.min() == sa.max():  # the usual case: one sender, no np.unique sort needed
            return cls(time_s, sa, length, payload, (int(sa[0]),))
        return cls(time_s, sa, length, payload, tuple(int(a) for a in np.unique(sa)))


def _given_source(pgn: int, source_address) -> int | None:
    given = source_address.get(pgn) if isinstance(source_address, Mapping) else source_address
    return None if given is None else int(given)


def _decode_signal(spec: SignalSpec, rows: _PgnRows, by_name, cache, source_address, notes: list[str],
                   explicit: bool) -> SignalSeries | None:
    """One signal from the rows of its PGN: extract, classify, choose the source, keep that source's samples."""
    present = _present(spec, rows, by_name, cache)
    raw = extract_raw(rows.payload, spec.layout)
    status = (raw_status(raw, spec.layout.length_bits, spec.spn) if spec.j1939_ranges
              else np.zeros(raw.shape, np.uint8))
    valid = status == Status.VALID
    if present is not None:
        valid &= present
    sa = rows.source_address
    if len(rows.senders) == 1:
        valid_by_source = {rows.senders[0]: int(np.count_nonzero(valid))}
        frame_counts = {rows.senders[0]: int(raw.size if present is None else np.count_nonzero(present))}
    else:
        counts = np.bincount(sa[valid], minlength=256)
        frames_per_sa = np.bincount(sa if present is None else sa[present], minlength=256)
        valid_by_source = {a: int(counts[a]) for a in rows.senders}
        frame_counts = {a: int(frames_per_sa[a]) for a in rows.senders}
    chosen = _given_source(spec.pgn, source_address)
    how = "given" if chosen is not None else "most valid"
    if chosen is None:  # most valid samples, then most frames, then the lowest address
        chosen = max(rows.senders, key=lambda a: (valid_by_source[a], frame_counts[a], -a))
    if frame_counts.get(chosen, 0) == 0:
        if how == "given":
            have = ", ".join(f"0x{a:02X}" for a in rows.senders)
            notes.append(f"{spec.key}: no frames of PGN {spec.pgn} from the given source 0x{chosen:02X} "
                         f"(sources: {have})")
        elif explicit:
            notes.append(f"{spec.key}: not in any frame of PGN {spec.pgn} (frames too short or multiplexed away)")
        return None
    if len(rows.senders) > 1:
        listing = ", ".join(f"0x{a:02X}: {n} valid" for a, n in valid_by_source.items())
        notes.append(f"{spec.key}: PGN {spec.pgn} sent by {len(rows.senders)} sources ({listing}); "
                     f"took 0x{chosen:02X} ({how})")
    keep = present
    if len(rows.senders) > 1:
        keep = sa == chosen if keep is None else keep & (sa == chosen)
    take = (lambda a: a.copy()) if keep is None else (lambda a: a[keep])
    status = take(status)
    values = physical_values(raw if keep is None else raw[keep], spec)
    values[status != Status.VALID] = np.nan
    return SignalSeries(
        key=spec.key, message=spec.message, signal=spec.signal, pgn=spec.pgn, spn=spec.spn, column=spec.column,
        unit=spec.unit, is_state=spec.is_state, source_address=chosen, valid_by_source=valid_by_source,
        chosen_by=how, time_s=take(rows.time_s), values=values, status=status,
        source_addresses=take(rows.source_address))


def decode(frames: FrameArrays, db, *, signals: Iterable[str] | None = None,
           source_address: int | Mapping[int, int] | None = None) -> DecodedSignals:
    """Decode J1939 signals from bulk frames, all frames of a PGN at once.

    Parameters
    ----------
    frames : the frames of a log (11-bit frames are ignored: J1939 is 29-bit).
    db : a :class:`J1939Database` (from :func:`load_database`) or a cantools CAN database.
    signals : keys, canonical columns, DBC signal names or ``MESSAGE.SIGNAL`` to decode (None: every signal of the
        database). An unknown name is a UsageError.
    source_address : the source to take, for every PGN (int) or per PGN (mapping PGN → address; PGNs not in it are
        chosen automatically). Automatic choice: per signal, the source with the most VALID samples (ties: more
        frames, then the lower address). Samples of other sources never enter the series.

    Frames match by PGN (:func:`pgn_of`); TP.BAM messages of the database's PGNs are reassembled
    (:func:`reassemble_bam`) and decoded with the single frames of their PGN. A signal is decoded where all its
    bytes are within the frame's DLC (or the reassembled size) and its multiplexer, if any, selects it. Values are
    scale × raw + offset, with the J1939 ranges of the module doc applied to unsigned integer signals.
    """
    jdb = as_database(db)
    specs = list(jdb.signals) if signals is None else jdb.resolve(signals)
    notes = list(jdb.notes)
    pgn_all, sa_all, _ = pgn_of(frames.can_id)
    pgn_all = _j1939_pgns(frames, pgn_all)
    wanted_pgns = list(dict.fromkeys(s.pgn for s in specs))
    bam = _reassemble_bam(frames, pgn_all, sa_all, wanted_pgns)
    for d in bam.dropped:
        notes.append(f"TP.BAM PGN {d.pgn} from 0x{d.source_address:02X} at {d.timestamp_s:.3f} s dropped: {d.reason}")

    by_name: dict[str, dict[str, SignalSpec]] = {}
    for spec in jdb.signals:
        by_name.setdefault(spec.message, {})[spec.signal] = spec
    series: dict[str, SignalSeries] = {}
    for p in wanted_pgns:
        index = np.flatnonzero(pgn_all == p)
        multi = bam.messages.get(p)
        if index.size == 0 and multi is None:
            if signals is not None:
                notes.append(f"PGN {p} ({jdb.messages[p].name}): no frames")
            continue
        rows = _PgnRows.gather(frames, index, multi)
        cache: dict[str, np.ndarray] = {}
        for spec in (s for s in specs if s.pgn == p):
            decoded = _decode_signal(spec, rows, by_name[spec.message], cache, source_address, notes,
                                     explicit=signals is not None)
            if decoded is not None:
                series[spec.key] = decoded
    order = {s.key: i for i, s in enumerate(jdb.signals)}
    series = dict(sorted(series.items(), key=lambda kv: order[kv[0]]))
    return DecodedSignals(series, epoch=frames.epoch, notes=tuple(notes), bam=bam)
