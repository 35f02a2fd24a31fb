"""PCAN TRC trace files (PEAK-System PCAN-View, PCAN-Explorer, python-can's TRCWriter), file versions 1.0 to 2.1.

Version 1.x lines (1.0 has no type column, 1.2 and 1.3 add the bus, 1.3 a reserved '-' column)::

         1)      1841.0  Rx         0001  8  00 00 00 00 00 00 00 00
         2)      1842.3 1  Rx     18EFC8E3 -  8  01 02 03 04 05 06 07 08
         3)      1843.0  Rx         0300  1  RTR

Version 2.x lines follow the ``;$COLUMNS=`` header (default ``N,O,T,I,d,l,D``; PCAN-View writes
``N,O,T,B,I,d,R,L,D``)::

          1         0.000 DT  1 18F00503 Rx -  8    7E E5 DC 01 F4 99 19 99

The time offset (O) is in milliseconds from ``;$STARTTIME=`` (days since 1899-12-30, the recording PC's local time
without a zone): the reader returns the offsets, puts the start into ``ReadReport.start_time`` and adds it with
``header_utc`` (epoch time; the start rounded to 1 us). Identifiers of more than 4 hex digits are 29-bit ones.
Message types: DT data; RR remote; FD, FB, FE, BI CAN FD (skipped); ER (and 1.x ``Error``) error frames; ST, EC,
EV (and 1.x ``Warng``, ``Info``, bus-information lines with id FFFFFFFF) are counted as other records.

Resolution: the writer (version 2.1) writes 1 us (milliseconds with three decimals).
"""

from __future__ import annotations

from dataclasses import replace
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np

from fmtvproc.canlog.frames import NO_BUS, FrameArrays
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

#: 1970-01-01 as days since 1899-12-30 (the OLE automation date of $STARTTIME)
UNIX_EPOCH_DAYS = 25569
_OLE_EPOCH = datetime(1899, 12, 30)
_HEXDIGITS = frozenset("0123456789abcdefABCDEF")
_FD_TYPES = frozenset({"FD", "FB", "FE", "BI"})
_OTHER_TYPES = frozenset({"ST", "EC", "EV"})
_DEFAULT_V20_COLUMNS = "N,O,T,I,d,l,D"


def _hex_id(tok: tuple[int, int, str]) -> tuple[int, bool]:
    text = tok[2]
    if not text or not all(c in _HEXDIGITS for c in text):
        raise BadLine(f"identifier '{text}' is not hexadecimal")
    value = int(text, 16)
    extended = len(text) > 4
    if value > (MAX_EXT_ID if extended else MAX_STD_ID):
        raise BadLine(f"identifier {text} out of range")
    return value, extended


def _data(data_toks, n: int) -> bytes:
    if len(data_toks) < n:
        raise BadLine(f"{n} data bytes announced, {len(data_toks)} found (truncated line?)")
    if not all(len(t[2]) == 2 and t[2][0] in _HEXDIGITS and t[2][1] in _HEXDIGITS for t in data_toks[:n]):
        raise BadLine("data bytes must be hex digit pairs")
    return bytes(int(t[2], 16) for t in data_toks[:n])


def _ts(tok: tuple[int, int, str]) -> tuple[str, tuple[int, int, int] | None]:
    start, end, text = tok
    if not text or not all(is_digits(c) or c == "." for c in text) or text.count(".") > 1 or text[0] == "." \
            or text[-1] == ".":
        raise BadLine(f"time offset '{text}' is not a number of milliseconds")
    dot = text.find(".")
    return text, (start, start + dot if dot >= 0 else -1, end)


