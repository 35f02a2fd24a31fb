"""Weather station files (docs/contract.md §2, 0.1 Hz): read, and average over a test (study §4.5)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from fmtvproc.errors import InputDataError

COLUMNS = {"Timestamp [UTC]": "utc", "AirTemp [degC]": "ambient_temp_c", "BaroPress [kPa]": "baro_kpa",
           "RelHum [%]": "rel_humidity_pct", "WindSpeed [m/s]": "station_wind_speed_mps",
           "WindDir [deg]": "station_wind_dir_deg"}


def read_weather(path: str | Path) -> pd.DataFrame:
    """Station samples with ``epoch_s`` (UTC seconds) and canonical channel names."""
    path = Path(path)
    try:
        raw = pd.read_csv(path, comment="#", dtype=str)
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise InputDataError(f"not a readable weather CSV ({exc})", path=path,
                             hint="give the station export unchanged") from exc
    missing = [c for c in ("Timestamp [UTC]", "AirTemp [degC]", "BaroPress [kPa]") if c not in raw.columns]
    if missing:
        raise InputDataError(f"missing column(s) {', '.join(missing)}", path=path, line=1,
                             hint="the station file has Timestamp [UTC], AirTemp [degC], BaroPress [kPa], ...")
    if raw.empty:
        raise InputDataError("no station sample after the header", path=path, line=2,
                             hint="give the station export of the test's day")
    out = pd.DataFrame()
    stamps = pd.to_datetime(raw["Timestamp [UTC]"], utc=True, errors="coerce", format="ISO8601")
    if stamps.isna().any():
        row = int(np.flatnonzero(stamps.isna().to_numpy())[0])
        raise InputDataError(f"timestamp '{raw['Timestamp [UTC]'].iat[row]}' is not an ISO UTC time", path=path,
                             line=row + 2, hint="fix or remove the line")
    out["epoch_s"] = (stamps - pd.Timestamp("1970-01-01", tz="UTC")).dt.total_seconds().to_numpy()
    for col, name in COLUMNS.items():
        if col == "Timestamp [UTC]" or col not in raw.columns:
            continue
        values = pd.to_numeric(raw[col], errors="coerce")
        if values.isna().any():
            row = int(np.flatnonzero(values.isna().to_numpy())[0])
            raise InputDataError(f"{col} value '{raw[col].iat[row]}' is not a number", path=path, line=row + 2,
                                 hint="fix or remove the line")
        out[name] = values.to_numpy()
    if (np.diff(out["epoch_s"].to_numpy()) <= 0).any():
        row = int(np.flatnonzero(np.diff(out["epoch_s"].to_numpy()) <= 0)[0])
        raise InputDataError("timestamps go backwards or repeat", path=path, line=row + 3,
                             hint="give the station export in time order")
    return out


def test_window(weather: pd.DataFrame, start_epoch_s: float, end_epoch_s: float, *, path: Path) -> pd.DataFrame:
    """The station samples covering a test (one sample either side kept for interpolation)."""
    t = weather["epoch_s"].to_numpy()
    if t[0] > end_epoch_s or t[-1] < start_epoch_s:
        raise InputDataError("the weather file does not cover the test's time "
                             f"({pd.Timestamp(start_epoch_s, unit='s', tz='UTC')})", path=path,
                             hint="give the station file of the test's day")
    lo = max(int(np.searchsorted(t, start_epoch_s)) - 1, 0)
    hi = min(int(np.searchsorted(t, end_epoch_s)) + 1, t.size)
    return weather.iloc[lo:hi]
