"""Reading and writing CAN logs in bulk: the public API of the CAN log layer (docs/contract.md §2) and its
shared machinery.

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

Text formats are parsed by a bulk engine (:func:`parse_text_block`) on blocks of whole lines: lines are grouped
by length, one line of each group is parsed by the format's per-line parser, which also returns the positions of
its fields, and every other line of that length is checked against that layout and converted with numpy
(vectorised hex and decimal digits); lines that do not fit any layout are parsed one by one. The per-line parser
alone defines what a valid line is; the bulk path only makes the common case fast.
"""

from __future__ import annotations

import gzip
import math
import os
import re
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

    def as_dict(self) -> dict:
        """The report as JSON-ready values (the start time as ISO 8601 text)."""
        out = {k: v for k, v in vars(self).items()}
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
        if self.backwards_timestamps:
            at = "frame" if where != "line" else "line"
            parts.append(f"{self.backwards_timestamps:,} timestamps go backwards (first at {at} "
                         f"{self.first_backwards}, largest step {self.largest_backwards_s:.6f} s)")
        return "; ".join(parts)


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
        """Count skipped records by kind: remote, error, fd, other (comment is not counted)."""
        rep = self.report
        if kind == "remote":
            rep.remote_frames += n
        elif kind == "error":
            rep.error_frames += n
        elif kind == "fd":
            rep.fd_frames += n
        elif kind == "other":
            rep.other_records += n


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
        if frames.epoch != epoch:
            frames = replace(frames, epoch=epoch)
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
    if pending_n:
        yield FrameArrays.concat(pending) if len(pending) > 1 else pending[0]
    if rep.frames == 0:
        skipped = rep.remote_frames + rep.error_frames + rep.fd_frames + rep.other_records + rep.bad_lines_skipped
        detail = f" ({skipped:,} other lines or records skipped)" if skipped else ""
        raise InputDataError(f"no CAN data frames in the file{detail}", path=ctx.path,
                             hint="check the file is a CAN log of the stated format and not truncated")


# --------------------------------------------------------------------------------------------------------------
# bulk text engine
# --------------------------------------------------------------------------------------------------------------

class BadLine(Exception):
    """Raised by a per-line parser: what is wrong with the line."""


@dataclass(frozen=True)
class Layout:
    """Where the fields of a frame line are, as byte positions [start, end) from the start of the line.

    Every position of ``[0, length)`` not inside a field is a literal: another line with the same layout has
    the same byte there.
    """

    length: int
    #: timestamp digits (start, position of the decimal point, end); None when lines carry no timestamp
    ts: tuple[int, int, int] | None
    can_id: tuple[int, int]
    id_base: int
    #: data bytes, one span each
    data: tuple[tuple[int, int], ...]
    data_base: int = 16
    #: spans of any printable non-space characters (interface names, channel or message numbers)
    free: tuple[tuple[int, int], ...] = ()
    #: (start, alternatives): a span holding one of a few fixed strings of equal length (Rx/Tx)
    choices: tuple[tuple[int, tuple[bytes, ...]], ...] = ()
    #: the integer part of the timestamp span is a right-aligned column: it may start with spaces
    ts_padded: bool = False
    #: right-aligned columns of printable characters (message numbers): spaces, then at least one character
    padded_free: tuple[tuple[int, int], ...] = ()
    #: spans of decimal digits that are not read (channel numbers)
    digits: tuple[tuple[int, int], ...] = ()
    #: right-aligned columns of decimal digits that are not read: spaces, then at least one digit
    padded_digits: tuple[tuple[int, int], ...] = ()


@dataclass(frozen=True)
class LineFrame:
    """A classic CAN data frame parsed from one line, with the layout of its line (None: not reusable)."""

    ts_text: str | None
    can_id: int
    extended: bool
    dlc: int
    data: bytes
    layout: Layout | None = None


@dataclass(frozen=True)
class Skip:
    """A line that is not a data frame: kind is comment (not counted), remote, error, fd or other."""

    kind: str
    ts_text: str | None = None


COMMENT = Skip("comment")


