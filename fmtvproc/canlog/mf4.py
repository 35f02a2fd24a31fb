"""ASAM MDF 4 (MF4) bus logging files, as CANedge loggers write them, read in bulk through asammdf.

CAN bus logging (ASAM MDF 4.1 "bus logging") stores frames in channel groups flagged as bus events whose
channels are the fields of a ``CAN_DataFrame`` structure: ``CAN_DataFrame.ID``, ``.IDE``, ``.DLC``,
``.DataLength``, ``.DataBytes`` (``.BusChannel``, ``.Dir``, ``.EDL`` ...). Older CANedge firmware (and python-can's
MF4Writer) writes one ``CAN_DataFrame`` group for everything; newer firmware (01.07) splits the frames into groups
by bus, direction, identifier type and CAN FD (``CAN1_Rx_IDE``, ``CAN9_Rx`` ...), where IDE is a virtual channel
whose value comes from its conversion. Both layouts are read: every bus-event group with a ``CAN_DataFrame``
channel, in chunks of records cut into fields with numpy, through the channels' conversions (so virtual
channels read right), merged in time order the way python-can's MF4Reader merges them (groups' records
interleaved by timestamp, ties in group order). Groups of
``CAN_RemoteFrame`` and ``CAN_ErrorFrame`` records are counted, other bus events (LIN) are counted as other
records; CAN FD frames (EDL set, or more than 8 data bytes) are skipped and counted.

Timestamps are seconds from the header's start time, which MDF 4 stores with its time zone: the reader returns
epoch time (start + offset), unless the start time is 1970-01-01 (a logger without a clock, or relative frames
written by :func:`write_mf4`), which gives relative time.

Each frame keeps its bus: ``CAN_DataFrame.BusChannel`` where the group has it, else the bus its group's name or
source states (``CAN1``), as labels '1', '9' (FrameArrays.buses); the CANedge sample files carry J1939 on CAN1
and 11-bit frames of another bus (CAN9, the logger's internal GNSS/IMU bus, or CAN2).

The writer writes one ``CAN_DataFrame`` group (each frame's BusChannel its bus's number, Rx) without compression;
the start time is the earliest frame's millisecond (UTC) for epoch frames and 1970-01-01 for relative frames; the
file history block carries the same time, so the same frames give the same bytes (for one asammdf version, whose
name and version go into the file). Resolution: float64 offsets in the file, about 0.2 us for epoch times.
"""

from __future__ import annotations

import contextlib
import gc
import io
import logging
import re
import struct
import sys
import zlib
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np

from fmtvproc.canlog.frames import NO_BUS, FrameArrays
from fmtvproc.canlog.read import MAX_EXT_ID, ReadContext, timestamps_origin

#: bytes of records read from a channel group at a time
FRAGMENT_BYTES = 16 << 20
_FLAG_CG_BUS_EVENT = 0x02
_FIELDS = ("CAN_DataFrame.ID", "CAN_DataFrame.IDE", "CAN_DataFrame.DLC", "CAN_DataFrame.DataLength",
           "CAN_DataFrame.DataBytes")
_DTYPE = np.dtype([("CAN_DataFrame.BusChannel", "<u1"), ("CAN_DataFrame.ID", "<u4"), ("CAN_DataFrame.IDE", "<u1"),
                   ("CAN_DataFrame.DLC", "<u1"), ("CAN_DataFrame.DataLength", "<u1"),
                   ("CAN_DataFrame.DataBytes", "u1", (8,)), ("CAN_DataFrame.Dir", "<u1")])


def _asammdf():
    try:
        import asammdf  # noqa: F401  (imported lazily: it takes a while)
        from asammdf import MDF
    except ImportError as exc:  # pragma: no cover - a dependency of the package
        raise ImportError("reading and writing MF4 files needs the asammdf package") from exc
    logging.getLogger("asammdf").setLevel(logging.CRITICAL)  # damaged files are reported by us
    return MDF


