"""Benchmark of the J1939 decoder: bulk decode (fmtvproc.j1939.decode) against a Python loop of cantools.

Never a pass/fail criterion: the numbers are printed for the issue notes and for spotting regressions.

The frames are synthetic, 1,000,000 by default: the PGNs of configs/dbc/fmtv_j1939.dbc at their broadcast rates
(ETC1 10 ms, EEC1 20 ms, EEC2 50 ms, ...), "not available" copies of EEC2 from a second source, unrelated 29-bit
traffic and some 11-bit frames, with random payloads. The reference is the plain per-frame approach: for each frame,
the PGN, a dict lookup and ``Database.decode_message``, the values collected into lists. It does less than ours
(no J1939 validity ranges, no source choice, no TP.BAM), so the ratio is a lower bound.

Run: ``.venv/bin/python pipelines/bench_j1939.py [--frames N]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from bench import median_s  # noqa: E402  (the sibling bench module)

from fmtvproc import j1939
from fmtvproc.canlog.frames import FrameArrays

#: (PGN, source address, priority, period [s]) of the mix; the EEC2 copy from 0x21 as in the CANedge recording
TRAFFIC = [
    (61442, 0x03, 3, 0.010), (61444, 0x00, 3, 0.020), (61443, 0x00, 3, 0.050), (61443, 0x21, 3, 0.050),
    (65247, 0x00, 6, 0.250), (65266, 0x00, 6, 0.100), (61445, 0x03, 6, 0.100), (65265, 0x00, 6, 0.100),
    (65270, 0x00, 6, 0.500), (65262, 0x00, 6, 1.000),
    # traffic the database does not describe (engine hours, vehicle distance, proprietary B, DM1, TSC1 to 0x00)
    (65253, 0x00, 6, 1.000), (65248, 0x00, 6, 0.100), (65281, 0x21, 6, 0.020), (65226, 0x00, 6, 1.000),
    (0, 0x03, 3, 0.010),
]
STANDARD_FRAME_SHARE = 0.05


def mixed_frames(n: int = 1_000_000, seed: int = 0) -> FrameArrays:
    """``n`` frames of mixed PGNs in the proportions of their broadcast rates, random payloads, in time order."""
    rng = np.random.default_rng(seed)
    rates = np.array([1.0 / t[3] for t in TRAFFIC])
    kind = rng.choice(len(TRAFFIC), n, p=rates / rates.sum())
    ids = np.array([(prio << 26) | (pgn << 8) | sa for pgn, sa, prio, _ in TRAFFIC], np.uint32)[kind]
    extended = rng.random(n) >= STANDARD_FRAME_SHARE
    ids = np.where(extended, ids, ids & 0x7FF).astype(np.uint32)
    data = rng.integers(0, 256, (n, 8), dtype=np.uint8)
    time_s = np.cumsum(rng.exponential(1.0 / rates.sum(), n))
    return FrameArrays(time_s, ids, extended, np.full(n, 8, np.uint8), data)


def bench_decode_reference(frames: FrameArrays, db) -> dict[str, np.ndarray]:
    """Decode every frame with cantools ``decode_message``, one frame at a time (PGN matched by a dict lookup).

    Returns DBC signal name → values (floats, J1939 ranges not applied: 0xFF.. decodes to numbers here).
    """
    jdb = db if isinstance(db, j1939.J1939Database) else j1939.prepare_database(db)
    frame_id_of = {pgn: m.frame_id for pgn, m in jdb.messages.items() if m.length <= 8}
    decode_message = jdb.db.decode_message
    blob = frames.data.tobytes()
    out: dict[str, list] = {}
    for i, (can_id, ext, dlc) in enumerate(zip(frames.can_id.tolist(), frames.extended.tolist(),
                                               frames.dlc.tolist(), strict=True)):
        if not ext:
            continue
        pgn = (can_id >> 8) & (0x3FF00 if ((can_id >> 16) & 0xFF) < 240 else 0x3FFFF)
        frame_id = frame_id_of.get(pgn)
        if frame_id is None:
            continue
        for name, value in decode_message(frame_id, blob[8 * i:8 * i + dlc], decode_choices=False).items():
            out.setdefault(name, []).append(value)
    return {name: np.asarray(values, float) for name, values in out.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1_000_000)
    args = parser.parse_args()
    frames = mixed_frames(args.frames)
    db = j1939.load_database("fmtv_j1939")

    ours_s = median_s(lambda: j1939.decode(frames, db), repeats=7)
    start = time.perf_counter()
    reference = bench_decode_reference(frames, db)
    reference_s = time.perf_counter() - start

    decoded = j1939.decode(frames, db, source_address=0x00)
    speed = decoded["engine_speed_rpm"]
    agree = np.array_equal(speed.values[speed.valid], reference["EngineSpeed"][reference["EngineSpeed"] <= 8031.875])
    n = len(frames)
    print(f"J1939 decode, {n} mixed frames ({len(db.signals)} signals of {len(db.messages)} PGNs, "
          f"{int(np.count_nonzero(~frames.extended))} 11-bit):")
    print(f"  fmtvproc.j1939.decode: {ours_s * 1e3:.1f} ms median of 7 = {n / ours_s / 1e6:.1f} M frames/s "
          f"(validity ranges, source choice, TP.BAM included)")
    print(f"  cantools decode_message loop: {reference_s:.2f} s = {n / reference_s / 1e3:.0f} k frames/s")
    print(f"  ratio {reference_s / ours_s:.0f}x; engine speed agrees where valid: {agree}")


if __name__ == "__main__":
    main()
