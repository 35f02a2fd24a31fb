"""Every signal of a CAN database, one table per message (issue 21): what a DBC user expects from cantools or
asammdf's bus-logging export, computed over all frames of a message at once.

- A message of the J1939 protocol (cantools' ``message.protocol``: the DBC's ``ProtocolType "J1939"`` with
  ``VFrameFormat J1939PG``) matches every frame of its PGN, whatever the source address and priority; its table
  has a ``source_address`` column. Its unsigned integer signals take the J1939 ranges: "error" and "not
  available" raw values are missing (NaN), as ``fmtvproc.j1939`` decodes them.
- Any other message matches frames of its exact arbitration id and frame format (11- or 29-bit) and is decoded
  as cantools decodes it: scale × raw + offset, signed and IEEE float signals, Intel and Motorola order, no
  range rule.
- A J1939 message longer than 8 bytes (EC1's 39, say) is sent with the transport protocol: its TP.BAM sessions
  (TP.CM_BAM + TP.DT, ``fmtvproc.j1939.reassemble_bam``) are reassembled and each message is a row at the time of
  its last packet. A session is reassembled within one chunk of frames (``CHUNK_FRAMES`` of the reader, 1 M): one
  that straddles a chunk's end is lost, as in the canonical decode.
- A signal is missing where its bytes lie past the frame's data length (a reassembled message's announced size),
  or where its multiplexer does not select it. Values are numbers; a signal's choices (value tables) and units
  travel as metadata.

Pure: frames in, arrays out (``fmtvproc.stages.decode`` reads the files and writes the tables).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fmtvproc.canlog.frames import FrameArrays
from fmtvproc.j1939 import (
    BitLayout,
    SignalSpec,
    Status,
    extract_raw,
    pgn_of,
    physical_values,
    raw_status,
    reassemble_bam,
)

#: a column name of every message table besides its signals
TIME, SOURCE = "time_s", "source_address"
#: the column of the exported tables that names each row's bus (``FrameArrays.buses``): each bus is decoded alone
BUS = "bus"


@dataclass(frozen=True)
class MessageSpec:
    name: str
    frame_id: int  # as the DBC gives it (29 or 11 bits)
    extended: bool
    pgn: int | None  # J1939: frames match by PGN; None: by the exact id
    signals: tuple[SignalSpec, ...]
    units: dict  # signal -> unit ("" when the DBC gives none)
    choices: dict  # signal -> {raw value: name}, for the signals with a value table
    senders: tuple[str, ...] = ()
    length: int = 8  # [bytes] the DBC's message length

    @property
    def j1939(self) -> bool:
        return self.pgn is not None

    @property
    def multi_packet(self) -> bool:
        """A J1939 message longer than a frame: it travels by the transport protocol (TP.BAM)."""
        return self.j1939 and self.length > 8


def message_specs(db) -> list[MessageSpec]:
    """The messages of a cantools database with their signals in the decoder's form (``fmtvproc.j1939``)."""
    out = []
    for message in db.messages:
        j1939 = message.protocol == "j1939" and message.is_extended_frame
        pgn = int(pgn_of(message.frame_id)[0]) if j1939 else None
        specs = []
        for s in message.signals:
            mux_ids = tuple(s.multiplexer_ids or ())
            specs.append(SignalSpec(
                key=s.name, message=message.name, signal=s.name, pgn=pgn if pgn is not None else -1,
                spn=s.spn if j1939 and s.spn else None, column=None, unit=s.unit or "", scale=float(s.scale),
                offset=float(s.offset), is_signed=bool(s.is_signed), is_float=bool(s.is_float),
                is_state=bool(s.choices) or s.length <= 4,
                layout=BitLayout.of(s.start, s.length, s.byte_order),
                multiplexer=s.multiplexer_signal if mux_ids else None, multiplexer_ids=mux_ids, j1939=j1939))
        out.append(MessageSpec(
            name=message.name, frame_id=int(message.frame_id), extended=bool(message.is_extended_frame), pgn=pgn,
            signals=tuple(specs), units={s.name: s.unit or "" for s in message.signals},
            choices={s.name: {int(k): str(v) for k, v in s.choices.items()} for s in message.signals if s.choices},
            senders=tuple(message.senders or ()), length=int(message.length)))
    return out


