"""Which CAN log format a file is, by suffix (docs/contract.md §2), and where its reader and writer are.

| format          | suffixes                 | content                                                    |
|-----------------|--------------------------|------------------------------------------------------------|
| candump         | .log, .log.gz            | candump -L log: ``(1234.567890) can0 18FEF100#FFFF...``     |
| candump-console | .txt, .txt.gz (and .log) | candump console output, plain or -ta/-tz/-td:               |
|                 |                          | ``(000.000000)  can0  18FEF100   [8]  FF FF ...``           |
| asc             | .asc, .asc.gz            | Vector ASCII log                                           |
| blf             | .blf                     | Vector binary logging format                               |
| trc             | .trc, .trc.gz            | PCAN trace, file versions 1.0 to 2.1                       |
| mf4             | .mf4 (any case)          | ASAM MDF 4 bus logging, as CANedge loggers write it        |

Suffixes match in any letter case. ``.log`` and ``.txt`` files are sniffed: the first line that looks like a
frame decides between candump ``-L`` (``id#data``) and console output (``[dlc]`` column); a file in which
no line looks like either is read as the suffix's default format, whose parser then names the first bad line.
gzip compression is recognised by its magic bytes, whatever the suffix.
"""

from __future__ import annotations

import importlib
import re
from dataclasses import dataclass
from pathlib import Path

from fmtvproc.errors import UsageError


@dataclass(frozen=True)
class FormatSpec:
    name: str
    title: str
    suffixes: tuple[str, ...]
    text: bool
    module: str
    read: str
    write: str | None
    #: the content decides between the candump formats
    sniff: bool = False


_SPECS = (
    FormatSpec("candump", "candump -L log", (".log", ".log.gz"), True, "fmtvproc.canlog.candump",
               "read_candump", "write_candump", sniff=True),
    FormatSpec("candump-console", "candump console output (plain, -ta, -tz)", (".txt", ".txt.gz"), True,
               "fmtvproc.canlog.candump", "read_console", "write_console", sniff=True),
    FormatSpec("asc", "Vector ASC", (".asc", ".asc.gz"), True, "fmtvproc.canlog.asc", "read_asc", "write_asc"),
    FormatSpec("blf", "Vector BLF", (".blf",), False, "fmtvproc.canlog.blf", "read_blf", "write_blf"),
    FormatSpec("trc", "PCAN TRC", (".trc", ".trc.gz"), True, "fmtvproc.canlog.trc", "read_trc", "write_trc"),
    FormatSpec("mf4", "ASAM MDF 4 (MF4)", (".mf4",), False, "fmtvproc.canlog.mf4", "read_mf4", "write_mf4"),
)

FORMATS: dict[str, FormatSpec] = {s.name: s for s in _SPECS}


def supported() -> str:
    """The supported formats and suffixes, for messages."""
    return "; ".join(f"{s.name} ({', '.join(s.suffixes)})" for s in _SPECS)


def get(name: str) -> FormatSpec:
    try:
        return FORMATS[name]
    except KeyError:
        raise UsageError(f"unknown CAN log format '{name}'", hint=f"use one of: {supported()}") from None


def format_for(path: str | Path, fmt: str | None = None, *, for_writing: bool = False) -> FormatSpec:
    """The format of a file: ``fmt`` if given, else by suffix (longest match, any case). UsageError if none."""
    if fmt is not None:
        spec = get(fmt)
    else:
        name = Path(path).name.lower()
        matches = [(len(suf), s) for s in _SPECS for suf in s.suffixes if name.endswith(suf)]
        if not matches:
            raise UsageError(f"unknown CAN log suffix in '{Path(path).name}'",
                             hint=f"supported formats: {supported()}")
        spec = max(matches, key=lambda m: m[0])[1]
    if for_writing and spec.write is None:
        raise UsageError(f"{spec.title} files cannot be written", hint=f"supported formats: {supported()}")
    return spec


def reader(name: str):
    """``read(path, ctx, compressed) -> Iterator[(FrameArrays, lines or None)]`` of a format."""
    spec = get(name)
    return getattr(importlib.import_module(spec.module), spec.read)


def writer(name: str):
    """``write(binary_file, frames)`` of a format."""
    spec = get(name)
    return getattr(importlib.import_module(spec.module), spec.write)


_LOG_LINE = re.compile(r"\s*\([^)\s]*\)\s+\S+\s+[0-9A-Fa-f]+#")
_CONSOLE_LINE = re.compile(r"\s*(?:\([^)]*\)\s+)?\S+\s+(?:[RT]X\s+\S\s+\S\s+)?[0-9A-Fa-f]+\s+\[\d+\]")


def sniff_candump_line(line: str) -> str | None:
    """'candump' for a ``-L`` frame line, 'candump-console' for a console frame line, else None."""
    if _LOG_LINE.match(line):
        return "candump"
    if _CONSOLE_LINE.match(line):
        return "candump-console"
    return None