class LineParser:
    """Per-line parser of one text format: ``parse(line) -> LineFrame | Skip``, raising :class:`BadLine`.

    ``stop_byte``: a byte after which the rest of a line is free text (checked nowhere); it only counts where a
    space precedes it. ``ts_exp``: timestamps are in units of 10**ts_exp s (TRC offsets are ms: -3).
    """

    stop_byte: int | None = None
    ts_exp: int = 0

    def parse(self, line: str) -> LineFrame | Skip:  # pragma: no cover - interface
        raise NotImplementedError


_HEX = np.full(256, 255, np.uint8)
for _i, _c in enumerate(b"0123456789ABCDEF"):
    _HEX[_c] = _i
for _i, _c in enumerate(b"abcdef"):
    _HEX[_c] = 10 + _i
_DEC = np.full(256, 255, np.uint8)
_DEC[48:58] = np.arange(10)
_LUT = {16: _HEX, 10: _DEC}
_PRINTABLE = np.zeros(256, bool)
_PRINTABLE[33:127] = True

#: lines of a length shared by fewer than this many lines of a block are parsed one by one
MIN_BULK_LINES = 8
#: layouts tried per line length before the remaining lines of that length are parsed one by one
MAX_LAYOUTS_PER_LENGTH = 8
#: longer lines are parsed one by one
MAX_BULK_LENGTH = 256

_DECIMAL_RE = re.compile(r"-?\d+(?:\.\d+)?\Z")
#: integers below 2**53 are exact in float64: one correctly rounded division then gives what float(text) gives
_EXACT = 2 ** 53


def decimal_seconds(text: str, exp: int = 0) -> float:
    """Seconds from a decimal string in units of 10**exp s, with the same float arithmetic as the bulk path.

    When the digits as one integer are below 2**53 (all timestamps of candump, ASC and TRC files up to the year
    2255 with microseconds) the result is the correctly rounded value, as ``float(text)`` gives."""
    if not _DECIMAL_RE.match(text):
        raise BadLine(f"timestamp '{text}' is not a decimal number")
    neg = text.startswith("-")
    ip, _, fp = text.lstrip("-").partition(".")
    nf = len(fp)
    ipv = int(ip)
    fpv = int(fp) if fp else 0
    total = ipv * 10 ** nf + fpv
    if len(ip) + nf <= 18 and total < _EXACT and nf - exp <= 22:
        value = float(total) / 10.0 ** (nf - exp) if nf - exp >= 0 else float(total) * 10.0 ** (exp - nf)
    else:
        value = (float(ipv) + float(fpv) / 10.0 ** nf)
        value = value / 10.0 ** (-exp) if exp < 0 else value * 10.0 ** exp
    return -value if neg else value


def _digits_value(digits: np.ndarray, base: int) -> np.ndarray:
    """Integer value of digit rows (k, m) (most significant first): uint32 when it fits, else int64.

    Pairs of digits are combined first in narrow integers, then pairs of pairs (fewer wide operations)."""
    k = digits.shape[0]
    wide = k * math.log2(base) > 32
    out_type = np.int64 if wide else np.uint32
    if k == 0:
        return np.zeros(digits.shape[1], out_type)
    rows = list(digits)
    weight = base
    types = (np.uint16, np.uint32, np.uint64, np.uint64, np.uint64)
    level = 0
    while len(rows) > 1:
        if len(rows) % 2:
            rows.insert(0, None)
        kind = types[min(level, 4)]
        nxt = []
        for hi, lo in zip(rows[0::2], rows[1::2], strict=True):
            if hi is None:
                nxt.append(lo.astype(kind))
            else:
                v = hi.astype(kind)
                v *= kind(weight)
                v += lo
                nxt.append(v)
        rows, weight, level = nxt, weight * weight, level + 1
    return rows[0].astype(out_type)


def _leading_spaces_ok(region: np.ndarray, content_ok: np.ndarray) -> np.ndarray:
    """Columns of a right-aligned field (k, m): spaces, then at least one character with ``content_ok``."""
    filled = region != 32
    ok = filled[-1] & (~filled | content_ok).all(axis=0)
    if region.shape[0] > 1:
        ok &= (filled[1:] >= filled[:-1]).all(axis=0)  # no space after a character
    return ok


