"""candump (linux-can can-utils) logs: the ``-L``/``-l`` log file format and the console output.

Log file (``candump -L``, ``candump -l``, canplayer's input)::

    (1436509052.249713) can0 18FEF100#FFFF3C3CFFFFFFFF
    (1436509052.250011) can0 123#R            remote frame
    (1436509052.250011) can0 20000080#0000000000000000   error frame (CAN_ERR_FLAG in an 8-digit id)
    (1436509052.250200) can0 123##1112233     CAN FD frame (flags nibble after '##')

An 8-digit identifier is a 29-bit one, a 3-digit identifier an 11-bit one. Optional '.' separators in the data
and the ``_<dlc>`` suffix of classic frames with a DLC above 8 are accepted; python-can's ``R``/``T``
(receive/transmit) column after the frame is accepted. ``DROPCOUNT`` lines are counted as other records.

Console output (``candump can0``, ``-ta``, ``-tz``, ``-td``, optionally ``-x``, ``-a``, ``-e``, ``-i``)::

     (1436509052.249713)  can0  18FEF100   [8]  FF FF 3C 3C FF FF FF FF
     (000.000000)  can0  RX - -  18FEF100   [8]  FF FF 3C 3C FF FF FF FF   '..<<....'
      can0  18FEF100   [8]  FF FF 3C 3C FF FF FF FF                        (no timestamp: plain)

CAN FD frames print their length as ``[NN]`` with two digits and are skipped; ``remote request`` and
``ERRORFRAME`` lines are counted; the explanation lines that ``-e`` adds (starting with a tab) are counted as other
records. ``-td`` prints time since the previous frame: such a file reads as timestamps that go backwards (the
report says so). ``-tA`` (local date and time) and ``-S`` (byte-swapped) output are not supported.

Plain console output has no timestamps at all. Reading it is an error unless ``untimed_period_s`` is given,
which numbers the frames (frame k at k * period, relative time) and marks the report
``timestamps_synthesized``: nothing aligns such a log with the other recordings of a test.

Resolution: both formats carry microseconds; the writers round to 1 us.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from fmtvproc.canlog import registry
from fmtvproc.canlog.frames import FrameArrays
from fmtvproc.canlog.read import MAX_EXT_ID, MAX_STD_ID, ReadContext, first_lines
from fmtvproc.canlog.text import (
    COMMENT,
    BadLine,
    Layout,
    LineAssembler,
    LineFrame,
    LineParser,
    Skip,
    is_digits,
    read_text_frames,
    tokens,
    write_in_chunks,
)

CAN_ERR_FLAG = 0x20000000

_HEXDIGITS = frozenset("0123456789abcdefABCDEF")


def _is_hex(text: str) -> bool:
    return bool(text) and all(c in _HEXDIGITS for c in text)


def _timestamp_field(tok: tuple[int, int, str]) -> tuple[str, tuple[int, int, int] | None]:
    """The seconds inside '(...)' and their layout span (start, dot, end), or BadLine."""
    start, end, text = tok
    if not (text.startswith("(") and text.endswith(")")) or len(text) < 3:
        raise BadLine("timestamp must be '(seconds)'")
    inner = text[1:-1]
    if inner.startswith("-") or not all(is_digits(c) or c == "." for c in inner) or inner.count(".") > 1 \
            or inner.startswith(".") or inner.endswith("."):
        raise BadLine(f"timestamp '{inner}' is not a number of seconds")
    dot = inner.find(".")
    return inner, (start + 1, start + 1 + dot if dot >= 0 else -1, end - 1)


def _identifier(text: str) -> tuple[int, bool] | Skip:
    """(id, extended) from 3 or 8 hex digits; Skip('error') for an error frame; BadLine otherwise."""
    if not _is_hex(text):
        raise BadLine(f"identifier '{text}' is not hexadecimal")
    value = int(text, 16)
    if len(text) == 3:
        if value > MAX_STD_ID:
            raise BadLine(f"11-bit identifier {text} above 7FF")
        return value, False
    if len(text) == 8:
        if value & CAN_ERR_FLAG:
            return Skip("error")
        if value > MAX_EXT_ID:
            raise BadLine(f"29-bit identifier {text} above 1FFFFFFF")
        return value, True
    raise BadLine(f"identifier '{text}' must have 3 (11-bit) or 8 (29-bit) hex digits")


class LogParser(LineParser):
    """One line of a candump ``-L`` log."""

    def parse(self, line: str) -> LineFrame | Skip:
        toks = tokens(line)
        if not toks or toks[0][2].startswith("#"):
            return COMMENT
        if toks[0][2].startswith("DROPCOUNT"):
            return Skip("other")
        if len(toks) not in (3, 4):
            raise BadLine("expected '(seconds) interface id#data'")
        ts_text, ts_span = _timestamp_field(toks[0])
        fstart, _, frame = toks[2]
        choices = ()
        if len(toks) == 4:
            if toks[3][2] not in ("R", "T"):
                raise BadLine(f"unexpected '{toks[3][2]}' after the frame")
            choices = ((toks[3][0], (b"R", b"T")),)
        id_text, sep, data = frame.partition("#")
        if not sep:
            raise BadLine("no '#' between identifier and data")
        ident = _identifier(id_text)
        if isinstance(ident, Skip):
            return Skip("error", ts_text)
        can_id, extended = ident
        if data.startswith("#"):
            return Skip("fd", ts_text)
        if data[:1] in ("R", "r"):
            if len(data) > 2 or (len(data) == 2 and not is_digits(data[1])):
                raise BadLine(f"remote frame '{frame}' has a bad length")
            return Skip("remote", ts_text)
        reusable, long_dlc = True, False
        if "_" in data:
            data, _, code = data.partition("_")
            if len(data) != 16 or len(code) != 1 or code not in "9ABCDEFabcdef":
                raise BadLine(f"bad data length code suffix in '{frame}'")
            reusable, long_dlc = False, True
        if "." in data:
            data = data.replace(".", "")
            reusable = False
        if len(data) % 2 or len(data) > 16 or (data and not _is_hex(data)):
            raise BadLine(f"data '{data}' must be up to 8 bytes of hex digit pairs")
        dlc = len(data) // 2
        layout = None
        if reusable:
            id_start = fstart
            d0 = id_start + len(id_text) + 1
            layout = Layout(length=len(line), ts=ts_span, can_id=(id_start, id_start + len(id_text)), id_base=16,
                            data=tuple((d0 + 2 * k, d0 + 2 * k + 2) for k in range(dlc)), choices=choices)
        return LineFrame(ts_text, can_id, extended, dlc, bytes.fromhex(data), layout, bus=toks[1][2],
                         long_dlc=long_dlc)


class ConsoleParser(LineParser):
    """One line of candump console output; ``timed`` says whether the file's lines carry a timestamp."""

    stop_byte = ord("'")  # -a: the ASCII rendering of the data after the bytes

    def __init__(self, timed: bool | None):
        self.timed = timed

    def parse(self, line: str) -> LineFrame | Skip:
        if line.startswith("\t"):
            return Skip("other")  # -e: explanation of the error frame on the line before
        toks = tokens(line)
        if not toks:
            return COMMENT
        if toks[0][2].startswith("DROPCOUNT"):
            return Skip("other")
        i = 0
        ts_text = ts_span = None
        if toks[0][2].startswith("("):
            if not toks[0][2].endswith(")"):
                if len(toks) > 1 and toks[1][2].endswith(")") and "-" in toks[0][2]:
                    raise BadLine("candump -tA timestamps (local date and time) are not supported, use -ta or -L")
                raise BadLine("timestamp must be '(seconds)'")
            ts_text, ts_span = _timestamp_field(toks[0])
            i = 1
        if self.timed is True and ts_text is None:
            raise BadLine("no timestamp, unlike the lines before")
        if self.timed is False and ts_text is not None:
            raise BadLine("a timestamp in a file whose first frame has none")
        if len(toks) < i + 3:
            raise BadLine("expected 'interface id [dlc] data'")
        bus = toks[i][2]
        i += 1
        choices = []
        if toks[i][2] in ("RX", "TX"):  # -x: direction and the CAN FD flags BRS, ESI
            if len(toks) < i + 5 or toks[i + 1][2] not in ("-", "B") or toks[i + 2][2] not in ("-", "E"):
                raise BadLine("bad -x columns (expected 'RX|TX -|B -|E')")
            choices = [(toks[i][0], (b"RX", b"TX")), (toks[i + 1][0], (b"-", b"B")), (toks[i + 2][0], (b"-", b"E"))]
            i += 3
        id_start, id_end, id_text = toks[i]
        len_tok = toks[i + 1][2]
        if not (len_tok.startswith("[") and len_tok.endswith("]") and is_digits(len_tok[1:-1])):
            raise BadLine(f"data length '{len_tok}' must be '[n]'")
        ident = _identifier(id_text)
        n = int(len_tok[1:-1])
        if len(len_tok) == 4 or n > 8:
            return Skip("fd", ts_text)
        rest = toks[i + 2:]
        if rest and rest[0][2] == "remote":
            return Skip("remote", ts_text)
        if isinstance(ident, Skip):
            return Skip("error", ts_text)
        can_id, extended = ident
        if len(rest) < n:
            raise BadLine(f"{n} data bytes announced, {len(rest)} found")
        data_toks = rest[:n]
        binary = bool(data_toks) and all(len(t[2]) == 8 and set(t[2]) <= {"0", "1"} for t in data_toks)
        if binary:
            values = [int(t[2], 2) for t in data_toks]
        else:
            if not all(len(t[2]) == 2 and _is_hex(t[2]) for t in data_toks):
                raise BadLine("data bytes must be hex digit pairs")
            values = [int(t[2], 16) for t in data_toks]
        after = rest[n:]
        if after and not after[0][2].startswith("'"):
            raise BadLine(f"unexpected '{after[0][2]}' after the data bytes")
        layout = None
        if not binary:
            layout = Layout(length=len(line), ts=ts_span, can_id=(id_start, id_end), id_base=16,
                            data=tuple((t[0], t[1]) for t in data_toks), choices=tuple(choices))
        return LineFrame(ts_text, can_id, extended, n, bytes(values), layout, bus=bus)