@contextlib.contextmanager
def _quiet_partial_objects():
    """Silence the 'Exception ignored in MDF4.__del__' that asammdf prints when its constructor fails half way
    (the half-built object has no file to close); other unraisable exceptions pass to the usual hook."""
    previous = sys.unraisablehook

    def hook(unraisable):
        if not (isinstance(unraisable.exc_value, AttributeError) and "MDF4" in repr(unraisable.object)):
            previous(unraisable)

    sys.unraisablehook = hook
    try:
        yield
        gc.collect()
    finally:
        sys.unraisablehook = previous


def _layout_problem(group, names: list[str], file_size: int) -> str | None:
    """Why the channel layout of a group cannot be read safely (asammdf's C helpers trust it), or None."""
    cg = group.channel_group
    record = int(cg.samples_byte_nr)
    if record <= 0 or record > 1 << 16:
        return f"record size {record} bytes"
    if int(cg.cycles_nr) * (record + int(cg.invalidation_bytes_nr)) > 64 * max(file_size, 1):
        return f"{cg.cycles_nr} records cannot fit in the file"
    for ch in group.channels:
        if ch.name not in names and ch.channel_type != 2:
            continue
        if ch.channel_type in (3, 6):  # virtual: no bytes in the record
            continue
        nbytes = 8 if ch.channel_type == 1 else (int(ch.bit_offset) + int(ch.bit_count) + 7) // 8
        if ch.channel_type not in (0, 1, 2) or int(ch.byte_offset) + nbytes > record or nbytes == 0:
            return f"channel {ch.name} lies outside the {record}-byte record"
        if ch.data_type != 10 and int(ch.bit_count) > 64:
            return f"channel {ch.name} has {ch.bit_count} bits"
    return None


def _groups(mdf, ctx: ReadContext, file_size: int) -> list[tuple[int, set[str]]]:
    """Indices and channel names of the CAN data frame groups; counts the remote, error and other groups."""
    found = []
    for index, group in enumerate(mdf.groups):
        cg = group.channel_group
        if not (cg.flags & _FLAG_CG_BUS_EVENT) or cg.cycles_nr == 0:
            continue
        names = {ch.name for ch in group.channels}
        if "CAN_DataFrame" in names and set(_FIELDS[:2]) <= names and "CAN_DataFrame.DataBytes" in names:
            problem = _layout_problem(group, [*_FIELDS, "CAN_DataFrame.EDL"], file_size)
            if problem is not None:
                ctx.bad(None, f"channel group {index} ({cg.acq_name or 'CAN_DataFrame'}) is damaged: {problem}",
                        hint="use --skip-bad to read the other channel groups")
                continue
            found.append((index, names))
        elif "CAN_RemoteFrame" in names:
            ctx.count("remote", int(cg.cycles_nr))
        elif "CAN_ErrorFrame" in names:
            ctx.count("error", int(cg.cycles_nr))
        else:
            ctx.count("other", int(cg.cycles_nr))
    return found


