"""LapDAQ exports (docs/contract.md §2): analog channels at 10 Hz with ``# key: value`` metadata lines.

Conversions (study §4.3): cup anemometer 1.25 mph per Hz, threshold 1.2 mph (below it the cups stand still and
the relative wind reads 0); wind vane 0-5 V over 0-355 deg with a ~5 deg dead band at the end, mounted with the
dead band aft (vane angle = wind direction + offset, offset 180 deg by default, a key of the installation); yaw
folded into (-180, 180]; lap distance to grade through the track config.
"""

from __future__ import annotations

import io
import re
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd

from fmtvproc.config.track import Track
from fmtvproc.constants import KPH_PER_MPH
from fmtvproc.errors import InputDataError

MPH_PER_HZ = 1.25
THRESHOLD_MPH = 1.2
VANE_SPAN_DEG = 355.0
VANE_FULL_V = 5.0
DEAD_BAND_CENTRE_DEG = 357.5  # a reading at the end of the range lies somewhere in the 355-360 deg gap
_HEADER = re.compile(r"^\s*(?P<name>[^\[\]]+?)\s*\[(?P<unit>[^\]]*)\]\s*$")
CHANNELS = {"Time": "s", "WindSpeed": "Hz", "WindVane": "V", "FuelFlow": "kg/h", "LapDist": "m"}


@dataclass(frozen=True)
class LapdaqRecord:
    table: pd.DataFrame  # time_s and the canonical channels
    meta: dict  # the '# key: value' lines
    start_utc: datetime | None
    path: Path
    warnings: tuple[str, ...] = ()  # what was dropped or is missing, for decode to say


def fold_deg(angle) -> np.ndarray:
    """Fold an angle [deg] into (-180, 180]."""
    a = np.mod(np.asarray(angle, float) + 180.0, 360.0) - 180.0
    return np.where(a == -180.0, 180.0, a)


def wind_speed_kph(hz) -> np.ndarray:
    """Relative wind [km/h] from the anemometer frequency [Hz]: 1.25 mph/Hz; below the 1.2 mph threshold 0."""
    mph = np.asarray(hz, float) * MPH_PER_HZ
    return np.where(mph >= THRESHOLD_MPH, mph * KPH_PER_MPH, 0.0)


def yaw_deg(volts, vane_offset_deg: float = 180.0) -> np.ndarray:
    """Yaw [deg] from the vane voltage [V]: 0-5 V over 0-355 deg, the dead band read as its centre."""
    v = np.asarray(volts, float)
    vane = np.where(v >= VANE_FULL_V, DEAD_BAND_CENTRE_DEG, np.clip(v, 0.0, None) / VANE_FULL_V * VANE_SPAN_DEG)
    return fold_deg(vane - vane_offset_deg)


def _parse_utc(text: str, path: Path, line: int) -> datetime:
    try:
        stamp = datetime.fromisoformat(text.strip().replace("Z", "+00:00"))
    except ValueError as exc:
        raise InputDataError(f"start_utc '{text.strip()}' is not an ISO time", path=path, line=line,
                             hint="write it as 2009-02-17T16:02:11Z") from exc
    return stamp if stamp.tzinfo else stamp.replace(tzinfo=UTC)


