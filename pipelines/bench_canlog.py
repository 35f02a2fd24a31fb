"""Benchmark of the CAN log readers: fmtvproc.canlog against python-can's readers, per format.

``bench_canlog()`` writes a log of ``n_frames`` J1939-like frames per format with fmtvproc's writers into a
temporary folder, then times (median of ``repeats`` runs) ``read_log`` against python-can's reader iterated into a
list of messages, and prints frames/s and the ratio. python-can cannot read candump console output, so that
format has no ratio. Never a pass/fail criterion (see pipelines/bench.py).
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fmtvproc.canlog.frames import FrameArrays  # noqa: E402
from fmtvproc.canlog.read import read_log, write_log  # noqa: E402

#: (label, file name, python-can reader name or None)
FORMATS = (
    ("candump -L", "bench.log", "LogReader"),
    ("candump -L gzip", "bench.log.gz", "LogReader"),
    ("candump console -ta", "bench.txt", None),
    ("Vector ASC", "bench.asc", "LogReader"),
    ("Vector BLF", "bench.blf", "LogReader"),
    ("PCAN TRC", "bench.trc", "LogReader"),
    ("ASAM MF4", "bench.mf4", "MF4Reader"),
)


def j1939_like_frames(n: int, seed: int = 0) -> FrameArrays:
    """n frames like a J1939 truck bus: 40 29-bit ids and a few 11-bit ones, mostly 8 bytes, ~2,000 frames/s,
    epoch timestamps on the microsecond grid."""
    rng = np.random.default_rng(seed)
    ext_ids = (np.array([3, 6, 6, 6] * 10)[:40] << 26) | (rng.integers(0xF000, 0xFFFF, 40) << 8) | rng.integers(
        0, 256, 40)
    ids = np.concatenate([ext_ids, rng.integers(0, 0x7FF, 4)])
    pick = rng.integers(0, ids.size, n)
    ext = pick < ext_ids.size
    dlc = np.where(rng.random(n) < 0.95, 8, rng.integers(0, 9, n)).astype(np.uint8)
    data = rng.integers(0, 256, (n, 8)).astype(np.uint8)
    data[np.arange(8)[None, :] >= dlc[:, None]] = 0
    ts = np.round(1_700_000_000.0 + np.cumsum(rng.integers(100, 900, n)) * 1e-6, 6)
    return FrameArrays(ts, ids[pick].astype(np.uint32), ext, dlc, data, True)


def _median_s(fn, repeats: int) -> tuple[float, object]:
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), result


def bench_canlog(n_frames: int = 1_000_000, repeats: int = 3, formats=FORMATS, out=print) -> dict:
    """Time our readers against python-can's on n_frames-frame logs; returns {label: numbers} and prints a line
    per format: our frames/s, python-can's frames/s and the ratio (median of ``repeats`` runs each)."""
    import can

    frames = j1939_like_frames(n_frames)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, name, pc_reader in formats:
            path = Path(tmp) / name
            start = time.perf_counter()
            write_log(path, frames)
            write_s = time.perf_counter() - start
            ours_s, (got, _) = _median_s(lambda p=path: read_log(p), repeats)
            if len(got) != n_frames:
                raise AssertionError(f"{label}: read {len(got)} of {n_frames} frames")
            entry = {"frames": n_frames, "bytes": path.stat().st_size, "write_s": write_s, "ours_s": ours_s,
                     "ours_fps": n_frames / ours_s}
            if pc_reader is not None:
                reader = getattr(can, pc_reader)
                theirs_s, msgs = _median_s(lambda p=path, r=reader: list(r(str(p))), repeats)
                if len(msgs) != n_frames:
                    raise AssertionError(f"{label}: python-can read {len(msgs)} of {n_frames} frames")
                del msgs
                entry.update(python_can_s=theirs_s, python_can_fps=n_frames / theirs_s, ratio=theirs_s / ours_s)
                out(f"{label:22s} {n_frames:,} frames, {entry['bytes'] / 1e6:6.1f} MB: fmtvproc "
                    f"{entry['ours_fps'] / 1e6:5.2f} M frames/s, python-can {entry['python_can_fps'] / 1e3:6.0f} k "
                    f"frames/s, ratio {entry['ratio']:5.1f}x (median of {repeats}; write {write_s:.2f} s)")
            else:
                out(f"{label:22s} {n_frames:,} frames, {entry['bytes'] / 1e6:6.1f} MB: fmtvproc "
                    f"{entry['ours_fps'] / 1e6:5.2f} M frames/s (python-can has no reader; median of {repeats}; "
                    f"write {write_s:.2f} s)")
            results[label] = entry
            path.unlink()
    return results


if __name__ == "__main__":
    bench_canlog(int(sys.argv[1]) if len(sys.argv) > 1 else 1_000_000)
