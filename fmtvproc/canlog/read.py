"""Reading and writing CAN logs in bulk: the public API of the CAN log layer (docs/contract.md §2) and its
shared machinery; the text formats' bulk engine is :mod:`fmtvproc.canlog.text`.

Public API
----------
``read_log(path) -> (FrameArrays, ReadReport)``
    the whole file at once;
``iter_log(path, report=...) -> Iterator[FrameArrays]``
    the same frames in chunks of at most ``chunk_frames``, in bounded memory;
``write_log(path, frames, fmt=None)``
    atomic, deterministic writers (same frames, same bytes).

The format is chosen by suffix (:mod:`fmtvproc.canlog.registry`); ``.log`` and ``.txt`` files are told apart as
candump ``-L`` or candump console output by their first frame line, and gzip compression is recognised by its
magic bytes. Only classic CAN data frames (11- and 29-bit identifiers, up to 8 data bytes) are returned; remote
frames, error frames and CAN FD frames (J1939-22 would need another decoder) are skipped and counted in the
:class:`ReadReport`, and so are other records (bus statistics, status events).

Strict by default: a garbled or truncated line raises :class:`~fmtvproc.errors.InputDataError` naming the file,
the 1-based line (binary formats: the byte offset) and what is wrong; with ``skip_bad=True`` such lines are
skipped, counted, and the first one is named in the report. Timestamps that go backwards are counted and the
first one located, never an error.

Timestamps. ``FrameArrays.timestamp_s`` holds seconds as the log states them. Epoch heuristic: a file whose first
frame is later than 1e8 s (1973-03-03) is taken to carry epoch time (``FrameArrays.epoch``). candump logs carry
their timestamps in every line. ASC, TRC and BLF carry offsets from a start time in their header that is written
as local wall-clock time without a time zone (Vector, PEAK); those readers return the offsets (relative time) and
put the header start in ``ReadReport.start_time``, unless ``header_utc=True`` says the header is UTC (as written
by this package's writers and by python-can's), which turns the offsets into epoch time. MF4 files state their
start time with its time zone, so the MF4 reader returns epoch time.
"""

from __future__ import annotations

import gzip
import math
import os
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from datetime import datetime
from pathlib import Path

import numpy as np

from fmtvproc.atomic import atomic_write as _atomic_write
from fmtvproc.canlog import registry
from fmtvproc.canlog.frames import FrameArrays
from fmtvproc.errors import InputDataError

#: a file whose first frame is later than this [s] is taken to carry epoch time (1e8 s is 1973-03-03 UTC)
EPOCH_THRESHOLD_S = 1e8
#: [s] no timestamp is later than this (2100-01-01 UTC in epoch time): a larger one is a garbled line, not a time
MAX_TIMESTAMP_S = 4_102_444_800.0
#: default upper bound of frames per chunk of :func:`iter_log`
CHUNK_FRAMES = 1_000_000
#: bytes of text parsed at a time (whole lines); bounds the engine's working memory to a few times this
TEXT_BLOCK_BYTES = 16 << 20
#: the hint every bad-line error carries
SKIP_HINT = "use --skip-bad to skip such lines"

MAX_STD_ID = 0x7FF
MAX_EXT_ID = 0x1FFFFFFF


# --------------------------------------------------------------------------------------------------------------
# report and context
# --------------------------------------------------------------------------------------------------------------

