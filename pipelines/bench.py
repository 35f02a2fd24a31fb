"""Benchmarks for `make bench`: medians of several runs and ratios against a simple baseline in the same run.

Never a pass/fail criterion: the numbers are printed for the issue notes and for spotting regressions.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from fmtvproc import artifacts, config

REPEATS = 7


def median_s(fn, repeats: int = REPEATS) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def decoded_like(rows: int) -> pd.DataFrame:
    """A decoded-table-sized frame: 10 Hz, the ~25 canonical channels, one hour of a drive-cycle day."""
    rng = np.random.default_rng(0)
    cols = {"time_s": np.arange(rows) * 0.1}
    for name in ("vehicle_speed_kph", "engine_speed_rpm", "engine_torque_pct", "friction_torque_pct",
                 "engine_torque_nm", "accel_pedal_pct", "fuel_rate_lph", "fuel_flow_kgph", "wind_speed_rel_kph",
                 "wind_yaw_deg", "lap_distance_m", "grade_pct", "ambient_temp_c", "baro_kpa"):
        cols[name] = rng.normal(size=rows)
    cols["gear_selected"] = rng.integers(0, 8, rows)
    return pd.DataFrame(cols)


def bench_artifact_write(rows: int = 36_000) -> dict:
    table = decoded_like(rows)
    with tempfile.TemporaryDirectory() as tmp:
        ours = Path(tmp) / "ours.parquet"
        plain = Path(tmp) / "plain.parquet"
        t_ours = median_s(lambda: artifacts.write_table(table, ours, schema="decoded/1"))
        t_plain = median_s(lambda: pq.write_table(pa.Table.from_pandas(table), plain, compression="zstd"))
        t_read = median_s(lambda: artifacts.read_table(ours, schema="decoded", required=["time_s"]))
        t_read_plain = median_s(lambda: pq.read_table(plain).to_pandas())
    return {"rows": rows, "write_ms": t_ours * 1e3, "plain_write_ms": t_plain * 1e3,
            "read_ms": t_read * 1e3, "plain_read_ms": t_read_plain * 1e3}


def bench_config_load() -> dict:
    def load_all():
        for kind in config.KINDS:
            for name in config.available(kind):
                config.load(kind, name)
    return {"load_all_ms": median_s(load_all) * 1e3}


def main() -> None:
    w = bench_artifact_write()
    print(f"artifact write, {w['rows']} rows x 16 cols: {w['write_ms']:.1f} ms median of {REPEATS} "
          f"(atomic + metadata) vs plain pyarrow {w['plain_write_ms']:.1f} ms: ratio "
          f"{w['write_ms'] / w['plain_write_ms']:.2f}")
    print(f"artifact read with schema check: {w['read_ms']:.1f} ms vs plain pyarrow {w['plain_read_ms']:.1f} ms: "
          f"ratio {w['read_ms'] / w['plain_read_ms']:.2f}")
    c = bench_config_load()
    print(f"load and validate every config: {c['load_all_ms']:.1f} ms median of {REPEATS}")


if __name__ == "__main__":
    main()