# --------------------------------------------------------------------------------------------------------------
# readers
# --------------------------------------------------------------------------------------------------------------

def read_candump(path: Path, ctx: ReadContext, compressed: bool):
    """Frames of a candump ``-L`` log, in blocks, with their line numbers."""
    yield from read_text_frames(path, ctx, compressed, LogParser())


def read_console(path: Path, ctx: ReadContext, compressed: bool):
    """Frames of candump console output, in blocks, with their line numbers (see the module docstring)."""
    timed, line_no = None, None
    for k, line in enumerate(first_lines(path, compressed), start=1):
        if registry.sniff_candump_line(line) == "candump-console":
            timed, line_no = line.lstrip().startswith("("), k
            break
    if timed is False and ctx.untimed_period_s is None:
        raise ctx.fail("candump console output without timestamps (recorded without -t): the frames cannot be "
                       "placed in time", where=line_no,
                       hint="record with 'candump -L' or '-ta'; or number the frames with a period: "
                            "decode --untimed-period-s S")
    parser = ConsoleParser(timed)
    if timed is not False:
        yield from read_text_frames(path, ctx, compressed, parser)
        return
    ctx.report.timestamps_synthesized = True
    period = float(ctx.untimed_period_s)
    count = 0
    for frames, lines in read_text_frames(path, ctx, compressed, parser):
        ts = (count + np.arange(len(frames), dtype=np.float64)) * period
        count += len(frames)
        yield replace(frames, timestamp_s=ts), lines


