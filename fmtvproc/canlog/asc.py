"""Vector ASC (ASCII logging) files: CANoe/CANalyzer, python-can's ASCWriter and other tools.

::

    date Thu Nov 30 05:02:04.000 pm 2023
    base hex  timestamps absolute
    internal events logged
    // version 9.0.0
    Begin Triggerblock Thu Nov 30 05:02:04.000 pm 2023
       0.000000 Start of measurement
       0.010000 1  18FEF100x       Rx   d 8 FF FF 3C 3C FF FF FF FF  Length = 272000 BitCount = 140 ID = 419361024x
       0.011000 1  123             Rx   d 2 01 02
       0.012000 1  123             Rx   r
       0.013000 1  ErrorFrame
       0.014000 CANFD   1 Rx        123                                   0 0 8  8 11 22 33 44 55 66 77 88 ...
       1.000000 1  Statistic: D 0 R 0 XD 0 XR 0 E 0 O 0 B 0.00%
    End TriggerBlock

Timestamps are seconds from the start of measurement ("timestamps absolute") or from the previous event
("timestamps relative", summed here over all timestamped events). The ``date`` / ``Begin Triggerblock`` header is
the recording PC's local time without a zone: it goes into ``ReadReport.start_time`` and, with ``header_utc``, is
taken as UTC and added to the timestamps (epoch time). ``base dec`` files carry identifiers, DLC and data in
decimal. An identifier with an ``x`` suffix is a 29-bit one. Data lines may carry anything after their data bytes
(CANoe's ``Length = ... BitCount = ... ID = ...``); it is not read. ``CANFD`` lines are read as classic frames
when their flags say the EDL bit is clear and at most 8 bytes follow; other CAN FD frames are skipped. Event
lines (statistics, chip status, J1939 TP, system variables, markers) are counted as other records; lines
without a timestamp must be header lines or ``//`` comments.

Resolution: the writer writes microseconds (CANoe's default), timestamps from the first frame's millisecond.
"""

from __future__ import annotations

import re
from dataclasses import replace
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np

from fmtvproc.canlog.frames import FrameArrays
from fmtvproc.canlog.read import MAX_EXT_ID, MAX_STD_ID, ReadContext, first_lines, timestamps_origin
from fmtvproc.canlog.text import (
    COMMENT,
    BadLine,
    Layout,
    LineAssembler,
    LineFrame,
    LineParser,
    Skip,
    is_digits,
    iter_text_blocks_numbered,
    tokens,
    write_in_chunks,
)

_MONTHS = {"jan": 1, "feb": 2, "mar": 3, "mär": 3, "apr": 4, "may": 5, "mai": 5, "jun": 6, "jul": 7, "aug": 8,
           "sep": 9, "oct": 10, "okt": 10, "nov": 11, "dec": 12, "dez": 12}
_DATE_RE = re.compile(r"(?P<mon>\S+)\s+(?P<day>\d{1,2})\s+(?P<h>\d{1,2}):(?P<m>\d{2}):(?P<s>\d{2})(?:\.(?P<f>\d+))?"
                      r"(?:\s+(?P<ampm>am|pm))?\s+(?P<year>\d{4})", re.IGNORECASE)
_HEADER_PREFIXES = ("date ", "base ", "internal events", "no internal events", "//", "begin triggerblock",
                    "end triggerblock")
_DECIMAL_TS = re.compile(r"\d+(?:\.\d+)?\Z")
_FD_EDL = 0x1000
_FD_RTR = 0x0010


def parse_asc_date(text: str) -> datetime | None:
    """The naive datetime of an ASC header date ('Thu Nov 30 05:02:04.000 pm 2023', weekday optional)."""
    parts = text.split(None, 1)
    for candidate in (text, parts[1] if len(parts) > 1 else ""):
        m = _DATE_RE.match(candidate.strip())
        if not m:
            continue
        month = _MONTHS.get(m["mon"][:3].lower())
        if month is None:
            return None
        hour = int(m["h"])
        if m["ampm"]:
            hour = hour % 12 + (12 if m["ampm"].lower() == "pm" else 0)
        frac = (m["f"] or "0")[:6].ljust(6, "0")
        try:
            return datetime(int(m["year"]), month, int(m["day"]), hour, int(m["m"]), int(m["s"]), int(frac))
        except ValueError:
            return None
    return None


