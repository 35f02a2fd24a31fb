"""Drive cycles: speed-time schedules read from ``configs/cycles/<name>.csv`` (``time_s,speed_mph``)."""

from __future__ import annotations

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


def load_cycle(ref: str | Path) -> DriveCycle:
    import pandas as pd  # the CSV reader: imported by the commands that read a cycle, not by every config's

    path = resolve("cycles", ref)
    try:
        table = pd.read_csv(path, comment="#")
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError) as exc:
        raise ConfigError(f"not a readable cycle CSV ({exc})", path=path, hint="give time_s,speed_mph columns") from exc
    units = {"speed_mph": KPH_PER_MPH, "speed_kph": 1.0}
    speed_col = next((c for c in units if c in table.columns), None)
    if "time_s" not in table.columns or speed_col is None:
        raise ConfigError(f"columns are {', '.join(map(str, table.columns))}", path=path,
                          hint="a cycle has columns time_s and speed_mph (or speed_kph)")
    time = pd.to_numeric(table["time_s"], errors="coerce").to_numpy(dtype=float)
    speed = pd.to_numeric(table[speed_col], errors="coerce").to_numpy(dtype=float) * units[speed_col]
    text = path.read_text(encoding="utf-8", errors="replace")  # pandas read it; the lines only count the header
    header_lines = 1 + sum(1 for line in text.splitlines() if line.startswith("#"))
    bad = np.flatnonzero(~np.isfinite(time) | ~np.isfinite(speed) | (speed < 0))
    if bad.size:
        raise ConfigError("row has a missing, non-numeric or negative value", path=path,
                          line=int(bad[0]) + header_lines + 1, hint="fix the row")
    step = np.diff(time)
    if time.size < 2 or time[0] != 0 or (step <= 0).any():
        row = int(np.flatnonzero(step <= 0)[0]) + header_lines + 2 if (step <= 0).any() else header_lines + 1
        raise ConfigError("time must start at 0 and rise strictly", path=path, line=row, hint="fix the time column")
    time.setflags(write=False)
    speed.setflags(write=False)
    return DriveCycle(name=path.stem, time_s=time, speed_kph=speed, path=path)
