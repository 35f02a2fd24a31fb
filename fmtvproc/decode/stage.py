"""Decode one test: CAN log, LapDAQ and weather into a decoded table on a common time base (DESIGN.md §2-§4).

Pure computation on what the readers return; the CLI (``fmtvproc decode``) does the reading and writing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import UTC, datetime

import numpy as np
import pandas as pd

from fmtvproc.config.engine import EngineConfig
from fmtvproc.decode.align import estimate_offset_s, resample, time_base
from fmtvproc.decode.lapdaq import LapdaqRecord, travelled_m
from fmtvproc.errors import InputDataError, NoResultError
from fmtvproc.j1939 import DecodedSignals

#: a disagreement between the stated start and the estimated clock offset above this is reported (DESIGN.md §2)
OFFSET_REPORT_S = 1.0
#: a channel reads missing where its source is silent this long (or 5 broadcast periods, if longer)
MIN_GAP_S = 1.0
REQUIRED = ("vehicle_speed_kph",)
REQUIRED_PGN = {"vehicle_speed_kph": "65265 CCVS"}
#: decoded but not written: SPN 899 torque mode is optional in DESIGN.md §3, and the artifact checker of
#: shared/tools refuses its name (it looks physical without a unit suffix); its states go to the metadata
NOT_IN_TABLE = frozenset({"torque_mode"})


@dataclass
class DecodedTest:
    table: pd.DataFrame
    meta: dict
    warnings: list = field(default_factory=list)


def _max_gap(t: np.ndarray) -> float:
    if t.size < 3:
        return MIN_GAP_S
    return max(MIN_GAP_S, 5.0 * float(np.median(np.diff(t))))


def decode_signals_to_table(signals: DecodedSignals, *, frames_epoch: bool, start_epoch_s: float | None,
                            lapdaq: LapdaqRecord | None, engine: EngineConfig, lap_length_m: float,
                            period_s: float = 0.1, can_path=None, search_s: float = 5.0) -> DecodedTest:
    """The decoded table of one test from its decoded CAN signals and LapDAQ record."""
    warnings: list[str] = []
    missing = [c for c in REQUIRED if c not in signals]
    if missing:
        raise InputDataError(f"no frame carries {missing[0]} (PGN {REQUIRED_PGN[missing[0]]})", path=can_path,
                             hint="check the log is of this vehicle's J1939 bus, or give the DBC with --dbc")
    # CAN time relative to the test start: epoch logs against start_utc, relative logs start at it
    shift = start_epoch_s if (frames_epoch and start_epoch_s is not None) else 0.0
    speed = signals["vehicle_speed_kph"]
    offset, rms = 0.0, float("nan")
    if lapdaq is not None:
        lt = lapdaq.table
        lap_speed = np.gradient(travelled_m(lt["lap_distance_m"].to_numpy(), lap_length_m), lt["time_s"]) * 3.6
        offset, rms = estimate_offset_s(speed.time_s - shift, speed.values, lt["time_s"].to_numpy(), lap_speed,
                                        search_s=search_s)
        if abs(offset) > OFFSET_REPORT_S:
            warnings.append(f"CAN clock disagrees with the stated start by {offset:+.2f} s (estimated from wheel "
                            f"speed against d(LapDist)/dt, rms {rms:.2f} km/h)")
        end_s = float(lt["time_s"].iloc[-1])
    else:
        end_s = float(speed.time_s.max() - shift)
    grid = time_base(end_s, period_s)
    table = pd.DataFrame({"time_s": grid})
    sources = {}
    for key, s in signals.items():
        column = s.column or key
        if column in table.columns or s.time_s.size == 0:
            continue
        if column in NOT_IN_TABLE:
            valid = s.values[np.isfinite(s.values)]
            modes, counts = np.unique(valid, return_counts=True)
            sources[column] = {"pgn": s.pgn, "spn": s.spn, "source_address": s.source_address,
                               "states": {str(int(m)): int(c) for m, c in zip(modes, counts, strict=True)}}
            continue
        t = s.time_s - shift - offset
        table[column] = resample(grid, t, s.values, state=s.is_state, max_gap_s=_max_gap(s.time_s))
        sources[column] = {"pgn": s.pgn, "spn": s.spn, "source_address": s.source_address,
                           "signal": f"{s.message}.{s.signal}", "chosen_by": s.chosen_by}
    # brake torque (DESIGN.md §3): (SPN 513 - SPN 514) / 100 x reference torque
    reference, ref_source = _reference_torque(table, engine)
    table.pop("reference_torque_nm") if "reference_torque_nm" in table else None
    if "engine_torque_pct" in table:
        if "friction_torque_pct" in table:
            friction = table["friction_torque_pct"].to_numpy()
            friction_source = "EEC3 SPN 514"
        else:
            friction = 100.0 * engine.friction_torque_at(table.get("engine_speed_rpm", np.nan)) / reference
            friction_source = f"engine config friction curve of {engine.name} (assumed)"
        table["engine_torque_nm"] = (table["engine_torque_pct"].to_numpy() - friction) / 100.0 * reference
        sources["engine_torque_nm"] = {"formula": "(SPN 513 - SPN 514) / 100 x reference torque",
                                       "reference_torque_nm": reference, "reference_from": ref_source,
                                       "friction_from": friction_source}
    if lapdaq is not None:
        lt = lapdaq.table
        for col in lt.columns:
            if col == "time_s":
                continue
            values = lt[col].to_numpy()
            if col == "lap_distance_m":  # interpolate the unwrapped distance, wrap again
                length = lap_length_m
                unwrapped = lt["lap_distance_m"].iloc[0] + travelled_m(values, length)
                table[col] = np.mod(np.interp(grid, lt["time_s"], unwrapped), length)
            elif col == "wind_yaw_deg":  # interpolate on the circle
                rad = np.radians(values)
                table[col] = np.degrees(np.arctan2(np.interp(grid, lt["time_s"], np.sin(rad)),
                                                   np.interp(grid, lt["time_s"], np.cos(rad))))
            else:
                table[col] = np.interp(grid, lt["time_s"], values, left=np.nan, right=np.nan)
            sources[col] = {"lapdaq": lapdaq.path.name}
    valid_speed = np.isfinite(table["vehicle_speed_kph"].to_numpy())
    if not valid_speed.any():
        raise NoResultError("vehicle_speed_kph has no valid sample in the test's time window", path=can_path,
                            hint="check the CAN log belongs to this LapDAQ record (start times)")
    meta = {"start_utc": _iso(start_epoch_s), "period_s": period_s, "clock_offset_s": round(offset, 4),
            "clock_offset_rms_kph": None if np.isnan(rms) else round(rms, 4), "sources": sources,
            "notes": list(signals.notes)[:50]}
    return DecodedTest(table=table, meta=meta, warnings=warnings)


def _reference_torque(table: pd.DataFrame, engine: EngineConfig) -> tuple[float, str]:
    if "reference_torque_nm" in table:
        values = table["reference_torque_nm"].to_numpy()
        values = values[np.isfinite(values)]
        if values.size:
            return float(np.median(values)), "EC1 SPN 544 (TP.BAM)"
    return engine.reference_torque_nm, f"engine config {engine.name} (assumed: the log carries no EC1)"


def _iso(epoch_s: float | None) -> str | None:
    if epoch_s is None:
        return None
    return datetime.fromtimestamp(epoch_s, tz=UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def add_weather(table: pd.DataFrame, weather: pd.DataFrame, start_epoch_s: float) -> dict:
    """Interpolate the station's air temperature, pressure and humidity onto the test; return their means."""
    t = start_epoch_s + table["time_s"].to_numpy()
    means = {}
    for col in ("ambient_temp_c", "baro_kpa", "rel_humidity_pct"):
        if col in weather:
            table[col] = np.interp(t, weather["epoch_s"], weather[col])
            means[col] = float(np.mean(table[col]))
    return means


