"""Streaming decode of a CAN log: frames are read and decoded chunk by chunk (``fmtvproc.canlog.read.iter_log``,
``fmtvproc.j1939.decode``), so memory follows the chunk and the time base, not the log (issue 5: a 2 GB log in
under 1 GB); ``fmtvproc.decode.stage.table_from_decoded`` resamples the chunks as they come."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from fmtvproc import j1939
from fmtvproc.canlog.read import ReadReport, iter_log

CHUNK_FRAMES = 250_000


@dataclass
class StreamCounts:
    """What the stream has seen once exhausted: the reader's report, the frame count, whether time is epoch."""

    report: ReadReport
    frames: int = 0
    #: of them 11-bit (standard) frames: J1939 is 29-bit, so the canonical decode reads none of them
    standard_frames: int = 0
    epoch: bool = False
    started: bool = field(default=False, repr=False)


def decoded_chunks(path, db, *, skip_bad: bool = False, chunk_frames: int = CHUNK_FRAMES,
                   counts: StreamCounts | None = None,
                   untimed_period_s: float | None = None) -> Iterator[j1939.DecodedSignals]:
    """Yield the J1939 decode of each chunk of frames of a log, in file order (``untimed_period_s``: the frame
    period that numbers candump console output recorded without timestamps)."""
    counts = counts if counts is not None else StreamCounts(ReadReport(path=str(path)))
    for chunk in iter_log(path, skip_bad=skip_bad, chunk_frames=chunk_frames, report=counts.report,
                          untimed_period_s=untimed_period_s):
        if len(chunk) == 0:
            continue
        if not counts.started:
            counts.epoch, counts.started = bool(chunk.epoch), True
        counts.frames += len(chunk)
        counts.standard_frames += int(len(chunk) - np.count_nonzero(chunk.extended))
        yield j1939.decode(chunk, db)
