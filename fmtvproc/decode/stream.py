"""Streaming decode of a CAN log: frames are read and decoded chunk by chunk (``fmtvproc.canlog.read.iter_log``,
``fmtvproc.j1939.decode``), so memory follows the chunk and the time base, not the log (issue 5: a 2 GB log in
under 1 GB); ``fmtvproc.decode.stage.table_from_decoded`` resamples the chunks as they come.

One bus is decoded (issue 21): the one named (``bus``), else the one bus that carries the database's messages.
Two buses that both carry them are an error unless one is named: a powertrain and a trailer bus may both carry
EEC1, and which is the truck's is not for the decoder to guess."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field, replace

import numpy as np

from fmtvproc import j1939
from fmtvproc.canlog.frames import FrameArrays
from fmtvproc.canlog.read import ReadReport, iter_log
from fmtvproc.decode import channel_map as CM
from fmtvproc.errors import InputDataError

CHUNK_FRAMES = 250_000
BUS_HINT = "name the bus to decode: decode --bus LABEL, or bus = \"LABEL\" in the test's [[test]] table"


@dataclass
class StreamCounts:
    """What the stream has seen once exhausted: the reader's report, the frame count, whether time is epoch."""

    report: ReadReport
    frames: int = 0
    #: of them 11-bit (standard) frames: J1939 is 29-bit, so the canonical decode reads none of them
    standard_frames: int = 0
    epoch: bool = False
    #: the bus decoded (its label in the log), None until chosen
    bus: str | None = None
    #: frames of the database's messages on buses other than the decoded one, by bus
    other_bus_frames: dict = field(default_factory=dict)
    started: bool = field(default=False, repr=False)


def _database_frames(frames: FrameArrays, pgns: np.ndarray) -> dict[str, int]:
    """Per bus, the 29-bit frames whose PGN is one of the database's."""
    ext = frames.extended.astype(bool)
    hit = np.zeros(len(frames), bool)
    hit[ext] = np.isin(j1939.pgn_of(frames.can_id[ext])[0], pgns)
    counts = np.bincount(frames.channel[hit], minlength=len(frames.buses))
    return {b: int(c) for b, c in zip(frames.buses, counts, strict=True) if c}


def _bus_name(label: str) -> str:
    return f"bus {label}" if label else "the unnamed bus"


class BusChoice:
    """Which bus of a log the decode reads, chunk by chunk (see the module docstring)."""

    def __init__(self, path, db: j1939.J1939Database, bus: str | None, counts: StreamCounts):
        self.path, self.bus, self.counts = path, bus, counts
        self.pgns = np.array(sorted(db.messages), np.int64)
        self.seen: set[str] = set()

    def take(self, chunk: FrameArrays) -> FrameArrays:
        self.seen.update(chunk.bus_counts())
        if self.bus is None and len(chunk.buses) == 1:
            self.bus = chunk.buses[0]
        if len(chunk.buses) == 1 and self.bus == chunk.buses[0]:
            self.counts.bus = self.bus
            return chunk
        carrying = _database_frames(chunk, self.pgns)
        if self.bus is None:
            if len(carrying) > 1:
                listed = ", ".join(f"{_bus_name(b)} ({n:,} frames)" for b, n in carrying.items())
                raise InputDataError(f"{len(carrying)} buses carry the database's messages: {listed}",
                                     path=self.path, hint=BUS_HINT)
            if not carrying:
                return chunk.select(np.zeros(len(chunk), bool))
            self.bus = next(iter(carrying))
        self.counts.bus = self.bus
        for b, n in carrying.items():
            if b != self.bus:
                self.counts.other_bus_frames[b] = self.counts.other_bus_frames.get(b, 0) + n
        return chunk.on_bus(self.bus)

    def check(self) -> None:
        """After the last chunk: a named bus must have been in the log."""
        if self.bus is not None and self.bus not in self.seen and self.seen:
            have = ", ".join(repr(b) for b in sorted(self.seen))
            raise InputDataError(f"no frames on bus {self.bus!r}; the log's buses are {have}", path=self.path,
                                 hint="name one of the log's buses (decode --bus LABEL)")


def decoded_chunks(path, db, *, skip_bad: bool = False, chunk_frames: int = CHUNK_FRAMES,
                   counts: StreamCounts | None = None, untimed_period_s: float | None = None,
                   bus: str | None = None, channels: CM.ChannelPlan | None = None
                   ) -> Iterator[j1939.DecodedSignals]:
    """Yield the J1939 decode of each chunk of frames of a log, in file order (``untimed_period_s``: the frame
    period that numbers candump console output recorded without timestamps; ``bus``: the label of the bus to
    decode, None for the one that carries the database's messages; ``channels``: the channel map's plan for this
    database, ``fmtvproc.decode.channel_map.plan``, None for the database's own §3 columns)."""
    counts = counts if counts is not None else StreamCounts(ReadReport(path=str(path)))
    db = j1939.as_database(db)
    choice = BusChoice(path, db, bus, counts)
    for chunk in iter_log(path, skip_bad=skip_bad, chunk_frames=chunk_frames, report=counts.report,
                          untimed_period_s=untimed_period_s):
        if len(chunk) == 0:
            continue
        if not counts.started:
            counts.epoch, counts.started = bool(chunk.epoch), True
        chunk = choice.take(chunk)
        if len(chunk) == 0:
            continue
        counts.frames += len(chunk)
        counts.standard_frames += int(len(chunk) - np.count_nonzero(chunk.extended))
        if channels is None:
            yield j1939.decode(chunk, db)
            continue
        decoded = CM.apply(j1939.decode(chunk, db, source_address=channels.source_addresses or None), channels)
        yield replace(decoded, notes=decoded.notes + channels.notes) if channels.notes else decoded
    choice.check()