def _rows(frames: FrameArrays, spec: MessageSpec, pgn: np.ndarray | None) -> np.ndarray:
    if spec.j1939:
        return np.flatnonzero(frames.extended & (pgn == spec.pgn))
    return np.flatnonzero((frames.extended == spec.extended) & (frames.can_id == spec.frame_id))


def _present(sig: SignalSpec, by_name: dict, payload: np.ndarray, dlc: np.ndarray, cache: dict) -> np.ndarray:
    """Where a row holds the signal: its bytes within the DLC and its multiplexer (itself present) selecting it."""
    ok = dlc >= sig.layout.end_byte
    if sig.multiplexer is not None:
        mux = by_name[sig.multiplexer]
        if mux.signal not in cache:
            cache[mux.signal] = extract_raw(payload, mux.layout)
        ok = ok & np.isin(cache[mux.signal], np.array(sig.multiplexer_ids, np.uint64)) & \
            _present(mux, by_name, payload, dlc, cache)
    return ok


def decode_message(frames: FrameArrays, spec: MessageSpec, pgn: np.ndarray | None = None) -> dict | None:
    """The columns of one message over ``frames`` (time, the J1939 source address, every signal as float64), in
    the frames' order; None when no frame is the message's. ``pgn``: the frames' PGNs, when already computed."""
    if spec.j1939 and pgn is None:
        pgn = pgn_of(frames.can_id)[0]
    rows = _rows(frames, spec, pgn)
    if rows.size == 0:
        return None
    return decode_payloads(spec, frames.timestamp_s[rows], frames.can_id[rows] & 0xFF,
                           np.ascontiguousarray(frames.data[rows]), frames.dlc[rows])


def decode_payloads(spec: MessageSpec, time_s: np.ndarray, source: np.ndarray, payload: np.ndarray,
                    length: np.ndarray) -> dict:
    """The columns of one message from its payloads (rows x bytes, single frames or reassembled messages), their
    times, J1939 source addresses and data lengths [bytes]."""
    dlc = np.asarray(length).astype(np.int64)
    out = {TIME: np.asarray(time_s).astype(np.float64)}
    if spec.j1939:
        out[SOURCE] = np.asarray(source).astype(np.uint8)
    by_name = {s.signal: s for s in spec.signals}
    cache: dict = {}
    for sig in spec.signals:
        raw = extract_raw(payload, sig.layout)
        values = physical_values(raw, sig)
        missing = ~_present(sig, by_name, payload, dlc, cache)
        if sig.j1939_ranges:
            missing |= raw_status(raw, sig.layout.length_bits, sig.spn) != Status.VALID
        values[missing] = np.nan
        out[sig.signal] = values
    return out


def decode_all(frames: FrameArrays, specs: list[MessageSpec]) -> dict[str, dict]:
    """Every message of ``specs`` that has frames: name -> its columns (``decode_message``; a multi-packet message
    from its reassembled TP.BAM sessions)."""
    pgn = pgn_of(frames.can_id)[0] if any(s.j1939 for s in specs) else None
    long = {s.pgn for s in specs if s.multi_packet}
    bam = reassemble_bam(frames, pgns=sorted(long)).messages if long else {}
    out = {}
    for spec in specs:
        if spec.multi_packet:
            got = bam.get(spec.pgn)
            cols = None if got is None or not len(got) else decode_payloads(
                spec, got.timestamp_s, got.source_address, got.data, got.size_bytes)
        else:
            cols = decode_message(frames, spec, pgn)
        if cols is not None:
            out[spec.name] = cols
    return out