class TrcParser(LineParser):
    """One line of a TRC file of a given version (and columns for 2.x)."""

    ts_exp = -3  # milliseconds

    def __init__(self, version: str, columns: str | None = None):
        self.version = version
        self.v2 = version.startswith("2")
        cols = (columns or _DEFAULT_V20_COLUMNS).split(",")
        self.columns = {c: i for i, c in enumerate(cols)}
        if self.v2:
            missing = [c for c in ("O", "T", "I", "D") if c not in self.columns]
            if missing or not ({"L", "l"} & set(self.columns)):
                raise ValueError(f"$COLUMNS lacks {', '.join(missing) or 'L or l'}")

    def parse(self, line: str) -> LineFrame | Skip:
        toks = tokens(line)
        if not toks or toks[0][2].startswith(";"):
            return COMMENT
        return self._v2(line, toks) if self.v2 else self._v1(line, toks)

    def _v1(self, line: str, toks) -> LineFrame | Skip:
        if not (toks[0][2].endswith(")") and is_digits(toks[0][2][:-1])):
            raise BadLine("expected 'N)' message number")
        if len(toks) < 4:
            raise BadLine("line too short (truncated line?)")
        ts_text, ts_span = _ts(toks[1])
        ts_span = (toks[0][1] + 1, ts_span[1], ts_span[2])  # right-aligned after 'N) '
        padded = [(0, toks[0][1] - 1)]
        free: list[tuple[int, int]] = []
        bus = NO_BUS
        i = 2
        choices = []
        if self.version != "1.0":
            if is_digits(toks[i][2]):  # 1.2/1.3 bus
                bus = toks[i][2]
                i += 1
            kind = toks[i][2]
            if kind == "Error":
                return Skip("error", ts_text)
            if kind not in ("Rx", "Tx"):
                return Skip("other", ts_text)
            choices.append((toks[i][0], (b"Rx", b"Tx")))
            i += 1
        if len(toks) < i + 2:
            raise BadLine("line too short (truncated line?)")
        if toks[i][2] == "FFFFFFFF":
            return Skip("other", ts_text)
        can_id, extended = _hex_id(toks[i])
        id_span = (toks[i][0], toks[i][1])
        i += 1
        if toks[i][2] == "-":
            i += 1
        if len(toks) <= i or not is_digits(toks[i][2]):
            raise BadLine("data length code missing or not a number")
        dlc = int(toks[i][2])
        rest = toks[i + 1:]
        if rest and rest[0][2] == "RTR":
            return Skip("remote", ts_text)
        if rest and rest[0][2] == "ERROR":  # 1.0 marks an error frame in its data ('4  ERROR 00 19 08 08')
            return Skip("error", ts_text)
        if dlc > 8:
            raise BadLine(f"data length code {dlc} above 8")
        data = _data(rest, dlc)
        layout = Layout(len(line), ts_span, id_span, 16, tuple((t[0], t[1]) for t in rest[:dlc]), free=tuple(free),
                        choices=tuple(choices), ts_padded=True, padded_digits=tuple(padded))
        return LineFrame(ts_text, can_id, extended, dlc, data, layout, bus=bus)

    def _v2(self, line: str, toks) -> LineFrame | Skip:
        col = self.columns
        if len(toks) <= max(col["O"], col["T"]):
            raise BadLine("line too short (truncated line?)")
        if "N" in col and col["N"] < len(toks) and not is_digits(toks[col["N"]][2]):
            raise BadLine(f"message number '{toks[col['N']][2]}' is not a number")
        ts_text, ts_span = _ts(toks[col["O"]])
        kind = toks[col["T"]][2]
        if kind == "ER":
            return Skip("error", ts_text)
        if kind == "RR":
            return Skip("remote", ts_text)
        if kind in _FD_TYPES:
            return Skip("fd", ts_text)
        if kind in _OTHER_TYPES:
            return Skip("other", ts_text)
        if kind != "DT":
            raise BadLine(f"unknown message type '{kind}'")
        d_index = col["D"]
        if len(toks) < d_index:
            raise BadLine("line too short (truncated line?)")
        can_id, extended = _hex_id(toks[col["I"]])
        len_col = col.get("L", col.get("l"))
        if not is_digits(toks[len_col][2]):
            raise BadLine(f"data length '{toks[len_col][2]}' is not a number")
        dlc = int(toks[len_col][2])
        if dlc > 8:
            raise BadLine(f"data length {dlc} above 8 in a classic CAN frame")
        rest = toks[d_index:]
        data = _data(rest, dlc)
        if len(rest) > dlc:
            raise BadLine(f"unexpected '{rest[dlc][2]}' after the data bytes")
        free, padded, digits, choices, bus = [], [], [], [], NO_BUS
        o_index = col["O"]
        o_start = toks[o_index - 1][1] + 1 if o_index > 0 else 0  # right-aligned column after the one before
        ts_span = (o_start, ts_span[1], ts_span[2])
        for name, index in col.items():
            if name == "N" and index == 0:
                padded.append((0, toks[0][1]))
            elif name == "N":
                digits.append((toks[index][0], toks[index][1]))
            elif name == "B" and index < len(toks):
                bus = toks[index][2]
            elif name == "d" and index < len(toks):
                if toks[index][2] not in ("Rx", "Tx"):
                    raise BadLine(f"direction '{toks[index][2]}' must be Rx or Tx")
                choices.append((toks[index][0], (b"Rx", b"Tx")))
        layout = Layout(len(line), ts_span, (toks[col["I"]][0], toks[col["I"]][1]), 16,
                        tuple((t[0], t[1]) for t in rest[:dlc]), free=tuple(free), choices=tuple(choices),
                        ts_padded=True, padded_digits=tuple(padded), digits=tuple(digits))
        return LineFrame(ts_text, can_id, extended, dlc, data, layout, bus=bus)