def read_lapdaq(path: str | Path, track: Track | None = None, *, vane_offset_deg: float = 180.0) -> LapdaqRecord:
    """Read a LapDAQ CSV into canonical channels: time_s, wind_speed_rel_kph, wind_yaw_deg, fuel_flow_kgph,
    lap_distance_m and (with a track) grade_pct."""
    path = Path(path)
    try:
        raw_bytes = path.read_bytes()
        if raw_bytes[:2] == b"\x1f\x8b":  # gzip, whatever the suffix
            import gzip

            raw_bytes = gzip.decompress(raw_bytes)
        text = raw_bytes.decode("utf-8")
    except (OSError, UnicodeDecodeError, EOFError) as exc:
        raise InputDataError(f"cannot read LapDAQ file ({exc})", path=path, hint="give a UTF-8 CSV") from exc
    lines = text.splitlines()
    meta, start_utc, header_line = {}, None, None
    for i, line in enumerate(lines, start=1):
        if line.startswith("#"):
            key, _, value = line[1:].partition(":")
            meta[key.strip()] = value.strip()
            if key.strip() == "start_utc":
                start_utc = _parse_utc(value, path, i)
            continue
        if line.strip():
            header_line = i
            break
    if header_line is None:
        raise InputDataError("no header line", path=path, hint="a LapDAQ export has a 'Name [unit]' header")
    names = {}
    for col in lines[header_line - 1].split(","):
        match = _HEADER.match(col)
        if not match:
            raise InputDataError(f"column '{col}' is not 'Name [unit]'", path=path, line=header_line,
                                 hint="give the LapDAQ export header unchanged")
        name, unit = match.group("name"), match.group("unit")
        if name in CHANNELS and unit != CHANNELS[name]:
            raise InputDataError(f"column {name} is in [{unit}], expected [{CHANNELS[name]}]", path=path,
                                 line=header_line, hint="export the channel in the LapDAQ's native unit")
        names[col] = name
    missing = [c for c in ("Time", "LapDist") if c not in names.values()]
    if missing:
        raise InputDataError(f"missing column(s) {', '.join(missing)}", path=path, line=header_line,
                             hint="export Time [s] and LapDist [m] at least")
    warnings = []
    n_fields = lines[header_line - 1].count(",") + 1
    last = len(lines)
    while last > header_line and not lines[last - 1].strip():
        last -= 1
    if last > header_line + 1 and lines[last - 1].count(",") + 1 < n_fields:  # a recorder stopped mid-line
        warnings.append(f"line {last} is cut short ({lines[last - 1].count(',') + 1} of {n_fields} fields): "
                        "dropped")
        last -= 1
    body = "\n".join(lines[header_line - 1:last])
    try:
        raw = pd.read_csv(io.StringIO(body), dtype=str, keep_default_na=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, ValueError) as exc:
        raise InputDataError(f"not a LapDAQ table ({' '.join(str(exc).split())})", path=path,
                             hint="give the LapDAQ export unchanged") from exc
    raw.columns = [names[c] for c in raw.columns]
    values = raw.apply(pd.to_numeric, errors="coerce")
    bad = values.isna() & (raw != "")
    if bad.to_numpy().any():
        row, col = np.argwhere(bad.to_numpy())[0]
        raise InputDataError(f"{raw.columns[col]} value '{raw.iat[row, col]}' is not a number", path=path,
                             line=header_line + 1 + int(row), hint="fix or remove the line")
    time = values["Time"].to_numpy()
    if time.size < 2:
        raise InputDataError("fewer than two samples", path=path, hint="give a complete export")
    back = np.flatnonzero(np.diff(time) <= 0)
    if back.size:
        raise InputDataError(f"time goes backwards or repeats ({time[back[0]]} s then {time[back[0] + 1]} s)",
                             path=path, line=header_line + 2 + int(back[0]), hint="export the run unedited")
    out = pd.DataFrame({"time_s": time})
    if "WindSpeed" in values:
        out["wind_speed_rel_kph"] = wind_speed_kph(values["WindSpeed"].to_numpy())
    if "WindVane" in values:
        out["wind_yaw_deg"] = yaw_deg(values["WindVane"].to_numpy(), vane_offset_deg)
    if "FuelFlow" in values:
        out["fuel_flow_kgph"] = values["FuelFlow"].to_numpy()
    out["lap_distance_m"] = values["LapDist"].to_numpy()
    if track is not None:
        out["grade_pct"] = track.grade_pct(out["lap_distance_m"].to_numpy())
    absent = [f"{c} ({what})" for c, what in (("FuelFlow", "the fuel meter: bsfc cannot use the test, economy takes "
                                               "the ECU rate"), ("WindSpeed", "the anemometer"),
                                              ("WindVane", "the wind vane")) if c not in values]
    if absent:
        warnings.append("no " + ", no ".join(absent) + " column")
    return LapdaqRecord(table=out, meta=meta, start_utc=start_utc, path=path, warnings=tuple(warnings))


def travelled_m(lap_distance_m, lap_length_m: float) -> np.ndarray:
    """Distance travelled [m] from lap distance, unwrapping the lap's restart at the start line."""
    d = np.diff(np.asarray(lap_distance_m, float))
    d = np.where(d < -0.5 * lap_length_m, d + lap_length_m, d)
    return np.concatenate(([0.0], np.cumsum(d)))