# --------------------------------------------------------------------------------------------------------------
# writers
# --------------------------------------------------------------------------------------------------------------

def _id_fields(asm: LineAssembler, part: FrameArrays) -> LineAssembler:
    return asm.hex(part.can_id, np.where(part.extended, 8, 3))


def write_candump(fh, frames: FrameArrays) -> None:
    """candump ``-L`` lines, each frame on its bus's interface (``FrameArrays.bus_interfaces``), microseconds;
    epoch seconds with 10 digits as candump does."""
    min_int = 10 if frames.epoch else 1

    def lines(part: FrameArrays, _first: int) -> bytes:
        asm = LineAssembler(len(part)).text("(").fixed(part.timestamp_s, 6, min_int_width=min_int)
        asm.text(") ")
        for name, on in part.bus_interfaces():
            asm.text(f"{name} ", mask=on)
        _id_fields(asm, part).text("#").data_hex(part.data, part.dlc)
        return asm.build()

    write_in_chunks(fh, frames, lines)


def write_console(fh, frames: FrameArrays) -> None:
    """candump console lines as ``candump -ta`` (epoch) or ``-tz`` (relative) prints them, each frame on its
    bus's interface, microseconds.

    As candump does, 11-bit identifiers are indented once a 29-bit frame has been seen."""
    min_int = 10 if frames.epoch else 3
    eff_seen = np.maximum.accumulate(frames.extended.astype(bool)) if len(frames) else frames.extended

    def lines(part: FrameArrays, first: int) -> bytes:
        n = len(part)
        seen = eff_seen[first:first + n]
        asm = LineAssembler(n).text(" (").fixed(part.timestamp_s, 6, min_int_width=min_int)
        asm.text(")  ")
        for name, on in part.bus_interfaces():
            asm.text(f"{name}  ", mask=on)
        asm.text("     ", mask=seen & ~part.extended.astype(bool))
        _id_fields(asm, part).text("   [").decimal(part.dlc).text("] ")
        asm.text(" ", mask=part.dlc > 0).data_hex(part.data, part.dlc, sep=" ")
        return asm.build()

    write_in_chunks(fh, frames, lines)
