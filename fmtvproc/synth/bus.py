"""The emulated J1939 bus: traces become frames at the real broadcast rates (docs/contract.md §3, issue figures).

Signals are encoded here, independently of the decoder, from the layout of docs/contract.md §3 (start bit, length,
scale, offset; Intel byte order), quantized like an ECU would, clipped into the valid data range. Each message
gets its broadcast period with a little jitter, a few frames are dropped, other traffic and "not available"
copies from other source addresses are mixed in, and EC1 (reference torque) goes out by TP.BAM every 5 s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fmtvproc.canlog.frames import FrameArrays

# (canonical channel, start bit, length, scale, offset) per PGN, docs/contract.md §3
LAYOUT = {
    61444: [("torque_mode", 0, 4, 1.0, 0.0), ("demand_torque_pct", 8, 8, 1.0, -125.0),
            ("engine_torque_pct", 16, 8, 1.0, -125.0), ("engine_speed_rpm", 24, 16, 0.125, 0.0)],
    61443: [("accel_pedal_pct", 8, 8, 0.4, 0.0), ("engine_load_pct", 16, 8, 1.0, 0.0)],
    65247: [("friction_torque_pct", 0, 8, 1.0, -125.0)],
    65266: [("fuel_rate_lph", 0, 16, 0.05, 0.0)],
    61445: [("gear_selected", 0, 8, 1.0, -125.0), ("gear_ratio_actual", 8, 16, 0.001, 0.0),
            ("gear_current", 24, 8, 1.0, -125.0)],
    61442: [("tc_lockup", 2, 2, 1.0, 0.0), ("output_shaft_speed_rpm", 8, 16, 0.125, 0.0)],
    65265: [("vehicle_speed_kph", 8, 16, 1.0 / 256.0, 0.0)],
    65270: [("manifold_pressure_kpa", 8, 8, 2.0, 0.0)],
    65262: [("coolant_temp_c", 0, 8, 1.0, -40.0)],
}


@dataclass(frozen=True)
class Message:
    pgn: int
    period_s: float
    source: int
    priority: int


#: broadcast periods (issue: EEC1 10-20 ms, ETC1 10 ms, EEC2 50 ms, ETC2/CCVS/LFE 100 ms, EEC3 250 ms,
#: IC1 and ET1 0.5-1 s)
MESSAGES = [
    Message(61444, 0.020, 0x00, 3), Message(61443, 0.050, 0x00, 3), Message(65247, 0.250, 0x00, 6),
    Message(65266, 0.100, 0x00, 6), Message(61445, 0.100, 0x03, 6), Message(61442, 0.010, 0x03, 3),
    Message(65265, 0.100, 0x00, 6), Message(65270, 0.500, 0x00, 6), Message(65262, 1.000, 0x00, 6),
]
#: copies from other source addresses that carry "not available" (all 0xFF data)
NOT_AVAILABLE_COPIES = [Message(61443, 1.0, 0x21, 3), Message(65265, 1.0, 0x17, 6)]
#: other traffic the analysis does not use (engine hours, vehicle distance, electrical power, fuel economy)
OTHER_TRAFFIC = [Message(65253, 1.0, 0x00, 6), Message(65248, 1.0, 0x00, 6), Message(65271, 1.0, 0x00, 6)]
STATE_CHANNELS = {"torque_mode", "gear_selected", "gear_current", "tc_lockup"}
EC1_PGN = 65251
EC1_PERIOD_S = 5.0
DROP_FRACTION = 0.002
JITTER_S = 0.001
#: [s] the logger's timestamp resolution in the emulated campaign (keeps the shipped logs compressible)
TIME_RESOLUTION_S = 1e-4


def can_id(pgn: int, source: int, priority: int, destination: int = 0xFF) -> int:
    """29-bit J1939 identifier; for PDU1 PGNs (PF < 240) the PS byte is the destination address."""
    pf = (pgn >> 8) & 0xFF
    if pf < 240:
        pgn = (pgn & 0x3FF00) | destination
    return (priority << 26) | (pgn << 8) | source


def encode(values: dict[str, np.ndarray], layout, n: int) -> np.ndarray:
    """Pack signals into (n, 8) bytes: unused bits 1 (not available), values quantized and clipped to the
    largest valid raw value (0xFA.., or 1 below 'error' for 2-bit states); NaN -> not available."""
    word = np.full(n, np.uint64(0xFFFFFFFFFFFFFFFF), dtype=np.uint64)
    for name, start, length, scale, offset in layout:
        if name not in values:
            continue
        v = np.asarray(values[name], float)
        max_valid = {2: 1, 4: 13}.get(length, (0xFA << (length - 8)) | ((1 << (length - 8)) - 1)
                                      if length >= 8 else (1 << length) - 3)
        raw = np.clip(np.round((v - offset) / scale), 0, max_valid)
        raw = np.where(np.isfinite(v), raw, (1 << length) - 1).astype(np.uint64)
        mask = np.uint64(((1 << length) - 1) << start)
        word = (word & ~mask) | (raw << np.uint64(start))
    return word.view(np.uint8).reshape(n, 8).copy() if word.dtype.byteorder in ("<", "=") else \
        word.byteswap().view(np.uint8).reshape(n, 8)


def _times(t0: float, t1: float, period: float, rng) -> np.ndarray:
    phase = rng.uniform(0, period)
    t = np.arange(t0 + phase, t1, period)
    t = t + rng.uniform(-JITTER_S, JITTER_S, t.size)
    return np.round(t / TIME_RESOLUTION_S) * TIME_RESOLUTION_S


def _sample(trace_t, trace, t, name):
    if name in STATE_CHANNELS:  # states are held, never interpolated
        idx = np.clip(np.searchsorted(trace_t, t, side="right") - 1, 0, trace_t.size - 1)
        return trace[name][idx]
    return np.interp(t, trace_t, trace[name])


def _ec1_bam(times: np.ndarray, reference_torque_nm: float, source: int) -> list[tuple]:
    """TP.BAM transfers of EC1 (39 bytes, SPN 544 reference torque at bytes 20-21): TP.CM then TP.DT."""
    payload = np.full(39, 0xFF, np.uint8)
    raw = int(round(reference_torque_nm))
    payload[19], payload[20] = raw & 0xFF, raw >> 8
    payload[0:2] = [0xC0, 0x12]  # engine speed at idle point 1 (600 rpm), plausible filler
    packets = 6
    frames = []
    for t in times:
        cm = [32, 39, 0, packets, 0xFF, EC1_PGN & 0xFF, (EC1_PGN >> 8) & 0xFF, EC1_PGN >> 16]
        frames.append((t, can_id(60416, source, 7), cm))
        for k in range(packets):
            chunk = list(payload[7 * k:7 * k + 7]) + [0xFF] * (7 - len(payload[7 * k:7 * k + 7]))
            frames.append((t + 0.050 * (k + 1), can_id(60160, source, 7), [k + 1, *chunk]))
    return frames


def bus_frames(trace: dict[str, np.ndarray], time_s: np.ndarray, *, reference_torque_nm: float, rng,
               clock_offset_s: float = 0.0, epoch_start_s: float | None = None) -> FrameArrays:
    """All frames of one recording from a 10 Hz truth trace (``trace`` maps canonical channels to arrays).

    Frame times are the truth times plus the logger's clock offset; with ``epoch_start_s`` they are epoch
    seconds, otherwise relative to the recording's start."""
    t0, t1 = float(time_s[0]), float(time_s[-1])
    parts_t, parts_id, parts_data = [], [], []
    for msg in MESSAGES:
        t = _times(t0, t1, msg.period_s, rng)
        layout = LAYOUT[msg.pgn]
        vals = {name: _sample(time_s, trace, t, name) for name, *_ in layout if name in trace}
        data = encode(vals, layout, t.size)
        parts_t.append(t)
        parts_id.append(np.full(t.size, can_id(msg.pgn, msg.source, msg.priority), np.uint32))
        parts_data.append(data)
    for msg in NOT_AVAILABLE_COPIES:
        t = _times(t0, t1, msg.period_s, rng)
        parts_t.append(t)
        parts_id.append(np.full(t.size, can_id(msg.pgn, msg.source, msg.priority), np.uint32))
        parts_data.append(np.full((t.size, 8), 0xFF, np.uint8))
    for msg in OTHER_TRAFFIC:
        t = _times(t0, t1, msg.period_s, rng)
        parts_t.append(t)
        parts_id.append(np.full(t.size, can_id(msg.pgn, msg.source, msg.priority), np.uint32))
        parts_data.append(rng.integers(0, 0xFB, (t.size, 8), dtype=np.uint8))
    bam = _ec1_bam(np.arange(t0 + 1.0, t1 - 1.0, EC1_PERIOD_S), reference_torque_nm, 0x00)
    if bam:
        parts_t.append(np.array([b[0] for b in bam]))
        parts_id.append(np.array([b[1] for b in bam], np.uint32))
        parts_data.append(np.array([b[2] for b in bam], np.uint8))
    t = np.concatenate(parts_t)
    ids = np.concatenate(parts_id)
    data = np.concatenate(parts_data)
    # drop a few frames at random (never the TP transfers, whose loss the decoder reports separately)
    keep = rng.random(t.size) >= DROP_FRACTION
    keep |= ((ids >> 8) & 0xFF00) == 0xEC00
    keep |= ((ids >> 8) & 0xFF00) == 0xEB00
    order = np.argsort(t[keep], kind="stable")
    t, ids, data = t[keep][order], ids[keep][order], data[keep][order]
    t = t + np.round(clock_offset_s / TIME_RESOLUTION_S) * TIME_RESOLUTION_S
    t = np.maximum(np.round(t - t0 + (epoch_start_s or 0.0), 4), 0.0)
    n = t.size
    return FrameArrays(timestamp_s=t, can_id=ids, extended=np.ones(n, bool), dlc=np.full(n, 8, np.uint8),
                       data=data, epoch=epoch_start_s is not None)
