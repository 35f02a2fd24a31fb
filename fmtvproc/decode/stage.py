"""Decode one test: CAN log, LapDAQ and weather into a decoded table on a common time base (docs/contract.md §2-§4).

Pure computation on what the readers return; the CLI (``fmtvproc decode``) does the reading and writing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import UTC, datetime

import numpy as np
import pandas as pd

from fmtvproc import j1939
from fmtvproc.config.engine import EngineConfig
from fmtvproc.constants import KPH_PER_MPS
from fmtvproc.decode.align import estimate_offset_s, resample, time_base
from fmtvproc.decode.lapdaq import LapdaqRecord, travelled_m
from fmtvproc.errors import InputDataError, NoResultError
from fmtvproc.j1939 import DecodedSignals

#: a disagreement between the stated start and the estimated clock offset above this is reported (docs/contract.md §2)
OFFSET_REPORT_S = 1.0
#: [km/h] rms mismatch of wheel speed against d(LapDist)/dt above which the pairing of the files is in doubt
POOR_MATCH_KPH = 3.0
#: a channel reads missing where its source is silent this long (or 5 broadcast periods, if longer)
MIN_GAP_S = 1.0
REQUIRED = ("vehicle_speed_kph",)
#: channels the later stages read, and who reads them: a test decoded without one is warned about at decode,
#: not found out stage by stage
STAGE_CHANNELS = {
    "engine_speed_rpm": "bsfc, gap",
    "engine_torque_pct": "bsfc, gap",
    "gear_selected": "shifts",
    "gear_current": "shifts, gap",
    "fuel_rate_lph": "economy (ECU fuel), gap",
}
#: docs/contract.md §3's PGN of a channel, for messages where no channel map is given
_CONTRACT_PGN = {c.column: f"{c.pgn} {c.message}" for c in j1939.CANONICAL_SIGNALS}
#: decoded but not written: SPN 899 torque mode is optional in docs/contract.md §3, and the artifact checker of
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


class _GridResampler:
    """One channel resampled onto the grid k·period as its samples arrive in time-ordered batches: each batch
    fills the grid points up to its last sample, the last sample carries over to bridge to the next batch."""

    def __init__(self, period_s: float, state: bool):
        self.period_s, self.state = period_s, state
        self.cursor = 0
        self.last_t = self.last_v = None
        self.max_gap_s = None
        self.parts: list[np.ndarray] = []

    def feed(self, t: np.ndarray, v: np.ndarray) -> None:
        if t.size == 0:
            return
        if self.max_gap_s is None:
            self.max_gap_s = _max_gap(t)
        if self.last_t is not None:
            t, v = np.concatenate(([self.last_t], t)), np.concatenate(([self.last_v], v))
        hi = int(np.floor(t.max() / self.period_s + 1e-9)) + 1
        if hi > self.cursor:
            grid = np.arange(self.cursor, hi) * self.period_s
            self.parts.append(resample(grid, t, v, state=self.state, max_gap_s=self.max_gap_s))
            self.cursor = hi
        last = int(np.argmax(t))
        self.last_t, self.last_v = float(t[last]), float(v[last])

    def finish(self, n: int) -> np.ndarray:
        if n > self.cursor:
            grid = np.arange(self.cursor, n) * self.period_s
            if self.last_t is None:
                self.parts.append(np.full(grid.size, np.nan))
            else:
                self.parts.append(resample(grid, np.array([self.last_t]), np.array([self.last_v]), state=self.state,
                                           max_gap_s=self.max_gap_s))
            self.cursor = n
        out = np.concatenate(self.parts) if self.parts else np.zeros(0)
        self.parts = []  # the pieces are in ``out`` now: free them before the next channel is finished
        return out[:n]


def decode_signals_to_table(signals: DecodedSignals, **kwargs) -> DecodedTest:
    """The decoded table of one test from its decoded CAN signals (all at once) and LapDAQ record."""
    return table_from_decoded([signals], **kwargs)


def _clock_offset(speed: list, shift: float, lapdaq: LapdaqRecord, lap_length_m: float, search_s: float,
                  warnings: list[str]) -> tuple[float, float]:
    """The CAN clock's offset from the LapDAQ record's [s] and the speeds' rms difference after it [km/h], from
    the wheel speed's series ``speed`` (its time less ``shift``) against d(LapDist)/dt; what looks wrong is
    added to ``warnings``."""
    lt = lapdaq.table
    t_sp = np.concatenate([s.time_s for s in speed])
    v_sp = np.concatenate([s.values for s in speed])
    lap_speed = np.gradient(travelled_m(lt["lap_distance_m"].to_numpy(), lap_length_m), lt["time_s"]) * KPH_PER_MPS
    offset, rms = estimate_offset_s(t_sp - shift, v_sp, lt["time_s"].to_numpy(), lap_speed, search_s=search_s)
    if abs(offset) > OFFSET_REPORT_S:
        warnings.append(f"CAN clock disagrees with the stated start by {offset:+.2f} s (estimated from wheel "
                        f"speed against d(LapDist)/dt, rms {rms:.2f} km/h)")
    if abs(offset) >= search_s - 0.05:
        warnings.append(f"the clock offset {offset:+.2f} s is at the limit of the ±{search_s:g} s search: "
                        "the CAN log may not belong to this LapDAQ record, or starts further off; the "
                        "alignment is unreliable (check start_utc and the log's timestamps)")
    if np.isfinite(rms) and rms > POOR_MATCH_KPH:
        warnings.append(f"wheel speed and d(LapDist)/dt differ by {rms:.1f} km/h rms after alignment: check "
                        "that the CAN log and the LapDAQ record are of the same test")
    return offset, rms


def _on_time_base(grid: np.ndarray, resamplers: dict, meta_of: dict, states: dict) -> tuple[pd.DataFrame, dict]:
    """The resampled channels on the time base ``grid`` (the first signal of a column wins) and each channel's
    source; the state-only columns by their counts."""
    table = pd.DataFrame({"time_s": grid})
    sources = {}
    for key, r in resamplers.items():
        s = meta_of[key]
        column = s.column or key
        if column in table.columns:
            continue
        table[column] = r.finish(grid.size)
        sources[column] = {"pgn": s.pgn, "spn": s.spn, "source_address": s.source_address,
                           "signal": f"{s.message}.{s.signal}", "chosen_by": s.chosen_by}
    for column in NOT_IN_TABLE:
        if states:
            s = next(m for k, m in meta_of.items() if (m.column or k) == column)
            sources[column] = {"pgn": s.pgn, "spn": s.spn, "source_address": s.source_address,
                               "states": {str(k): v for k, v in sorted(states.items())}}
    return table, sources


def table_from_decoded(chunks, *, frames_epoch: bool | None = None, start_epoch_s: float | None,
                       lapdaq: LapdaqRecord | None, engine: EngineConfig, lap_length_m: float,
                       period_s: float = 0.1, can_path=None, describe=None,
                       search_s: float = 5.0, offset_window_s: float = 600.0) -> DecodedTest:
    """The decoded table of one test from decoded CAN signals that arrive in time-ordered chunks (one
    ``DecodedSignals`` per chunk of frames), and its LapDAQ record.

    Memory follows the time base, not the log: the chunks are kept only until the clock offset is known (from the
    first ``offset_window_s`` of wheel speed against the LapDAQ), then each chunk is resampled as it comes.
    ``frames_epoch`` None takes the chunks' own flag (epoch or relative timestamps). A
    signal's source is the one its first chunk chose; a later chunk that chose another source for it is left out
    and noted. ``describe``: column -> where the channel map takes it from, for the messages of a missing channel
    (None: its docs/contract.md §3 PGN)."""
    where = describe if describe is not None else (lambda column: f"PGN {_CONTRACT_PGN.get(column, '?')}")
    warnings: list[str] = []
    notes: list[str] = []
    meta_of: dict = {}  # key -> first SignalSeries (names, PGN, SPN, source)
    states: dict = {}  # NOT_IN_TABLE columns: value -> count
    buffered: list = []
    resamplers: dict = {}
    shift = offset = None
    start_effective = start_epoch_s
    rms = float("nan")
    t_max = -np.inf

    def set_offset():
        nonlocal shift, offset, rms
        if shift is None:
            shift = 0.0
        offset = 0.0
        if lapdaq is not None and "vehicle_speed_kph" in meta_of:
            speed = [s for c in buffered for k, s in c if k == "vehicle_speed_kph"]
            offset, rms = _clock_offset(speed, shift, lapdaq, lap_length_m, search_s, warnings)
        for chunk in buffered:
            feed(chunk)
        buffered.clear()

    def feed(chunk):
        for key, s in chunk:
            column = meta_of[key].column or key
            if column in NOT_IN_TABLE:  # counted, not resampled (np.unique: a loop per sample took 0.4 s of 3 M frames)
                values, counts = np.unique(s.values[np.isfinite(s.values)].astype(np.int64), return_counts=True)
                for value, count in zip(values.tolist(), counts.tolist(), strict=True):
                    states[value] = states.get(value, 0) + count
                continue
            if key not in resamplers:
                resamplers[key] = _GridResampler(period_s, meta_of[key].is_state)
            resamplers[key].feed(s.time_s - shift - offset, s.values)

    for decoded in chunks:
        chunk = []
        notes.extend(n for n in decoded.notes if n not in notes)
        for key, s in decoded.items():
            if s.time_s.size == 0:
                continue
            first = meta_of.setdefault(key, s)
            if s.source_address != first.source_address:
                notes.append(f"{key}: a chunk chose source 0x{s.source_address:02X}, the log's first chose "
                             f"0x{first.source_address:02X}; that chunk's samples of it are left out")
                continue
            chunk.append((key, s))
            t_max = max(t_max, float(s.time_s.max()))
        if frames_epoch is None:
            frames_epoch = bool(decoded.epoch)
        if shift is None and chunk:  # CAN time relative to the test start (docs/contract.md §2)
            first_s = min(float(s.time_s.min()) for _, s in chunk)
            if lapdaq is not None:  # the LapDAQ record defines the test: epoch logs against its start_utc,
                shift = start_epoch_s if frames_epoch and start_epoch_s is not None else 0.0  # relative ones at it
                start_effective = start_epoch_s
            else:  # no LapDAQ: the test starts with the log's first frame
                shift = first_s
                start_effective = first_s if frames_epoch else (
                    None if start_epoch_s is None else start_epoch_s + first_s)
        if offset is None:
            buffered.append(chunk)
            speed = [s for c in buffered for k, s in c if k == "vehicle_speed_kph"]
            if lapdaq is None or (speed and max(x.time_s.max() for x in speed) - min(x.time_s.min() for x in speed)
                                  >= offset_window_s):
                set_offset()
        else:
            feed(chunk)
    if "vehicle_speed_kph" not in meta_of:
        raise InputDataError(f"no frame carries vehicle_speed_kph ({where('vehicle_speed_kph')})", path=can_path,
                             hint="check the log is of this vehicle's J1939 bus, give its DBC (--dbc), or a channel "
                                  "map that says where its speed is (--channels, configs/channels)")
    if offset is None:
        set_offset()
    end_s = float(lapdaq.table["time_s"].iloc[-1]) if lapdaq is not None else t_max - shift - offset
    table, sources = _on_time_base(time_base(end_s, period_s), resamplers, meta_of, states)
    finish_table(table, sources, engine=engine, lapdaq=lapdaq, lap_length_m=lap_length_m)
    for column, readers in STAGE_CHANNELS.items():
        if column not in table or not np.isfinite(table[column].to_numpy(float)).any():
            warnings.append(f"no {column} in the log ({where(column)}): {readers} cannot use this test")
    if not np.isfinite(table["vehicle_speed_kph"].to_numpy()).any():
        raise NoResultError("vehicle_speed_kph has no valid sample in the test's time window", path=can_path,
                            hint="check the CAN log belongs to this LapDAQ record (start times)")
    meta = {"start_utc": _iso(start_effective), "start_epoch_s": start_effective, "period_s": period_s,
            "clock_offset_s": round(offset, 4), "clock_offset_rms_kph": None if np.isnan(rms) else round(rms, 4),
            "sources": sources, "notes": notes[:50]}
    return DecodedTest(table=table, meta=meta, warnings=warnings)


def finish_table(table: pd.DataFrame, sources: dict, *, engine: EngineConfig, lapdaq: LapdaqRecord | None,
                 lap_length_m: float) -> None:
    """Add the derived and LapDAQ channels to a table of resampled CAN channels (in place): brake torque per
    docs/contract.md §3, and the LapDAQ's wind, fuel flow, lap distance and grade on the same time base."""
    grid = table["time_s"].to_numpy()
    # brake torque (docs/contract.md §3): (SPN 513 - SPN 514) / 100 x reference torque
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
    """Interpolate the station's air temperature, pressure, humidity and wind onto the test; return their means.

    The station wind (speed [m/s], direction it comes from [deg]) is the reference of the anemometer calibration
    (SAE J2263); its direction is interpolated on the circle and its mean is the vector mean."""
    t = start_epoch_s + table["time_s"].to_numpy()
    means = {}
    for col in ("ambient_temp_c", "baro_kpa", "rel_humidity_pct", "station_wind_speed_mps"):
        if col in weather:
            table[col] = np.interp(t, weather["epoch_s"], weather[col])
            means[col] = float(np.mean(table[col]))
    if "station_wind_speed_mps" in weather and "station_wind_dir_deg" in weather:
        rad = np.radians(weather["station_wind_dir_deg"].to_numpy())
        east = np.interp(t, weather["epoch_s"], np.sin(rad))
        north = np.interp(t, weather["epoch_s"], np.cos(rad))
        table["station_wind_dir_deg"] = np.mod(np.degrees(np.arctan2(east, north)), 360.0)
        speed = table["station_wind_speed_mps"].to_numpy() / np.hypot(east, north)  # per unit direction vector
        mean_e, mean_n = np.mean(speed * east), np.mean(speed * north)
        means["station_wind_vector_mps"] = float(np.hypot(mean_e, mean_n))
        means["station_wind_dir_deg"] = float(np.mod(np.degrees(np.arctan2(mean_e, mean_n)), 360.0))
    return means