@dataclass
class ReadReport:
    """What a reader found besides the frames.

    Locations: text formats count 1-based lines; binary formats (BLF, MF4) give the byte offset of a damaged
    record in ``first_bad`` and the 0-based index among the returned frames in ``first_backwards``.
    """

    path: str
    #: registry name of the format: candump, candump-console, asc, blf, trc, mf4
    format: str = ""
    #: the file was gzip-compressed
    compressed: bool = False
    #: classic CAN data frames returned
    frames: int = 0
    #: the timestamps are epoch seconds (see EPOCH_THRESHOLD_S)
    epoch: bool = False
    #: bad lines (text) or damaged records (binary) skipped with ``skip_bad``
    bad_lines_skipped: int = 0
    #: where the first skipped bad line/record is (1-based line, or byte offset for binary formats)
    first_bad: int | None = None
    #: what was wrong with it
    first_bad_reason: str | None = None
    #: remote (RTR) frames skipped
    remote_frames: int = 0
    #: error frames skipped
    error_frames: int = 0
    #: CAN FD frames skipped
    fd_frames: int = 0
    #: other records skipped: bus statistics, status and error-counter events, markers, drop counts
    other_records: int = 0
    #: frames whose timestamp is earlier than the one of the frame before
    backwards_timestamps: int = 0
    #: the first of them (1-based line, or 0-based frame index for binary formats)
    first_backwards: int | None = None
    #: the largest step back [s]
    largest_backwards_s: float = 0.0
    #: start time stated in the file's header (naive local time unless the format states a zone), if any
    start_time: datetime | None = None
    #: the timestamps were synthesized (candump console output without timestamps, ``untimed_period_s``)
    timestamps_synthesized: bool = False
    #: what else the reader set aside or could not read (a header value, say), for the user to be told
    notes: list = field(default_factory=list)
    #: data frames per bus, by the bus's label in the log (``FrameArrays.buses``), in order of first appearance
    buses: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        """The report as JSON-ready values (the start time as ISO 8601 text)."""
        out = {k: v for k, v in vars(self).items()}
        if len(self.buses) <= 1:  # one bus: the frame count says it all (and a one-bus log's report is as before)
            out.pop("buses")
        out["start_time"] = self.start_time.isoformat() if self.start_time is not None else None
        return out

    def summary(self) -> str:
        """One line for the CLI: counts of frames, of what was skipped and of backwards timestamps."""
        where = "byte offset" if self.format in ("blf", "mf4") else "line"
        parts = [f"{self.frames:,} frames ({self.format}{', gzip' if self.compressed else ''}, "
                 f"{'epoch' if self.epoch else 'relative'} time)"]
        for name, count in (("remote", self.remote_frames), ("error", self.error_frames), ("CAN FD", self.fd_frames),
                            ("other records", self.other_records)):
            if count:
                parts.append(f"{count:,} {name} skipped")
        if self.bad_lines_skipped:
            parts.append(f"{self.bad_lines_skipped:,} bad {'records' if where != 'line' else 'lines'} skipped "
                         f"(first at {where} {self.first_bad}: {self.first_bad_reason})")
        if len(self.buses) > 1:
            parts.append("buses " + ", ".join(f"{_bus_name(b)}: {n:,}" for b, n in self.buses.items()))
        if self.backwards_timestamps:
            at = "frame" if where != "line" else "line"
            parts.append(f"{self.backwards_timestamps:,} timestamps go backwards (first at {at} "
                         f"{self.first_backwards}, largest step {self.largest_backwards_s:.6f} s)")
        return "; ".join(parts)


def _bus_name(label: str) -> str:
    return label if label else "(unnamed)"


class ReadContext:
    """State shared by a reader and the API while one file is read: options, counts, bad-line handling."""

    def __init__(self, path: Path, report: ReadReport, *, skip_bad: bool, chunk_frames: int,
                 header_utc: bool = False, untimed_period_s: float | None = None):
        self.path = path
        self.report = report
        self.skip_bad = skip_bad
        self.chunk_frames = chunk_frames
        self.header_utc = header_utc
        self.untimed_period_s = untimed_period_s
        #: locations are byte offsets (binary formats), not lines
        self.binary = False
        #: classic frames whose data length code is 9-15 (8 data bytes)
        self.long_dlc = 0

    def bad(self, where: int | None, what: str, *, hint: str = SKIP_HINT, count: int = 1) -> None:
        """A bad line (1-based) or record (byte offset): raise, or count it (``count`` of them at ``where``) when
        skipping bad lines."""
        if not self.skip_bad:
            if self.binary:
                at = f"at byte offset {where}: " if where is not None else ""
                raise InputDataError(f"{at}{what}", path=self.path, hint=hint)
            raise InputDataError(what, path=self.path, line=where, hint=hint)
        rep = self.report
        rep.bad_lines_skipped += count
        if rep.first_bad is None:
            rep.first_bad = where
            rep.first_bad_reason = what

    def fail(self, what: str, *, where: int | None = None, hint: str | None = None) -> InputDataError:
        """An error that no option skips (unreadable file, unsupported variant); the caller raises it."""
        return InputDataError(what, path=self.path, line=where, hint=hint)

    def count(self, kind: str, n: int = 1) -> None:
        """Count skipped records by kind: remote, error, fd, other (comment is not counted); and long_dlc, the
        frames read as 8 bytes whose data length code was 9-15 (a note in the report)."""
        rep = self.report
        if kind == "remote":
            rep.remote_frames += n
        elif kind == "error":
            rep.error_frames += n
        elif kind == "fd":
            rep.fd_frames += n
        elif kind == "other":
            rep.other_records += n
        elif kind == "long_dlc":
            self.long_dlc += n