def _raw_channel(recs: np.ndarray, ch, first_record: int) -> np.ndarray:
    """Raw values of one channel from records (n, record size) as uint64/int64/float64 or bytes (n, k)."""
    n = recs.shape[0]
    if ch.channel_type in (3, 6):  # virtual: the record index
        return np.arange(first_record, first_record + n, dtype=np.float64)
    bo, bit_offset, bit_count, dt = int(ch.byte_offset), int(ch.bit_offset), int(ch.bit_count), int(ch.data_type)
    if ch.channel_type == 1:  # VLSD: a 64-bit offset into the signal data
        return recs[:, bo:bo + 8].copy().view("<u8").reshape(-1)
    if dt == 10:
        return recs[:, bo:bo + bit_count // 8]
    nbytes = (bit_offset + bit_count + 7) // 8
    cols = recs[:, bo:bo + nbytes].astype(np.uint64)
    value = np.zeros(n, np.uint64)
    order = range(nbytes) if dt in (0, 2, 4) else range(nbytes - 1, -1, -1)
    for shift, k in enumerate(order):
        value |= cols[:, k] << np.uint64(8 * shift)
    if dt in (4, 5):
        if bit_offset or bit_count not in (32, 64):
            raise ValueError(f"float channel {ch.name} of {bit_count} bits")
        return (value.astype(np.uint32).view(np.float32) if bit_count == 32 else value.view(np.float64)).astype(
            np.float64)
    value = (value >> np.uint64(bit_offset)) & np.uint64((1 << bit_count) - 1 if bit_count < 64 else 2 ** 64 - 1)
    if dt in (2, 3) and 0 < bit_count < 64:
        sign = np.uint64(1 << (bit_count - 1))
        return (value ^ sign).astype(np.int64) - np.int64(1 << (bit_count - 1))
    if dt not in (0, 1, 2, 3):
        raise ValueError(f"channel {ch.name} has data type {dt}")
    return value


def _physical(values: np.ndarray, ch) -> np.ndarray:
    """Values through the channel's conversion (if any) as float64."""
    if ch.conversion is not None:
        values = ch.conversion.convert(values)
    return np.asarray(values, dtype=np.float64)


def _vlsd_bytes(signal: np.ndarray, offsets: np.ndarray, width: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """The first ``width`` bytes and the length of each length-prefixed sample at ``offsets`` of the signal data."""
    n = offsets.size
    size = signal.size
    o = offsets.astype(np.int64)
    o[(offsets > np.uint64(size)) | (o < 0)] = size  # out of range: read as empty
    length = np.zeros(n, np.int64)
    ok = o + 4 <= size
    for k in range(4):
        length[ok] |= signal[o[ok] + k].astype(np.int64) << (8 * k)
    length = np.where(ok, np.minimum(length, np.maximum(size - o - 4, 0)), 0)
    data = np.zeros((n, width), np.uint8)
    for k in range(width):
        rows = np.flatnonzero(length > k)
        data[rows, k] = signal[o[rows] + 4 + k]
    return data, length


def _group_bus(cg) -> str:
    """The bus a group's name or source states (CANedge: ``CAN1_Rx_IDE``, source ``CAN1``): '1', or NO_BUS."""
    names = [cg.acq_name or ""]
    src = getattr(cg, "acq_source", None)
    if src is not None:
        names += [getattr(src, "name", "") or "", getattr(src, "path", "") or ""]
    for name in names:
        m = re.match(r"CAN(\d+)", name)
        if m:
            return str(int(m.group(1)))
    return NO_BUS


def _bus_channel(recs: np.ndarray, by_name: dict, first: int, group_bus: str, n: int
                 ) -> tuple[np.ndarray, tuple[str, ...]]:
    """Each record's bus as (index, labels): ``CAN_DataFrame.BusChannel`` where the group has it (as asammdf's
    bus-logging export reads it), else the group's own bus."""
    entry = by_name.get("CAN_DataFrame.BusChannel")
    if entry is None:
        return np.zeros(n, np.uint16), (group_bus,)
    values = np.nan_to_num(_physical(_raw_channel(recs, entry[1], first), entry[1]), nan=0.0).astype(np.int64)
    uniq, inverse = np.unique(values, return_inverse=True)
    return inverse.astype(np.uint16).reshape(n), tuple(str(int(u)) for u in uniq)


def _read_group(mdf, index: int, names: set[str], ctx: ReadContext, start_s: float):
    """(frames, running-maximum timestamps) of one group, in chunks of about RECORD_CHUNK records.

    Records are read as bytes through asammdf and the fields cut out with numpy; asammdf's own C extraction is
    not used, because it trusts the channel layout of damaged files and can crash the interpreter."""
    raw = getattr(mdf, "_mdf", mdf)
    group = raw.groups[index]
    cg = group.channel_group
    by_name = {ch.name: (k, ch) for k, ch in enumerate(group.channels)}
    master = next((ch for ch in group.channels if ch.channel_type in (2, 3)), None)
    if master is None:
        ctx.bad(None, f"channel group {index} has no time channel")
        return
    record = int(cg.samples_byte_nr) + (0 if group.uses_ld else int(cg.invalidation_bytes_nr))
    edl = by_name.get("CAN_DataFrame.EDL")
    k_bytes, c_bytes = by_name["CAN_DataFrame.DataBytes"]
    signal = None
    if c_bytes.channel_type == 1:
        signal = np.frombuffer(raw._load_signal_data(group, k_bytes), np.uint8)
    group_bus = _group_bus(cg)
    high = -np.inf
    try:
        fragments = raw._load_data(group, record_offset=0, record_count=None)
        for fragment in fragments:
            buf = np.frombuffer(fragment.data, np.uint8)
            n = buf.size // record if record else 0
            if n == 0:
                continue
            recs = buf[:n * record].reshape(n, record)
            first = int(fragment.record_offset)
            ts = _physical(_raw_channel(recs, master, first), master) + start_s
            can_id = _raw_channel(recs, by_name["CAN_DataFrame.ID"][1], first)
            ide = _physical(_raw_channel(recs, by_name["CAN_DataFrame.IDE"][1], first), by_name["CAN_DataFrame.IDE"][1])
            c_len = by_name.get("CAN_DataFrame.DataLength", by_name.get("CAN_DataFrame.DLC"))[1]
            length = _physical(_raw_channel(recs, c_len, first), c_len)
            if signal is not None:
                data8, vl = _vlsd_bytes(signal, _raw_channel(recs, c_bytes, first))
                length = np.minimum(length, vl)
            else:
                raw_bytes = _raw_channel(recs, c_bytes, first)
                data8 = np.zeros((n, 8), np.uint8)
                data8[:, :min(8, raw_bytes.shape[1])] = raw_bytes[:, :8]
            fd = length > 8
            if edl is not None:
                fd |= _physical(_raw_channel(recs, edl[1], first), edl[1]) != 0
            ctx.count("fd", int(fd.sum()))
            keep = ~fd & np.isfinite(ts)
            dl = np.clip(np.nan_to_num(length), 0, 8).astype(np.uint8)
            data8[np.arange(8)[None, :] >= dl[:, None]] = 0
            ids = (can_id.astype(np.uint64) & np.uint64(MAX_EXT_ID)).astype(np.uint32)
            channel, buses = _bus_channel(recs, by_name, first, group_bus, n)
            frames = FrameArrays(ts[keep], ids[keep], (ide != 0)[keep], dl[keep], data8[keep],
                                 channel=channel[keep], buses=buses)
            run = np.maximum.accumulate(np.maximum(frames.timestamp_s, high)) if len(frames) else frames.timestamp_s
            if run.size:
                high = float(run[-1])
            yield frames, run
    except (ValueError, TypeError, KeyError, IndexError, OSError, EOFError, zlib.error, struct.error) as exc:
        ctx.bad(None, f"cannot read the records of channel group {index}: {type(exc).__name__}: {exc}",
                hint="use --skip-bad to read the other channel groups")


def _merge(sources: list) -> object:
    """Merge per-group chunk streams in time order (by running-maximum timestamps), bounded memory."""
    bufs: list[tuple[FrameArrays, np.ndarray] | None] = [None] * len(sources)
    done = [False] * len(sources)

    def refill(k: int) -> None:
        while bufs[k] is None and not done[k]:
            try:
                frames, run = next(sources[k])
            except StopIteration:
                done[k] = True
                return
            if len(frames):
                bufs[k] = (frames, run)

    while True:
        for k in range(len(sources)):
            refill(k)
        live = [k for k in range(len(sources)) if bufs[k] is not None]
        if not live:
            return
        horizon = min(float(bufs[k][1][-1]) for k in live if not done[k]) if any(not done[k] for k in live) \
            else np.inf
        taken, keys = [], []
        for k in live:
            frames, run = bufs[k]
            cut = int(np.searchsorted(run, horizon, side="right"))
            if cut:
                taken.append(frames.select(slice(0, cut)))
                keys.append(run[:cut])
            bufs[k] = (frames.select(slice(cut, None)), run[cut:]) if cut < len(frames) else None
        if not taken:
            continue
        merged = FrameArrays.concat(taken)
        order = np.argsort(np.concatenate(keys), kind="stable")
        yield merged.select(order)


def read_mf4(path: Path, ctx: ReadContext, compressed: bool):
    """Frames of an MF4 file in chunks (see the module docstring)."""
    MDF = _asammdf()
    error = None
    with _quiet_partial_objects():
        try:
            mdf = MDF(str(path), process_bus_logging=False)
            mdf.configure(read_fragment_size=FRAGMENT_BYTES)
        except Exception as exc:  # asammdf raises many kinds of errors on files it cannot read
            error = ctx.fail(f"not a readable MDF file ({type(exc).__name__}: {exc})",
                             hint="check the file is a complete MF4 file")
    if error is not None:
        raise error
    try:
        if not str(getattr(mdf, "version", "4")).startswith("4"):
            raise ctx.fail(f"MDF version {mdf.version}: only MDF 4 bus logging is supported")
        try:
            start = mdf.header.start_time
            start_s = start.timestamp() if start.tzinfo else start.replace(tzinfo=UTC).timestamp()
        except (ValueError, OverflowError, OSError) as exc:
            raise ctx.fail(f"MF4 header start time is not a date ({exc})") from None
        ctx.report.start_time = start
        groups = _groups(mdf, ctx, path.stat().st_size)
        sources = [_read_group(mdf, index, names, ctx, start_s) for index, names in groups]
        if len(sources) == 1:
            for frames, _ in sources[0]:
                yield frames, None
        else:
            for frames in _merge(sources):
                yield frames, None
    finally:
        mdf.close()


def write_mf4(fh, frames: FrameArrays) -> None:
    """One CAN_DataFrame bus logging group (see the module docstring), written to the binary file ``fh``."""
    MDF = _asammdf()
    from asammdf import Signal
    from asammdf.blocks.v4_blocks import FileHistory, SourceInformation
    from asammdf.blocks.v4_constants import BUS_TYPE_CAN, SOURCE_BUS

    origin = timestamps_origin(frames)
    start = datetime(1970, 1, 1, tzinfo=UTC) + timedelta(seconds=origin)
    n = len(frames)
    rec = np.zeros(n, _DTYPE)
    rec["CAN_DataFrame.BusChannel"] = frames.bus_numbers()
    rec["CAN_DataFrame.ID"] = frames.can_id
    rec["CAN_DataFrame.IDE"] = frames.extended
    rec["CAN_DataFrame.DLC"] = frames.dlc
    rec["CAN_DataFrame.DataLength"] = frames.dlc
    rec["CAN_DataFrame.DataBytes"] = frames.data
    mdf = MDF(version="4.10")
    try:
        mdf.header.start_time = start
        history = FileHistory()
        history.abs_time = int(round(origin * 1e9))
        history.comment = ("<FHcomment>\n<TX>created</TX>\n<tool_id>fmtvproc</tool_id>\n"
                           "<tool_vendor>fmtvproc</tool_vendor>\n<tool_version>1</tool_version>\n</FHcomment>")
        mdf.file_history = [history]
        source = SourceInformation(source_type=SOURCE_BUS, bus_type=BUS_TYPE_CAN)
        mdf.append(Signal(name="CAN_DataFrame", samples=rec, timestamps=frames.timestamp_s - origin, source=source),
                   acq_name="CAN1", comment="CAN bus logging written by fmtvproc")
        buffer = io.BytesIO()
        mdf.save(buffer, compression=0, add_history_block=False)
        fh.write(buffer.getbuffer())
    finally:
        mdf.close()