def _header(path: Path, compressed: bool) -> tuple[str | None, float | None, str | None, str | None, str | None]:
    version = start_days = columns = first_data = bad_start = None
    for line in first_lines(path, compressed):
        text = line.strip()
        if text.startswith(";$FILEVERSION="):
            version = text.split("=", 1)[1].strip()
        elif text.startswith(";$STARTTIME="):
            value = text.split("=", 1)[1].strip().rstrip(";").strip()  # 1.2 writes a ';' after the value
            try:
                start_days = float(value)
            except ValueError:
                start_days = None
                bad_start = value
        elif text.startswith(";$COLUMNS="):
            columns = text.split("=", 1)[1].strip()
        elif text and not text.startswith(";"):
            first_data = text
            break
    return version, start_days, columns, first_data, bad_start


def read_trc(path: Path, ctx: ReadContext, compressed: bool):
    """Frames of a TRC file, in blocks, with their line numbers (see the module docstring)."""
    version, start_days, columns, first_data, bad_start = _header(path, compressed)
    if bad_start is not None:
        ctx.report.notes.append(f"$STARTTIME '{bad_start}' is not a number of days: the file's start time is unknown")
    if version is None:  # no header: 1.0 has no type column, 1.1 does
        toks = (first_data or "").split()
        version = "1.1" if len(toks) > 2 and toks[2] in ("Rx", "Tx", "Warng", "Error") else "1.0"
    if version not in ("1.0", "1.1", "1.2", "1.3", "2.0", "2.1"):
        raise ctx.fail(f"TRC file version {version} is not supported", hint="supported: 1.0 to 2.1")
    try:
        parser = TrcParser(version, columns)
    except ValueError as exc:
        raise ctx.fail(f"TRC header: {exc}", hint="check the ;$COLUMNS= line") from None
    offset = 0.0
    if start_days is not None:
        try:
            ctx.report.start_time = _OLE_EPOCH + timedelta(days=start_days)
        except OverflowError:
            raise ctx.fail(f"TRC $STARTTIME {start_days} is not a date") from None
        if ctx.header_utc:
            offset = round((start_days - UNIX_EPOCH_DAYS) * 86400.0, 6)
    for block in iter_text_blocks_numbered(path, compressed, ctx, parser):
        frames, lines = block.frames()
        if offset:
            frames = replace(frames, timestamp_s=frames.timestamp_s + offset)
        yield frames, lines


def write_trc(fh, frames: FrameArrays) -> None:
    """TRC version 2.1 (columns N,O,T,B,I,d,R,L,D), each frame on its bus's number, Rx, 1 us, CRLF line ends.

    ``$STARTTIME`` is the earliest frame's time (UTC, milliseconds) for epoch frames and 1970-01-01 for relative
    frames; the offsets count from it. Messages are numbered from 1 as PCAN-View does."""
    origin = timestamps_origin(frames)
    start = datetime(1970, 1, 1) + timedelta(seconds=origin)
    days = UNIX_EPOCH_DAYS + origin / 86400.0
    header = [
        ";$FILEVERSION=2.1",
        f";$STARTTIME={days!r}",
        ";$COLUMNS=N,O,T,B,I,d,R,L,D",
        ";",
        f";   Start time: {start:%d.%m.%Y %H:%M:%S}.{start.microsecond // 1000:03d}.0 (UTC)",
        ";   Generated by fmtvproc",
        ";-------------------------------------------------------------------------------",
        ";   Bus   Name            Connection               Protocol",
        ";   1     can0            N/A                      CAN",
        ";-------------------------------------------------------------------------------",
        ";   Message   Time    Type    ID     Rx/Tx",
        ";   Number    Offset  |  Bus  [hex]  |  Reserved",
        ";   |         [ms]    |  |    |      |  |  Data Length Code",
        ";   |         |       |  |    |      |  |  |    Data [hex] ...",
        ";   |         |       |  |    |      |  |  |    |",
        ";---+-- ------+------ +- +- --+----- +- +- +--- +- -- -- -- -- -- -- --",
    ]
    fh.write(("\r\n".join(header) + "\r\n").encode("ascii"))

    def lines(part: FrameArrays, first: int) -> bytes:
        n = len(part)
        ext = part.extended.astype(bool)
        asm = LineAssembler(n).decimal(first + 1 + np.arange(n, dtype=np.int64), min_width=7, pad=" ").text(" ")
        asm.fixed((part.timestamp_s - origin) * 1000.0, 3, min_int_width=9, pad=" ").text(" DT  ")
        asm.decimal(part.bus_numbers()).text(" ")
        asm.text("    ", mask=~ext).hex(part.can_id, ext * 4 + 4).text(" Rx -  ").decimal(part.dlc).text("   ")
        asm.text(" ", mask=part.dlc > 0).data_hex(part.data, part.dlc, sep=" ")
        return asm.build("\r\n")

    write_in_chunks(fh, frames, lines)