def format_asc_date(dt: datetime) -> str:
    """'Thu Jan 01 12:00:00.000 am 1970' (English, 12-hour clock with am/pm and milliseconds, as CANoe writes)."""
    hour12 = dt.hour % 12 or 12
    days = ("Mon", "Tue", "Wed", "Thu", "Fri", "Sat", "Sun")
    months = ("Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec")
    return (f"{days[dt.weekday()]} {months[dt.month - 1]} {dt.day:02d} {hour12:02d}:{dt.minute:02d}:"
            f"{dt.second:02d}.{dt.microsecond // 1000:03d} {'pm' if dt.hour >= 12 else 'am'} {dt.year}")


def _number(text: str, base: int) -> int | None:
    try:
        return int(text, base) if text and text.isalnum() else None
    except ValueError:
        return None


def _ts_span(tok: tuple[int, int, str]) -> tuple[int, int, int]:
    start, end, text = tok
    dot = text.find(".")
    return start, (start + dot) if dot >= 0 else -1, end


class AscParser(LineParser):
    """One line of an ASC file, given the header's number base."""

    stop_byte = ord("L")  # 'Length = ...' after the data bytes

    def __init__(self, base: int = 16):
        self.base = base

    def parse(self, line: str) -> LineFrame | Skip:
        toks = tokens(line)
        if not toks:
            return COMMENT
        ts_text = toks[0][2]
        if not _DECIMAL_TS.match(ts_text):
            low = line.strip().lower()
            if low.startswith(_HEADER_PREFIXES):
                return COMMENT
            raise BadLine("not an ASC line (expected a timestamp, a header line or a // comment)")
        if len(toks) == 1:
            raise BadLine("only a timestamp (truncated line?)")
        second = toks[1][2]
        if second == "CANFD":
            return self._canfd(toks, ts_text)
        if not is_digits(second):
            return Skip("other", ts_text)  # Start of measurement, CAN n Status, SV:, log trigger, ...
        if len(toks) < 3:
            raise BadLine("channel without an event (truncated line?)")
        id_tok = toks[2][2]
        if id_tok.lower().startswith("errorframe"):
            return Skip("error", ts_text)
        extended = id_tok[-1:] in ("x", "X")
        id_text = id_tok[:-1] if extended else id_tok
        can_id = _number(id_text, self.base)
        if can_id is None:
            return Skip("other", ts_text)  # Statistic:, J1939TP, symbolic events
        if len(toks) < 5:
            raise BadLine("frame line without direction and type (truncated line?)")
        direction, kind = toks[3][2], toks[4][2]
        if direction not in ("Rx", "Tx", "TxRq"):
            raise BadLine(f"direction '{direction}' must be Rx or Tx")
        if kind == "r":
            return Skip("remote", ts_text)
        if kind != "d":
            raise BadLine(f"frame type '{kind}' must be d (data) or r (remote)")
        if can_id > (MAX_EXT_ID if extended else MAX_STD_ID):
            raise BadLine(f"identifier {id_tok} out of range")
        if len(toks) < 6:
            raise BadLine("data frame without DLC (truncated line?)")
        dlc = _number(toks[5][2], self.base)
        if dlc is None or dlc > 15:
            raise BadLine(f"DLC '{toks[5][2]}' is not 0 to 15")
        n = min(dlc, 8)
        data_toks = toks[6:6 + n]
        if len(data_toks) < n:
            raise BadLine(f"{n} data bytes announced, {len(data_toks)} found (truncated line?)")
        values = [_number(t[2], self.base) for t in data_toks]
        if any(v is None or v > 255 for v in values) or (self.base == 16 and any(len(t[2]) > 2 for t in data_toks)):
            raise BadLine("data bytes are not numbers 0 to 255")
        layout = None
        if "." in ts_text and dlc <= 8 and direction in ("Rx", "Tx"):
            start, dot, end = _ts_span(toks[0])
            layout = Layout(length=len(line), ts=(0, dot, end), ts_padded=True,
                            can_id=(toks[2][0], toks[2][0] + len(id_text)), id_base=self.base,
                            data=tuple((t[0], t[1]) for t in data_toks), data_base=self.base,
                            choices=((toks[3][0], (b"Rx", b"Tx")),))
        return LineFrame(ts_text, can_id, extended, n, bytes(values), layout, bus=second, long_dlc=dlc > 8)

    def _canfd(self, toks, ts_text: str) -> LineFrame | Skip:
        # <ts> CANFD <ch> <dir> <id> [<symbolic name>] <brs> <esi> <dlc> <data length> <data...> <duration>
        #      <length> <flags> <crc> <bit timing ...>
        if len(toks) < 9:
            raise BadLine("CANFD line too short (truncated line?)")
        if toks[2][2].lower().startswith("errorframe") or toks[4][2].lower().startswith("errorframe"):
            return Skip("error", ts_text)
        id_tok = toks[4][2]
        extended = id_tok[-1:] in ("x", "X")
        can_id = _number(id_tok[:-1] if extended else id_tok, self.base)
        if can_id is None or can_id > (MAX_EXT_ID if extended else MAX_STD_ID):
            raise BadLine(f"CANFD identifier '{id_tok}' is not valid")
        i = 5 if is_digits(toks[5][2]) else 6
        if len(toks) < i + 4:
            raise BadLine("CANFD line too short (truncated line?)")
        length = _number(toks[i + 3][2], 10)
        if length is None or length > 64:
            raise BadLine(f"CANFD data length '{toks[i + 3][2]}' is not 0 to 64")
        data_toks = toks[i + 4:i + 4 + length]
        if len(data_toks) < length:
            raise BadLine(f"{length} data bytes announced, {len(data_toks)} found (truncated line?)")
        after = toks[i + 4 + length:]
        flags = _number(after[2][2], 16) if len(after) >= 3 else None
        if flags is not None and flags & _FD_RTR:
            return Skip("remote", ts_text)
        if flags is None or flags & _FD_EDL or length > 8:
            return Skip("fd", ts_text)
        values = [_number(t[2], 16) for t in data_toks]
        if any(v is None or v > 255 for v in values):
            raise BadLine("CANFD data bytes are not hex bytes")
        return LineFrame(ts_text, can_id, extended, length, bytes(values), None)