def _bulk_decimal(T: np.ndarray, start: int, dot: int, end: int, exp: int,
                  padded: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised :func:`decimal_seconds` of the columns [start, end) of the transposed lines T (width, m),
    decimal point at ``dot`` (-1: none): (seconds, valid). ``padded``: the integer part may start with spaces."""
    int_end = dot if dot >= 0 else end
    nf = end - dot - 1 if dot >= 0 else 0
    if int_end - start > 15 or nf > 18:  # beyond what the integer sums hold: such lines go to the per-line parser
        return np.zeros(T.shape[1]), np.zeros(T.shape[1], bool)
    region = T[start:int_end]
    idig = region - np.uint8(48)  # wraps above 9 for anything but a digit
    pad_ok = None
    if padded:
        pad_ok = _leading_spaces_ok(region, idig < 10)
        idig[region == 32] = 0
    fdig = T[dot + 1:end] - np.uint8(48) if nf else idig[:0]
    bad = np.maximum(idig.max(axis=0), fdig.max(axis=0)) if nf else idig.max(axis=0)
    if pad_ok is not None:
        bad = np.where(pad_ok, bad, 255)
    ip = _digits_value(idig, 10)
    fp = _digits_value(fdig, 10)
    approx = ip.astype(np.float64) + fp.astype(np.float64) / 10.0 ** nf
    approx = approx / 10.0 ** (-exp) if exp < 0 else approx * 10.0 ** exp
    if (int_end - start) + nf <= 18 and nf - exp <= 22:
        total = ip.astype(np.int64) * 10 ** nf + fp
        exact = total.astype(np.float64)
        exact = exact / 10.0 ** (nf - exp) if nf - exp >= 0 else exact * 10.0 ** (exp - nf)
        value = np.where(total < _EXACT, exact, approx)
    else:
        value = approx
    return value, bad < 10


@dataclass
class _Template:
    frame: LineFrame
    lit_pos: np.ndarray
    lit_val: np.ndarray
    #: (start, end, bytes) of each run of consecutive literal positions
    lit_runs: list = field(default_factory=list)


def _template(frame: LineFrame, line: bytes) -> _Template:
    lay = frame.layout
    covered = np.zeros(lay.length, bool)
    spans = [lay.can_id, *lay.data, *lay.free, *lay.padded_free, *lay.digits, *lay.padded_digits]
    if lay.ts is not None:
        spans.append((lay.ts[0], lay.ts[2]))
    spans += [(s, s + len(opts[0])) for s, opts in lay.choices]
    for a, b in spans:
        covered[a:b] = True
    if lay.ts is not None and lay.ts[1] >= 0:
        covered[lay.ts[1]] = False  # the decimal point is a literal
    pos = np.flatnonzero(~covered)
    raw = np.frombuffer(line, np.uint8)
    runs = []
    if pos.size:
        cuts = np.flatnonzero(np.diff(pos) != 1) + 1
        for run in np.split(pos, cuts):
            a, b = int(run[0]), int(run[-1]) + 1
            runs.append((a, b, raw[a:b].copy()))
    return _Template(frame, pos, raw[pos].copy(), runs)


def _apply_template(tpl: _Template, T: np.ndarray, exp: int):
    """Check transposed lines T (width, m) against a layout: (ok, ts, can_id, data (m, 8)), valid where ok."""
    fr, lay = tpl.frame, tpl.frame.layout
    m = T.shape[1]
    diff = np.zeros(m, np.uint8)
    for a, b, values in tpl.lit_runs:  # runs of consecutive literal positions: OR of XORs along the run
        if b - a == 1:
            diff |= T[a] ^ values[0]
        else:
            diff |= np.bitwise_or.reduce(T[a:b] ^ values[:, None], axis=0)
    ok = diff == 0
    for a, b in lay.free:
        ok &= _PRINTABLE[T[a:b]].all(axis=0)
    for a, b in lay.padded_free:
        ok &= _leading_spaces_ok(T[a:b], _PRINTABLE[T[a:b]])
    for a, b in lay.digits:
        ok &= (_DEC[T[a:b]] < 10).all(axis=0)
    for a, b in lay.padded_digits:
        ok &= _leading_spaces_ok(T[a:b], _DEC[T[a:b]] < 10)
    for s, opts in lay.choices:
        width = len(opts[0])
        block = T[s:s + width]
        hit = np.zeros(m, bool)
        for opt in opts:
            hit |= (block == np.frombuffer(opt, np.uint8)[:, None]).all(axis=0)
        ok &= hit
    if lay.ts is not None:
        ts, ts_ok = _bulk_decimal(T, lay.ts[0], lay.ts[1], lay.ts[2], exp, lay.ts_padded)
        ok &= ts_ok
    else:
        ts = np.full(m, np.nan)
    lut = _LUT[lay.id_base]
    idig = lut[T[lay.can_id[0]:lay.can_id[1]]]
    can_id = _digits_value(idig, lay.id_base)
    ok &= (idig.max(axis=0) < lay.id_base) & (can_id <= (MAX_EXT_ID if fr.extended else MAX_STD_ID))
    data = np.zeros((8, m), np.uint8)
    if lay.data:
        widths = {b - a for a, b in lay.data}
        if lay.data_base == 16 and widths == {2}:
            hi = np.array([a for a, _ in lay.data])
            nh, nl = _HEX[T[hi]], _HEX[T[hi + 1]]
            ok &= np.maximum(nh, nl).max(axis=0) < 16
            data[:len(hi)] = (nh << 4) | nl
        else:
            dlut = _LUT[lay.data_base]
            for k, (a, b) in enumerate(lay.data):
                dig = dlut[T[a:b]]
                value = _digits_value(dig, lay.data_base)
                ok &= (dig.max(axis=0) < lay.data_base) & (value <= 255)
                data[k] = value
    return ok, ts, can_id, data.T


def _groups_by_length(lengths: np.ndarray) -> Iterator[np.ndarray]:
    """Line indices grouped by length (1..MAX_BULK_LENGTH), each group in line order."""
    clipped = np.where(lengths <= MAX_BULK_LENGTH, lengths, 0)
    counts = np.bincount(clipped, minlength=1)
    counts[0] = 0
    present = np.flatnonzero(counts)
    if present.size <= 12:
        for L in present.tolist():
            yield np.flatnonzero(clipped == L)
        return
    rows = np.flatnonzero(clipped)
    order = rows[np.argsort(clipped[rows], kind="stable")]
    cuts = np.cumsum(counts[present])[:-1]
    yield from np.split(order, cuts)


def _gather_transposed(view: np.ndarray, starts: np.ndarray, width: int, step: int = 8192) -> np.ndarray:
    """Lines of equal width as columns: T[c, i] = byte c of the line starting at starts[i] (blocked for cache)."""
    T = np.empty((width, starts.size), np.uint8)
    for i in range(0, starts.size, step):
        T[:, i:i + step] = view[starts[i:i + step]].T
    return T


@dataclass
class TextBlock:
    """Per-line results of :func:`parse_text_block` (arrays over the lines of the block)."""

    first_line: int
    is_frame: np.ndarray
    ts: np.ndarray  # NaN where a line has no timestamp; also set for skipped timestamped lines (events)
    can_id: np.ndarray
    extended: np.ndarray
    dlc: np.ndarray
    data: np.ndarray

    def frames(self) -> tuple[FrameArrays, np.ndarray]:
        """The data frames of the block and their 1-based line numbers."""
        if self.is_frame.all():
            return (FrameArrays(self.ts, self.can_id, self.extended, self.dlc, self.data),
                    np.arange(self.first_line, self.first_line + self.is_frame.size))
        idx = np.flatnonzero(self.is_frame)
        return (FrameArrays(self.ts[idx], self.can_id[idx], self.extended[idx], self.dlc[idx], self.data[idx]),
                idx + self.first_line)


def parse_text_block(block: bytes, first_line: int, parser: LineParser, ctx: ReadContext) -> TextBlock:
    """Parse a block of whole lines (see the module docstring); bad lines go to ``ctx.bad`` in line order."""
    buf = np.frombuffer(block, np.uint8)
    nl = np.flatnonzero(buf == 10)
    ends = nl if (block.endswith(b"\n")) else np.append(nl, len(block))
    n = ends.size
    starts = np.empty(n, np.int64)
    starts[:1] = 0
    starts[1:] = ends[:-1] + 1
    ends = ends.astype(np.int64)
    has_cr = (ends > starts) & (buf[np.maximum(ends - 1, 0)] == 13)
    ends = ends - has_cr
    eff = ends.copy()
    if parser.stop_byte is not None and block.find(bytes([parser.stop_byte])) >= 0:
        pos = np.flatnonzero(buf == parser.stop_byte)
        pos = pos[(pos > 0) & (buf[np.maximum(pos - 1, 0)] == 32)]
        if pos.size:
            line_of = np.searchsorted(starts, pos, side="right") - 1
            first = np.ones(pos.size, bool)
            first[1:] = line_of[1:] != line_of[:-1]
            lo, po = line_of[first], pos[first]
            eff[lo] = np.minimum(eff[lo], po)
    lengths = eff - starts

    out = TextBlock(first_line, np.zeros(n, bool), np.full(n, np.nan), np.zeros(n, np.uint32), np.zeros(n, bool),
                    np.zeros(n, np.uint8), np.zeros((n, 8), np.uint8))
    slow: list[np.ndarray] = []
    windows_cache: dict[int, np.ndarray] = {}

    slow.append(np.flatnonzero(lengths > MAX_BULK_LENGTH))
    for group in _groups_by_length(lengths):
        L = int(lengths[group[0]])
        if group.size < MIN_BULK_LINES:
            slow.append(group)
            continue
        if L not in windows_cache:
            windows_cache[L] = np.lib.stride_tricks.sliding_window_view(buf, L)
        view = windows_cache[L]
        pending = group
        for _ in range(MAX_LAYOUTS_PER_LENGTH):
            if pending.size < MIN_BULK_LINES:
                break
            mid = pending.size // 2
            cand = int(pending[mid])
            line = block[starts[cand]:starts[cand] + L]
            try:
                res = parser.parse(line.decode("latin-1"))
            except BadLine:
                res = None
            if not (isinstance(res, LineFrame) and res.layout is not None and res.layout.length == L):
                slow.append(pending[mid:mid + 1])
                pending = np.delete(pending, mid)
                continue
            T = _gather_transposed(view, starts[pending], L)
            ok, ts, can_id, data = _apply_template(_template(res, line), T, parser.ts_exp)
            if not ok[mid]:  # the layout does not even fit its own line: leave it to the per-line parser
                slow.append(pending[mid:mid + 1])
                pending = np.delete(pending, mid)
                continue
            if ok.all() and pending.size == n:  # one layout for the whole block: no scatter
                out.is_frame[:] = True
                out.ts, out.can_id, out.data = ts, can_id.astype(np.uint32, copy=False), data
                out.extended[:] = res.extended
                out.dlc[:] = res.dlc
                pending = pending[:0]
                break
            rows = pending[ok]
            out.is_frame[rows] = True
            out.ts[rows] = ts[ok]
            out.can_id[rows] = can_id[ok]
            out.extended[rows] = res.extended
            out.dlc[rows] = res.dlc
            out.data[rows] = data[ok]
            pending = pending[~ok]
        slow.append(pending)

    rows = np.sort(np.concatenate(slow)) if slow else np.zeros(0, np.int64)
    exp = parser.ts_exp
    for r in rows.tolist():
        text = block[starts[r]:ends[r]].decode("latin-1")
        try:
            res = parser.parse(text)
            if isinstance(res, LineFrame):
                if res.ts_text is not None:
                    out.ts[r] = decimal_seconds(res.ts_text, exp)
                out.is_frame[r] = True
                out.can_id[r] = res.can_id
                out.extended[r] = res.extended
                out.dlc[r] = res.dlc
                out.data[r, :len(res.data)] = np.frombuffer(res.data, np.uint8)
            else:
                if res.ts_text is not None:
                    out.ts[r] = decimal_seconds(res.ts_text, exp)
                ctx.count(res.kind)
        except BadLine as exc:
            ctx.bad(first_line + r, f"{exc}: '{_excerpt(text)}'")
    return out


def _excerpt(text: str, width: int = 80) -> str:
    text = text.strip()
    return text if len(text) <= width else text[:width - 3] + "..."


def is_digits(text: str) -> bool:
    """True for a non-empty run of ASCII digits (str.isdigit also accepts '²' or Arabic-Indic digits, which a
    latin-1 decoded line may hold and int() refuses or misreads)."""
    return text.isascii() and text.isdigit()


def tokens(line: str) -> list[tuple[int, int, str]]:
    """Whitespace-separated tokens of a line with their spans: [(start, end, text)]."""
    return [(m.start(), m.end(), m.group()) for m in _TOKEN_RE.finditer(line)]


_TOKEN_RE = re.compile(r"\S+", re.ASCII)


def read_text_frames(path: Path, ctx: ReadContext, compressed: bool,
                     parser: LineParser) -> Iterator[tuple[FrameArrays, np.ndarray]]:
    """The common text reader: blocks of lines through the bulk engine, frames with their line numbers."""
    for block in iter_text_blocks_numbered(path, compressed, ctx, parser):
        yield block.frames()


def iter_text_blocks_numbered(path: Path, compressed: bool, ctx: ReadContext,
                              parser: LineParser) -> Iterator[TextBlock]:
    """Parsed blocks (:class:`TextBlock`) of a text file in order, with line numbers carried across blocks."""
    line = 1
    for block in iter_text_blocks(path, compressed, ctx):
        if isinstance(block, _Damaged):
            ctx.bad(line, str(block), hint="use --skip-bad to read what comes before the damage")
            return
        parsed = parse_text_block(block, line, parser, ctx)
        line += parsed.is_frame.size
        yield parsed


# --------------------------------------------------------------------------------------------------------------
# bulk text writing
# --------------------------------------------------------------------------------------------------------------

_HEX_UPPER = np.frombuffer(b"0123456789ABCDEF", np.uint8)
_POW10 = 10 ** np.arange(19, dtype=np.int64)


class LineAssembler:
    """Builds n text lines column by column with numpy: each ``add_*`` appends a field to every line.

    Fields may differ in width from line to line; the lines are laid out back to back in one byte array.
    """

    def __init__(self, n: int):
        self.n = n
        self.pieces: list[tuple[np.ndarray, np.ndarray]] = []  # (bytes (n, w) uint8, width per line)

    def text(self, s: str | bytes, mask: np.ndarray | None = None) -> LineAssembler:
        raw = np.frombuffer(s.encode("ascii") if isinstance(s, str) else s, np.uint8)
        mat = np.broadcast_to(raw, (self.n, raw.size))
        width = np.full(self.n, raw.size, np.int64) if mask is None else np.where(mask, raw.size, 0)
        self.pieces.append((mat, width))
        return self

    def hex(self, values: np.ndarray, width: np.ndarray | int | None) -> LineAssembler:
        """Upper-case hex of values, zero-padded to ``width`` digits (per line or one for all; None: as many
        digits as the value needs)."""
        if width is None:
            v64 = values.astype(np.uint64)
            width = np.ones(self.n, np.int64)
            for k in range(1, 16):
                width += v64 >= np.uint64(16 ** k)
        width = np.broadcast_to(np.asarray(width, np.int64), (self.n,)).copy()
        wmax = int(width.max()) if self.n else 0
        v = values.astype(np.uint64)
        mat = np.empty((self.n, wmax), np.uint8)
        for j in range(wmax):
            shift = (4 * np.maximum(width - 1 - j, 0)).astype(np.uint64)
            mat[:, j] = _HEX_UPPER[((v >> shift) & np.uint64(15)).astype(np.intp)]
        self.pieces.append((mat, width))
        return self

    def decimal(self, values: np.ndarray, min_width: int = 1, pad: str = "0", width: int | None = None
                ) -> LineAssembler:
        """Non-negative integers in decimal: at least ``min_width`` digits padded on the left with ``pad``, or
        right-aligned in exactly ``width`` characters (padded with spaces) when given."""
        v = values.astype(np.int64)
        ndig = np.ones(self.n, np.int64)
        for p in range(1, 19):
            ndig += v >= 10 ** p
        if width is None:
            w = np.maximum(ndig, min_width)
            fill = ord(pad)
        else:
            if self.n and int(ndig.max()) > width:
                raise ValueError(f"value too large for a field of {width} digits")
            w = np.full(self.n, width, np.int64)
            fill = 32
        wmax = int(w.max()) if self.n else 0
        mat = np.empty((self.n, wmax), np.uint8)
        for j in range(wmax):
            p = w - 1 - j  # power of ten of this column, per line
            digit = (v // _POW10[np.clip(p, 0, 18)]) % 10
            mat[:, j] = np.where((p >= 0) & (p < ndig), 48 + digit, fill)
        self.pieces.append((mat, w))
        return self

    def fixed(self, seconds: np.ndarray, decimals: int, min_int_width: int = 1, pad: str = "0",
              width: int | None = None) -> LineAssembler:
        """Non-negative seconds with ``decimals`` decimals (rounded half to even on the scaled value)."""
        scaled = np.rint(seconds * 10.0 ** decimals).astype(np.int64)
        ip, fp = np.divmod(scaled, 10 ** decimals)
        if width is not None:
            self.decimal(ip, width=width - decimals - 1)
        else:
            self.decimal(ip, min_width=min_int_width, pad=pad)
        self.text(".")
        return self.decimal(fp, min_width=decimals)

    def data_hex(self, data: np.ndarray, dlc: np.ndarray, sep: str = "") -> LineAssembler:
        """The first dlc bytes of each row as upper-case hex pairs, separated by ``sep``."""
        sepb = sep.encode("ascii")
        unit = 2 + len(sepb)
        wmax = 8 * unit
        mat = np.empty((self.n, wmax), np.uint8)
        for k in range(8):
            mat[:, k * unit] = _HEX_UPPER[data[:, k] >> 4]
            mat[:, k * unit + 1] = _HEX_UPPER[data[:, k] & 15]
            for j, c in enumerate(sepb):
                mat[:, k * unit + 2 + j] = c
        width = dlc.astype(np.int64) * unit - np.where(dlc > 0, len(sepb), 0)
        self.pieces.append((mat, width))
        return self

    def spaces(self, width: np.ndarray) -> LineAssembler:
        """A run of spaces of a width per line (0 allowed)."""
        width = np.maximum(np.asarray(width, np.int64), 0)
        wmax = int(width.max()) if self.n else 0
        self.pieces.append((np.full((self.n, wmax), 32, np.uint8), width))
        return self

    def build(self, eol: str = "\n") -> bytes:
        """All lines, each ended by ``eol``."""
        if self.n == 0:
            return b""
        self.text(eol)
        widths = np.stack([w for _, w in self.pieces], axis=1)
        line_len = widths.sum(axis=1)
        line_start = np.concatenate([[0], np.cumsum(line_len)[:-1]])
        out = np.empty(int(line_len.sum()), np.uint8)
        cursor = line_start.copy()
        for mat, w in self.pieces:
            for k in range(mat.shape[1]):
                rows = np.flatnonzero(w > k) if not (w > k).all() else None
                if rows is None:
                    out[cursor + k] = mat[:, k]
                elif rows.size:
                    out[cursor[rows] + k] = mat[rows, k]
            cursor += w
        return out.tobytes()


def write_in_chunks(fh, frames: FrameArrays, make_lines: Callable[[FrameArrays, int], bytes],
                    chunk: int = 250_000) -> None:
    """Write ``make_lines(part, first_index)`` for consecutive parts of the frames (bounded memory)."""
    for first in range(0, len(frames), chunk):
        fh.write(make_lines(frames.select(slice(first, first + chunk)), first))


def timestamps_origin(frames: FrameArrays) -> float:
    """Header start time [s] for formats that store offsets: 0 for relative time; for epoch time the earliest
    frame floored to the millisecond (headers store milliseconds)."""
    if not frames.epoch or len(frames) == 0:
        return 0.0
    return math.floor(float(frames.timestamp_s.min()) * 1000.0) / 1000.0