# --------------------------------------------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------------------------------------------

def read_log(path: str | os.PathLike, *, skip_bad: bool = False, chunk_frames: int = CHUNK_FRAMES,
             fmt: str | None = None, header_utc: bool = False,
             untimed_period_s: float | None = None) -> tuple[FrameArrays, ReadReport]:
    """Read a whole CAN log into one :class:`FrameArrays`, in file order.

    Parameters
    ----------
    path : the log; its suffix chooses the format (see :func:`fmtvproc.canlog.registry.supported`).
    skip_bad : skip garbled or truncated lines (records) instead of raising, and count them in the report.
    chunk_frames : frames per internal chunk (bounds the working memory, not the result).
    fmt : a registry format name to use instead of the suffix.
    header_utc : take the header start time of ASC, TRC and BLF files as UTC and return epoch time.
    untimed_period_s : for candump console output without timestamps, number the frames with this period [s]
        (frame k at k * period); without it such a file is an error.

    Returns
    -------
    (frames, report)

    Raises
    ------
    UsageError : unknown suffix or format name (the message lists the supported ones).
    InputDataError : unreadable, empty or malformed file; a file with no CAN data frames.
    """
    report = ReadReport(path=str(path))
    parts = list(iter_log(path, skip_bad=skip_bad, chunk_frames=chunk_frames, fmt=fmt, header_utc=header_utc,
                          untimed_period_s=untimed_period_s, report=report))
    frames = FrameArrays.concat(parts) if len(parts) != 1 else parts[0]
    return frames, report


def iter_log(path: str | os.PathLike, *, skip_bad: bool = False, chunk_frames: int = CHUNK_FRAMES,
             fmt: str | None = None, header_utc: bool = False, untimed_period_s: float | None = None,
             report: ReadReport | None = None) -> Iterator[FrameArrays]:
    """Yield the frames of a CAN log in file order, in chunks of at most ``chunk_frames`` frames.

    Memory stays bounded by the chunk size (plus one text block or one MF4 record chunk). Pass a
    :class:`ReadReport` as ``report`` to receive the counts; it is complete when the iterator is exhausted.
    Options and errors as for :func:`read_log`.
    """
    if chunk_frames < 1:
        raise ValueError("chunk_frames must be at least 1")
    path = Path(path)
    spec = registry.format_for(path, fmt)  # UsageError for unknown suffixes, before touching the file
    report = report if report is not None else ReadReport(path=str(path))
    report.path = str(path)
    _check_readable(path)
    compressed = _is_gzip(path)
    if compressed and not spec.text:
        raise InputDataError(f"gzip-compressed {spec.title} files are not supported", path=path,
                             hint="decompress the file first")
    if spec.sniff:
        spec = registry.get(_sniff_text_format(path, compressed, fallback=spec.name))
    report.format = spec.name
    report.compressed = compressed
    ctx = ReadContext(path, report, skip_bad=skip_bad, chunk_frames=chunk_frames, header_utc=header_utc,
                      untimed_period_s=untimed_period_s)
    ctx.binary = not spec.text
    reader = registry.reader(spec.name)
    chunks = reader(path, ctx, compressed)
    yield from _checked_chunks(chunks, ctx, binary=not spec.text)


def write_log(path: str | os.PathLike, frames: FrameArrays, *, fmt: str | None = None) -> Path:
    """Write frames to a CAN log, chosen by suffix or ``fmt``; ``.gz`` compresses text formats.

    Writes are atomic (a temporary file beside the target, then a rename) and deterministic: the same frames
    give the same bytes (no wall-clock time or path goes into the file; header start times come from the first
    frame, written as UTC). Frames are written in the order given; relative timestamps must not be negative.

    Raises
    ------
    UsageError : unknown suffix or format name, or a format without a writer.
    ValueError : frames that the format cannot represent (dlc above 8, identifiers out of range).
    ArtifactError : the file cannot be written.
    """
    path = Path(path)
    spec = registry.format_for(path, fmt, for_writing=True)
    check_frames(frames)
    compress = path.name.lower().endswith(".gz")
    if compress and not spec.text:
        raise ValueError(f"{spec.title} files cannot be gzip-compressed")
    writer = registry.writer(spec.name)
    return atomic_write(path, lambda fh: writer(fh, frames), gzip_text=compress)


