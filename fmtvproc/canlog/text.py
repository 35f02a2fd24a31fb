"""The text formats' bulk engine (candump, ASC, TRC): parsing blocks of lines into frames and writing frames as
lines, fast, with the format's per-line parser as the only definition of a valid line.

Text formats are parsed by a bulk engine (:func:`parse_text_block`) on blocks of whole lines: lines are grouped
by length, one line of each group is parsed by the format's per-line parser, which also returns the positions of
its fields, and every other line of that length is checked against that layout and converted with numpy
(vectorised hex and decimal digits); lines that do not fit any layout are parsed one by one. The per-line parser
alone defines what a valid line is; the bulk path only makes the common case fast.

Writing goes the other way: :class:`LineAssembler` builds the lines of a chunk of frames field by field with numpy,
every line at once, and :func:`write_in_chunks` writes them a chunk at a time (bounded memory).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fmtvproc.canlog.frames import NO_BUS, FrameArrays
from fmtvproc.canlog.read import MAX_EXT_ID, MAX_STD_ID, ReadContext, _Damaged, iter_text_blocks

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
    #: spans of any printable non-space characters (message numbers); a bus label is not one of them but a
    #: literal of the layout, so that a layout reads the lines of one bus (a log of two buses has two layouts)
    free: tuple[tuple[int, int], ...] = ()
    #: (start, alternatives): a span holding one of a few fixed strings of equal length (Rx/Tx)
    choices: tuple[tuple[int, tuple[bytes, ...]], ...] = ()
    #: the integer part of the timestamp span is a right-aligned column: it may start with spaces
    ts_padded: bool = False
    #: right-aligned columns of printable characters (message numbers): spaces, then at least one character
    padded_free: tuple[tuple[int, int], ...] = ()
    #: spans of decimal digits that are not read (message numbers)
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
    #: the bus the line names (candump's interface, ASC's channel, TRC's bus), NO_BUS if the format has none
    bus: str = NO_BUS
    #: the line's data length code was 9-15 (classic CAN: 8 data bytes), read as dlc 8
    long_dlc: bool = False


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
    channel: np.ndarray  # index into ``buses``
    buses: list = field(default_factory=list)

    def bus_code(self, label: str) -> int:
        if label not in self.buses:
            self.buses.append(label)
        return self.buses.index(label)

    def frames(self) -> tuple[FrameArrays, np.ndarray]:
        """The data frames of the block and their 1-based line numbers."""
        if len(self.buses) > 1:  # the layouts met the buses in their own order: put them in the lines' order
            on = [(self.channel == k) & self.is_frame for k in range(len(self.buses))]
            first = [int(np.argmax(m)) if m.any() else m.size for m in on]
            order = np.argsort(first, kind="stable")
            self.channel = np.argsort(order).astype(np.uint16)[self.channel]
            self.buses = [self.buses[k] for k in order]
        buses = tuple(self.buses) or (NO_BUS,)
        if self.is_frame.all():
            return (FrameArrays(self.ts, self.can_id, self.extended, self.dlc, self.data, channel=self.channel,
                                buses=buses), np.arange(self.first_line, self.first_line + self.is_frame.size))
        idx = np.flatnonzero(self.is_frame)
        return (FrameArrays(self.ts[idx], self.can_id[idx], self.extended[idx], self.dlc[idx], self.data[idx],
                            channel=self.channel[idx], buses=buses), idx + self.first_line)


def _line_bounds(buf: np.ndarray, block: bytes, stop_byte: int | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each line's start, its end (before a CR) and the length of its frame part: up to the layout's stop byte
    where one follows a space (a comment or trailing fields), else the whole line."""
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
    if stop_byte is not None and block.find(bytes([stop_byte])) >= 0:
        pos = np.flatnonzero(buf == stop_byte)
        pos = pos[(pos > 0) & (buf[np.maximum(pos - 1, 0)] == 32)]
        if pos.size:
            line_of = np.searchsorted(starts, pos, side="right") - 1
            first = np.ones(pos.size, bool)
            first[1:] = line_of[1:] != line_of[:-1]
            lo, po = line_of[first], pos[first]
            eff[lo] = np.minimum(eff[lo], po)
    return starts, ends, eff - starts


def _parse_lines(rows: np.ndarray, block: bytes, starts: np.ndarray, ends: np.ndarray, parser: LineParser,
                 out: TextBlock, ctx: ReadContext) -> None:
    """The lines ``rows`` of the block one by one with the per-line parser, into ``out``; bad lines to ``ctx``."""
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
                out.channel[r] = out.bus_code(res.bus)
                if res.long_dlc:
                    ctx.count("long_dlc")
                out.data[r, :len(res.data)] = np.frombuffer(res.data, np.uint8)
            else:
                if res.ts_text is not None:
                    out.ts[r] = decimal_seconds(res.ts_text, exp)
                ctx.count(res.kind)
        except BadLine as exc:
            ctx.bad(out.first_line + r, f"{exc}: '{_excerpt(text)}'")


def parse_text_block(block: bytes, first_line: int, parser: LineParser, ctx: ReadContext) -> TextBlock:
    """Parse a block of whole lines (see the module docstring); bad lines go to ``ctx.bad`` in line order."""
    buf = np.frombuffer(block, np.uint8)
    starts, ends, lengths = _line_bounds(buf, block, parser.stop_byte)
    n = ends.size

    out = TextBlock(first_line, np.zeros(n, bool), np.full(n, np.nan), np.zeros(n, np.uint32), np.zeros(n, bool),
                    np.zeros(n, np.uint8), np.zeros((n, 8), np.uint8), np.zeros(n, np.uint16))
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
                out.channel[:] = out.bus_code(res.bus)
                pending = pending[:0]
                break
            rows = pending[ok]
            out.is_frame[rows] = True
            out.ts[rows] = ts[ok]
            out.can_id[rows] = can_id[ok]
            out.extended[rows] = res.extended
            out.dlc[rows] = res.dlc
            out.data[rows] = data[ok]
            out.channel[rows] = out.bus_code(res.bus)
            pending = pending[~ok]
        slow.append(pending)

    rows = np.sort(np.concatenate(slow)) if slow else np.zeros(0, np.int64)
    _parse_lines(rows, block, starts, ends, parser, out, ctx)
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
