"""Streaming decode of a CAN log: chunks of frames are decoded as they are read, and only the decoded samples are
kept, compactly (time as 100 µs ticks in uint32 from the first frame, value as float32 — within 1e-7 relative,
far below any §3 SPN's resolution), so that memory follows the decoded samples, not the frames (issue 5:
a 2 GB log in under 1 GB). The source choice is made over the whole log from the summed valid counts.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field

import numpy as np

from fmtvproc import j1939
from fmtvproc.canlog.read import ReadReport, iter_log

TICK_S = 1e-4  # the finest timestamp resolution of the shipped formats after rounding; 119 h fit in uint32
CHUNK_FRAMES = 500_000


@dataclass
class _Accumulator:
    first: j1939.SignalSeries
    ticks: dict = field(default_factory=dict)  # source address -> list of uint32 arrays
    values: dict = field(default_factory=dict)  # source address -> list of float32 arrays
    valid_by_source: dict = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class StreamedSignals(Mapping):
    """A DecodedSignals-like mapping whose series are rebuilt in float64 one at a time, on access. Statuses are
    reduced to valid / not available (the kind of a non-data value is in the notes of the chunk decodes)."""

    acc: dict
    t0_s: float
    epoch: bool
    notes: tuple = ()

    def __getitem__(self, key: str) -> j1939.SignalSeries:
        a = self.acc[key]
        chosen = max(a.valid_by_source, key=lambda s: (a.valid_by_source[s], -s))
        if chosen not in a.ticks:  # the overall choice was never a chunk's choice: take what was kept
            chosen = max(a.ticks, key=lambda s: sum(x.size for x in a.ticks[s]))
        ticks = np.concatenate(a.ticks[chosen])
        values = np.concatenate(a.values[chosen]).astype(np.float64)
        n = ticks.size
        f = a.first
        return j1939.SignalSeries(
            key=f.key, message=f.message, signal=f.signal, pgn=f.pgn, spn=f.spn, column=f.column, unit=f.unit,
            is_state=f.is_state, source_address=int(chosen), valid_by_source=dict(a.valid_by_source),
            chosen_by="most valid", time_s=self.t0_s + ticks.astype(np.float64) * TICK_S, values=values,
            status=np.where(np.isfinite(values), j1939.Status.VALID, j1939.Status.NOT_AVAILABLE).astype(np.uint8),
            source_addresses=np.full(n, chosen, np.uint8))

    def __iter__(self) -> Iterator[str]:
        return iter(self.acc)

    def __len__(self) -> int:
        return len(self.acc)


def decode_stream(path, db, *, skip_bad: bool = False, chunk_frames: int = CHUNK_FRAMES):
    """Read and decode a log chunk by chunk; returns (signals, report, frame count, epoch flag)."""
    report = ReadReport(path=str(path))
    acc: dict[str, _Accumulator] = {}
    notes: list[str] = []
    t0 = None
    epoch = False
    n_frames = 0
    for chunk in iter_log(path, skip_bad=skip_bad, chunk_frames=chunk_frames, report=report):
        if len(chunk) == 0:
            continue
        n_frames += len(chunk)
        if t0 is None:
            t0 = float(np.floor(chunk.timestamp_s.min() / TICK_S) * TICK_S) - 1.0
            epoch = chunk.epoch
        decoded = j1939.decode(chunk, db)
        notes.extend(n for n in decoded.notes if n not in notes)
        for key, s in decoded.items():
            a = acc.setdefault(key, _Accumulator(first=s))
            for sa, n in s.valid_by_source.items():
                a.valid_by_source[sa] = a.valid_by_source.get(sa, 0) + n
            ticks = np.round((s.time_s - t0) / TICK_S)
            a.ticks.setdefault(s.source_address, []).append(np.clip(ticks, 0, 2**32 - 1).astype(np.uint32))
            a.values.setdefault(s.source_address, []).append(s.values.astype(np.float32))
    if t0 is None:
        t0 = 0.0
    return StreamedSignals(acc=acc, t0_s=t0, epoch=epoch, notes=tuple(notes[:200])), report, n_frames, epoch