# --------------------------------------------------------------------------------------------------------------
# file access
# --------------------------------------------------------------------------------------------------------------

def _check_readable(path: Path) -> None:
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise InputDataError("file not found", path=path, hint="check the path") from None
    except OSError as exc:
        raise InputDataError(f"cannot read file: {exc.strerror or exc}", path=path) from None
    if path.is_dir():
        raise InputDataError("is a folder, not a CAN log", path=path, hint="give a log file")
    if size == 0:
        raise InputDataError("file is empty", path=path, hint="check the logger wrote the file completely")
    try:
        with open(path, "rb") as fh:
            fh.read(1)
    except OSError as exc:
        raise InputDataError(f"cannot read file: {exc.strerror or exc}", path=path) from None


def _is_gzip(path: Path) -> bool:
    with open(path, "rb") as fh:
        return fh.read(2) == b"\x1f\x8b"


def open_binary(path: Path, compressed: bool):
    """The file as a binary stream, decompressing gzip."""
    return gzip.open(path, "rb") if compressed else open(path, "rb")


def iter_text_blocks(path: Path, compressed: bool, ctx: ReadContext,
                     block_bytes: int = TEXT_BLOCK_BYTES) -> Iterator[bytes]:
    """Yield the file in blocks of whole lines (the last block may lack its final newline).

    A damaged gzip stream ends the blocks after the data that could be decompressed, then reports one bad line
    (``ctx.bad`` with no line number: the consumer knows the lines) — an error unless bad lines are skipped.
    """
    tail = b""
    piece = min(block_bytes, 1 << 20) if compressed else block_bytes  # gzip: keep what precedes damage
    with open_binary(path, compressed) as fh:
        while True:
            got: list[bytes] = []
            size = 0
            damage = None
            while size < block_bytes:
                try:
                    data = fh.read1(piece)
                except (OSError, EOFError, zlib.error) as exc:
                    damage = f"compressed data is damaged or truncated ({exc})"
                    break
                if not data:
                    break
                got.append(data)
                size += len(data)
            if damage is not None:
                rest = tail + b"".join(got)
                cut = rest.rfind(b"\n") + 1
                if cut:
                    yield rest[:cut]
                yield _Damaged(damage)
                return
            if not got:
                break
            data = tail + b"".join(got)
            cut = data.rfind(b"\n") + 1
            if cut == 0:
                tail = data
                continue
            if cut == len(data):
                block, tail = data, b""
            else:
                block, tail = data[:cut], data[cut:]
            yield block
    if tail:
        yield tail


class _Damaged(str):
    """Marks the end of the readable part of a damaged compressed text file (the reason)."""


def first_lines(path: Path, compressed: bool, limit_bytes: int = 1 << 16) -> list[str]:
    """The first lines of a text file (at most ``limit_bytes``), decoded as Latin-1, without line ends."""
    try:
        with open_binary(path, compressed) as fh:
            head = fh.read(limit_bytes)
    except (OSError, EOFError, zlib.error):
        head = b""
    lines = head.split(b"\n")
    if len(head) >= limit_bytes and len(lines) > 1:
        lines = lines[:-1]
    return [ln.rstrip(b"\r").decode("latin-1") for ln in lines]


def _sniff_text_format(path: Path, compressed: bool, fallback: str) -> str:
    for line in first_lines(path, compressed):
        guess = registry.sniff_candump_line(line)
        if guess is not None:
            return guess
    return fallback


def atomic_write(path: Path, write: Callable, *, gzip_text: bool = False) -> Path:
    """Write through ``write(binary_file)`` atomically (fmtvproc.atomic); ``gzip_text`` compresses at level 6."""
    return _atomic_write(path, write, gzip_level=6 if gzip_text else None)


def check_frames(frames: FrameArrays) -> None:
    """Refuse frames that no CAN log can represent (ValueError): dlc above 8, identifiers out of range."""
    if len(frames) == 0:
        return
    if int(frames.dlc.max()) > 8:
        raise ValueError("dlc above 8: only classic CAN frames can be written")
    ids = frames.can_id.astype(np.int64)
    ext = frames.extended.astype(bool)
    if (ids[ext] > MAX_EXT_ID).any() or (ids[~ext] > MAX_STD_ID).any():
        raise ValueError("identifier out of range (29-bit above 0x1FFFFFFF or 11-bit above 0x7FF)")
    if not np.isfinite(frames.timestamp_s).all():
        raise ValueError("timestamps must be finite")
    if not frames.epoch and float(frames.timestamp_s.min()) < 0:
        raise ValueError("relative timestamps must not be negative")