def _header(path: Path, compressed: bool) -> tuple[int, bool, datetime | None]:
    base, relative, start, block_start = 16, False, None, None
    for line in first_lines(path, compressed):
        low = line.strip().lower()
        if low.startswith("date "):
            start = parse_asc_date(line.strip()[5:])
        elif low.startswith("base "):
            parts = low.split()
            base = 10 if len(parts) > 1 and parts[1] == "dec" else 16
            relative = "relative" in parts[2:]
        elif low.startswith("begin triggerblock"):
            block_start = parse_asc_date(line.strip()[len("begin triggerblock"):].strip())
            break
        elif low and is_digits(low[0]):
            break
    return base, relative, block_start or start


def read_asc(path: Path, ctx: ReadContext, compressed: bool):
    """Frames of an ASC file, in blocks, with their line numbers (see the module docstring)."""
    base, relative, start = _header(path, compressed)
    ctx.report.start_time = start
    offset = 0.0
    if ctx.header_utc and start is not None:
        offset = start.replace(tzinfo=UTC).timestamp()
    parser = AscParser(base)
    running = 0.0
    for block in iter_text_blocks_numbered(path, compressed, ctx, parser):
        if relative:
            steps = np.nan_to_num(block.ts, nan=0.0)
            absolute = running + np.cumsum(steps)
            if absolute.size:
                running = float(absolute[-1])
            block.ts = absolute
        frames, lines = block.frames()
        if offset:
            frames = replace(frames, timestamp_s=frames.timestamp_s + offset)
        yield frames, lines


def write_asc(fh, frames: FrameArrays) -> None:
    """ASC with 'base hex timestamps absolute', each frame on its bus's channel (``FrameArrays.bus_numbers``),
    all frames Rx, microseconds, CRLF line ends.

    The header date is the earliest frame's time (UTC, milliseconds) for epoch frames and 1970-01-01 00:00 for
    relative frames; the timestamps are the offsets from it."""
    origin = timestamps_origin(frames)
    date = format_asc_date(datetime(1970, 1, 1) + timedelta(seconds=origin))
    fh.write((f"date {date}\r\nbase hex  timestamps absolute\r\ninternal events logged\r\n// version 9.0.0\r\n"
              f"Begin Triggerblock {date}\r\n   0.000000 Start of measurement\r\n").encode("ascii"))

    def lines(part: FrameArrays, _first: int) -> bytes:
        ext = part.extended.astype(bool)
        asm = LineAssembler(len(part)).fixed(part.timestamp_s - origin, 6, min_int_width=4, pad=" ")
        asm.text(" ").decimal(part.bus_numbers()).text("  ").hex(part.can_id, None).text("x", mask=ext)
        id_len = asm.pieces[-2][1] + ext
        asm.spaces(16 - id_len).text("Rx   d ").decimal(part.dlc)
        asm.text(" ", mask=part.dlc > 0).data_hex(part.data, part.dlc, sep=" ")
        return asm.build("\r\n")

    write_in_chunks(fh, frames, lines)
    fh.write(b"End TriggerBlock\r\n")
