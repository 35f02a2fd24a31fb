"""Write a synthetic campaign folder (docs/contract.md §2): manifest.toml, CAN logs, LapDAQ CSVs, weather CSVs and
truth.toml. Every file is written atomically; the same seed and options give the same files."""

from __future__ import annotations

from datetime import timedelta
from pathlib import Path

import numpy as np

from fmtvproc.atomic import atomic_write
from fmtvproc.synth import campaign as C
from fmtvproc.synth.campaign import campaign_summary
from fmtvproc.toml_out import dumps

SUFFIX = {"blf": ".blf", "asc": ".asc", "asc.gz": ".asc.gz", "log": ".log", "log.gz": ".log.gz", "txt": ".txt",
          "txt.gz": ".txt.gz", "trc": ".trc", "trc.gz": ".trc.gz"}
FORMAT_OF = {"blf": "blf", "asc": "asc", "asc.gz": "asc", "log": "candump", "log.gz": "candump",
             "txt": "candump-console", "txt.gz": "candump-console", "trc": "trc", "trc.gz": "trc"}


def _atomic_text(path: Path, text: str) -> None:
    atomic_write(path, lambda fh: fh.write(text.encode("utf-8")))


def _atomic_gzip(path: Path, text: str) -> None:
    atomic_write(path, lambda fh: fh.write(text.encode("utf-8")), gzip_level=9)


def lapdaq_text(rec: C.Recording) -> str:
    head = [f"# test_id: {rec.test_id}", f"# start_utc: {rec.start_utc.strftime('%Y-%m-%dT%H:%M:%SZ')}",
            "# logger: LapDAQ (synthetic, fmtvproc synth)", "# rate_hz: 10"]
    return "\n".join(head) + "\n" + rec.lapdaq.to_csv(index=False, lineterminator="\n", float_format="%.6g")


def write_campaign(out_dir: Path, truth, recordings, *, name: str = "fmtv_m1078_2009", seed: int = 0,
                   rng_seed: int = 0) -> dict:
    """Write every file; returns the campaign summary."""
    from fmtvproc.canlog.read import write_log  # the log writers live with their readers

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(rng_seed)
    tests = []
    by_day: dict[str, list] = {}
    for rec in recordings:
        can_name = f"{rec.test_id}{SUFFIX[rec.fmt]}"
        write_log(out_dir / can_name, rec.frames, fmt=FORMAT_OF[rec.fmt])
        lap_name = f"{rec.test_id}_lapdaq.csv.gz"
        _atomic_gzip(out_dir / lap_name, lapdaq_text(rec))
        weather = f"weather_{rec.date.replace('-', '')}.csv"
        entry = {"id": rec.test_id, "kind": rec.kind, "date": rec.start_utc.date(), "can_log": can_name,
                 "lapdaq": lap_name, "weather": weather}
        if rec.kind == "drive_cycle":
            entry["cycle"] = "ftp72"
        tests.append(entry)
        by_day.setdefault(rec.date, []).append(rec)
    for date, recs in sorted(by_day.items()):
        start = min(r.start_utc for r in recs) - timedelta(minutes=10)
        end = max(r.start_utc + timedelta(seconds=float(r.truth_trace["time_s"].iloc[-1])) for r in recs)
        table = C.weather_table(truth.days[date], start, end + timedelta(minutes=10), rng)
        _atomic_text(out_dir / f"weather_{date.replace('-', '')}.csv",
                     table.to_csv(index=False, lineterminator="\n"))
    manifest = {"campaign": {"name": name, "vehicle": "fmtv_m1078_a1r", "dbc": "fmtv_j1939", "track": "apg_oval",
                             "note": "synthetic campaign written by fmtvproc synth; see truth.toml (tests only)"},
                "test": tests}
    _atomic_text(out_dir / "manifest.toml", dumps(manifest, "fmtvproc campaign manifest (docs/contract.md §2)"))
    summary = campaign_summary(truth, recordings)
    truth_doc = {"truth": truth.as_dict(), "summary": summary,
                 "tests": [{"id": r.test_id, "clock_offset_s": r.clock_offset_s, "start_lap_m": r.start_lap_m,
                            "start_utc": r.start_utc.strftime("%Y-%m-%dT%H:%M:%SZ"), "can_format": r.fmt,
                            "epoch_timestamps": bool(r.frames.epoch)} for r in recordings]}
    _atomic_text(out_dir / "truth.toml", dumps(truth_doc, f"TRUTH of the synthetic campaign (seed {seed}).\n"
                                                          "No analysis stage may read this file; only tests do."))
    return summary