# --------------------------------------------------------------------------------------------------------------
# chunking, epoch flag, backwards timestamps
# --------------------------------------------------------------------------------------------------------------

def _checked_chunks(chunks: Iterator[tuple[FrameArrays, np.ndarray | None]], ctx: ReadContext,
                    binary: bool) -> Iterator[FrameArrays]:
    """Re-chunk to at most ``chunk_frames``, set the epoch flag from the first frame, count backwards steps."""
    rep = ctx.report
    limit = ctx.chunk_frames
    epoch: bool | None = None
    last_ts = -math.inf
    pending: list[FrameArrays] = []
    pending_n = 0
    index = 0
    labels: list[str] = []  # the file's buses in order of first appearance: every chunk indexes into them
    for frames, where in chunks:
        n = len(frames)
        if n == 0:
            continue
        ts = frames.timestamp_s
        wild = np.flatnonzero(~(np.abs(ts) <= MAX_TIMESTAMP_S))
        if wild.size:  # a garbled or absurd stamp: a bad line (refused, or skipped and counted with --skip-bad)
            k = int(wild[0])
            at = int(where[k]) if where is not None else (None if binary else index + k)
            ctx.bad(at, f"timestamp {ts[k]:.6g} s is not a time (later than 2100-01-01)", count=int(wild.size))
            keep = np.ones(n, bool)
            keep[wild] = False
            frames = frames.select(keep)
            n = len(frames)
            if n == 0:
                continue
            ts = frames.timestamp_s
        if epoch is None:
            epoch = bool(ts[0] > EPOCH_THRESHOLD_S)
        frames = _file_buses(frames, labels)
        if frames.epoch != epoch:
            frames = replace(frames, epoch=epoch)
        for label, k in frames.bus_counts().items():
            rep.buses[label] = rep.buses.get(label, 0) + k
        steps = np.diff(ts, prepend=last_ts)
        back = np.flatnonzero(steps < 0)
        if back.size:
            if rep.first_backwards is None:
                k = int(back[0])
                rep.first_backwards = int(where[k]) if (where is not None and not binary) else index + k
            rep.backwards_timestamps += int(back.size)
            rep.largest_backwards_s = max(rep.largest_backwards_s, float(-steps[back].min()))
        last_ts = float(ts[-1])
        index += n
        rep.frames += n
        pending.append(frames)
        pending_n += n
        while pending_n >= limit:
            whole = FrameArrays.concat(pending) if len(pending) > 1 else pending[0]
            yield whole.select(slice(0, limit))
            rest = whole.select(slice(limit, None))
            pending, pending_n = ([rest], len(rest)) if len(rest) else ([], 0)
    rep.epoch = bool(epoch)
    if ctx.long_dlc:
        rep.notes.append(f"{ctx.long_dlc:,} frame(s) with a data length code of 9 to 15: read as 8 data bytes, "
                         "which is what classic CAN means by them")
    if pending_n:
        yield FrameArrays.concat(pending) if len(pending) > 1 else pending[0]
    if rep.frames == 0:
        skipped = rep.remote_frames + rep.error_frames + rep.fd_frames + rep.other_records + rep.bad_lines_skipped
        detail = f" ({skipped:,} other lines or records skipped)" if skipped else ""
        raise InputDataError(f"no CAN data frames in the file{detail}", path=ctx.path,
                             hint="check the file is a CAN log of the stated format and not truncated")


def _file_buses(frames: FrameArrays, labels: list[str]) -> FrameArrays:
    """The frames with their bus indices into the file's labels (extended by the new ones), so that the chunks
    of one file agree on them."""
    for b in frames.bus_counts():
        if b not in labels:
            labels.append(b)
    if tuple(labels) == frames.buses:
        return frames
    remap = np.array([labels.index(b) if b in labels else 0 for b in frames.buses], np.uint16)
    return replace(frames, channel=remap[frames.channel], buses=tuple(labels))


def timestamps_origin(frames: FrameArrays) -> float:
    """Header start time [s] for formats that store offsets: 0 for relative time; for epoch time the earliest
    frame floored to the millisecond (headers store milliseconds)."""
    if not frames.epoch or len(frames) == 0:
        return 0.0
    return math.floor(float(frames.timestamp_s.min()) * 1000.0) / 1000.0

