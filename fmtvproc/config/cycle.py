"""Drive cycles: speed-time schedules read from ``configs/cycles/<name>.csv`` (``time_s,speed_mph``)."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fmtvproc.config.registry import resolve
from fmtvproc.constants import KPH_PER_MPH
from fmtvproc.errors import ConfigError


@dataclass(frozen=True, eq=False)
class DriveCycle:
    """A speed trace: time [s] from 0, speed [km/h]; the arrays are read-only."""

    name: str
    time_s: np.ndarray
    speed_kph: np.ndarray
    path: Path

    @property
    def distance_km(self) -> float:
        """Distance [km] of the schedule, trapezoidal between its points."""
        return float(np.trapezoid(self.speed_kph, self.time_s) / 3600.0)

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1] - self.time_s[0])


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.nan


def load_cycle(ref: str | Path) -> DriveCycle:
    """A drive cycle from its CSV: columns time_s and speed_mph (or speed_kph), ``#`` starting a comment. Read
    with the standard library (two numeric columns; pandas' import alone would double ``config check``)."""
    path = resolve("cycles", ref)
    try:
        text = path.read_text(encoding="utf-8-sig")  # a byte-order mark (as spreadsheets write it) is not the header
    except (UnicodeDecodeError, OSError) as exc:
        raise ConfigError(f"not a readable cycle CSV ({exc})", path=path, hint="give time_s,speed_mph columns") from exc
    try:  # (line number, fields) of the lines that hold anything once their comment is cut
        rows = [(i, fields) for i, fields in enumerate(csv.reader(line.split("#", 1)[0] for line in
                                                                  text.splitlines()), start=1)
                if any(f.strip() for f in fields)]
    except csv.Error as exc:
        raise ConfigError(f"not a readable cycle CSV ({exc})", path=path, hint="give time_s,speed_mph columns") from exc
    if not rows:
        raise ConfigError("no header and no rows", path=path, hint="give time_s,speed_mph columns")
    header = [name.strip() for name in rows[0][1]]
    units = {"speed_mph": KPH_PER_MPH, "speed_kph": 1.0}
    speed_col = next((c for c in units if c in header), None)
    if "time_s" not in header or speed_col is None:
        raise ConfigError(f"columns are {', '.join(header)}", path=path, line=rows[0][0],
                          hint="a cycle has columns time_s and speed_mph (or speed_kph)")
    lines = [i for i, _ in rows[1:]]
    wide = next((i for i, fields in rows[1:] if len(fields) > len(header)), None)
    if wide is not None:
        raise ConfigError(f"row has more fields than the header's {len(header)}", path=path, line=wide,
                          hint="fix the row")
    it, isp = header.index("time_s"), header.index(speed_col)
    cell = lambda fields, k: _number(fields[k]) if k < len(fields) else math.nan  # noqa: E731
    time = np.array([cell(f, it) for _, f in rows[1:]], dtype=float)
    speed = np.array([cell(f, isp) for _, f in rows[1:]], dtype=float) * units[speed_col]
    bad = np.flatnonzero(~np.isfinite(time) | ~np.isfinite(speed) | (speed < 0))
    if bad.size:
        raise ConfigError("row has a missing, non-numeric or negative value", path=path, line=lines[int(bad[0])],
                          hint="fix the row")
    step = np.diff(time)
    if time.size < 2 or time[0] != 0 or (step <= 0).any():
        row = lines[int(np.flatnonzero(step <= 0)[0]) + 1] if (step <= 0).any() else (lines[0] if lines
                                                                                     else rows[0][0])
        raise ConfigError("time must start at 0 and rise strictly", path=path, line=row, hint="fix the time column")
    time.setflags(write=False)
    speed.setflags(write=False)
    return DriveCycle(name=path.stem, time_s=time, speed_kph=speed, path=path)
