"""Benchmarks for `make bench`: medians of several runs and ratios against a simple baseline in the same run.

Never a pass/fail criterion: the numbers are printed for the issue notes and for spotting regressions.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling bench modules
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


def sim_kernel_run(repeats: int) -> dict:
    """Median time of one dynamic FTP-72 run of the baseline model's kernel (no table building)."""
    from fmtvproc.sim import kernel as K
    from fmtvproc.sim import simulate as S
    from fmtvproc.sim.model import load_sim_model

    model = load_sim_model("fmtv_allison_baseline")
    params = model.params()
    dt = model.time_step_s
    target = S.target_trace(config.load_cycle("ftp72"), dt)
    args = S.kernel_args(params, S.pack_scalars(params, model.driver, dt), target, S._stride(dt))
    times = []

    def run():
        start = time.perf_counter()
        K.run_dynamic(*args)
        times.append(time.perf_counter() - start)

    median = median_s(run, repeats)
    # the minimum beside the median: this machine's speed flips between two states for seconds at a time (the
    # same run 2.4 or 5.2 ms, 2026-12-25), and the minimum is the run the machine did not slow
    return {"median_s": median, "min_s": min(times[1:]), "time_step_s": dt, "steps": target.size}


def bench_simulator() -> dict:
    """Compiled kernel against the same code as plain Python (NUMBA_DISABLE_JIT=1, in a subprocess)."""
    compiled = sim_kernel_run(21)
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    proc = subprocess.run([sys.executable, __file__, "--plain-sim"], capture_output=True, text=True, env=env,
                          check=True)
    plain = json.loads(proc.stdout.strip().splitlines()[-1])
    return {"compiled": compiled, "plain": plain}


def _reference_decode(path: Path, reader_name: str, jdb) -> int:
    """The plain approach: python-can's reader, then per message the PGN, a lookup and cantools decode_message."""
    import can

    from fmtvproc.j1939 import pgn_of

    decoded = 0
    for msg in getattr(can, reader_name)(str(path)):
        if not msg.is_extended_id:
            continue
        pgn = int(pgn_of(msg.arbitration_id)[0])
        message = jdb.messages.get(pgn)
        if message is None:
            continue
        message.decode(bytes(msg.data), decode_choices=False)
        decoded += 1
    return decoded


def bench_decode_end_to_end(n_frames: int = 1_000_000, repeats: int = 3) -> None:
    """Issue 5 speed: our read + bulk J1939 decode against python-can's reader + a cantools decode_message loop,
    on the same 1 M-frame log per format; frames/s and the ratio (medians)."""
    from bench_canlog import FORMATS, j1939_like_frames

    from fmtvproc import j1939
    from fmtvproc.canlog.read import read_log, write_log

    jdb = j1939.load_database("fmtv_j1939")
    frames = j1939_like_frames(n_frames)
    with tempfile.TemporaryDirectory() as tmp:
        for label, name, reader in FORMATS:
            path = Path(tmp) / name
            write_log(path, frames)
            ours = median_s(lambda p=path: j1939.decode(read_log(p)[0], jdb), repeats)
            line = (f"decode end to end, {label:20s} {n_frames:,} frames: fmtvproc "
                    f"{n_frames / ours / 1e6:5.2f} M frames/s")
            if reader is not None:
                theirs = median_s(lambda p=path, r=reader: _reference_decode(p, r, jdb), repeats)
                line += (f", python-can + cantools {n_frames / theirs / 1e3:6.0f} k frames/s: ratio "
                         f"{theirs / ours:5.1f}x (medians of {repeats})")
            print(line, flush=True)
            path.unlink()



def once_s(fn) -> float:
    """One timed call, no warm-up: for the slow reference paths (tens of seconds, nothing to warm)."""
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def _asammdf_decode(path: Path, dbc_path: Path) -> int:
    """What an asammdf user writes: extract the CAN bus logging with the DBC, then one DataFrame."""
    from asammdf import MDF

    with MDF(str(path)) as mdf:
        decoded = mdf.extract_bus_logging({"CAN": [(str(dbc_path), 0)]})
        return len(decoded.to_dataframe())


def sample_traffic(campaign: str = "fmtv_m1078_2009") -> tuple[object, int]:
    """The sample campaign's CAN logs (every test, as the truck's bus carried them: the ids the DBC decodes and
    the ones it lacks) joined into one recording, each test after the one before it; and the test count."""
    from fmtvproc.canlog.frames import FrameArrays
    from fmtvproc.canlog.read import read_log
    from fmtvproc.decode.manifest import load_manifest
    from fmtvproc.paths import campaign_paths

    manifest = load_manifest(campaign_paths(campaign).raw_dir / "manifest.toml")
    parts, end = [], 0.0
    for test in manifest.tests:
        if test.can_log is None:
            continue
        frames = read_log(test.can_log)[0]
        t = frames.timestamp_s - frames.timestamp_s[0] + end
        parts.append(FrameArrays(t, frames.can_id, frames.extended, frames.dlc, frames.data, False))
        end = float(t[-1]) + 1.0
    return FrameArrays.concat(parts), len(parts)


def _traffic_files(tmp: Path, frames):
    """The traffic written as candump -L, BLF and MF4, one at a time: (label, path, the reference tool); each
    file is removed once the next is asked for."""
    from fmtvproc.canlog.read import write_log

    for label, name, reference in (("candump -L", "traffic.log", "python-can"),
                                   ("Vector BLF", "traffic.blf", "python-can"),
                                   ("ASAM MF4", "traffic.mf4", "asammdf")):
        path = tmp / name
        write_log(path, frames)
        yield label, path, reference
        path.unlink()


def bench_decode_real_traffic(repeats: int = 3) -> list[str]:
    """Issue 24: decode on the campaign's own traffic, end to end. The sample campaign's logs joined, written as
    candump -L, BLF and MF4; per format our API (read_log + j1939.decode) against python-can's reader with a
    cantools decode per frame (candump, BLF) and against asammdf's extract_bus_logging + to_dataframe (MF4); and
    the CLI (fmtvproc decode FILE: the 10 Hz time base and the Parquet write, a process of its own) against the
    API. Medians of ``repeats`` for ours, one run for the references (30 s each)."""
    from fmtvproc import j1939
    from fmtvproc.canlog.read import read_log

    jdb = j1939.load_database("fmtv_j1939")
    frames, tests = sample_traffic()
    n = len(frames)
    lines = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, path, reference in _traffic_files(Path(tmp), frames):
            api = median_s(lambda p=path: j1939.decode(read_log(p)[0], jdb), repeats)
            out = Path(tmp) / "out"
            cli = median_s(lambda p=path, o=out: subprocess.run(
                [str(Path(sys.executable).parent / "fmtvproc"), "decode", str(p), "--dbc", "fmtv_j1939",
                 "--out", str(o)], check=True, capture_output=True), repeats)
            if reference == "python-can":
                ref = once_s(lambda p=path: _reference_decode(p, "LogReader", jdb))
            else:
                ref = once_s(lambda p=path: _asammdf_decode(p, j1939.resolve_dbc("fmtv_j1939")))
            how = " + cantools per frame" if reference == "python-can" else " extract_bus_logging + to_dataframe"
            lines.append(f"decode the sample campaign's traffic ({tests} tests, {n / 1e6:.2f} M frames, "
                         f"{path.stat().st_size / 1e6:.0f} MB {label}): API {api:.2f} s "
                         f"({n / api / 1e6:.2f} M frames/s) vs {reference}{how} {ref:.1f} s: ratio {ref / api:.1f}x; "
                         f"CLI to Parquet {cli:.2f} s: {cli / api:.2f}x the API")
            print(lines[-1], flush=True)
    return lines


def _reference_export(path: Path, jdb) -> int:
    """What a cantools user writes for "every signal to a table per message": python-can's reader, per frame the
    DBC message of its PGN and cantools decode_message (raw numbers), the rows gathered per message, then one
    DataFrame each."""
    import can
    import pandas as pd

    from fmtvproc.j1939 import pgn_of

    rows: dict[str, list] = {}
    times: dict[str, list] = {}
    for msg in can.LogReader(str(path)):
        if not msg.is_extended_id:
            continue
        message = jdb.messages.get(int(pgn_of(msg.arbitration_id)[0]))
        if message is None:
            continue
        rows.setdefault(message.name, []).append(message.decode(bytes(msg.data), decode_choices=False))
        times.setdefault(message.name, []).append(msg.timestamp)
    return sum(len(pd.DataFrame(r).assign(time_s=times[k])) for k, r in rows.items())


def bench_export(repeats: int = 3) -> list[str]:
    """Issue 21: every signal of the DBC to a table per message (``decode --all-signals``) on the sample
    campaign's traffic (candump -L, BLF, MF4): the API (read the log, fmtvproc.decode.export over its chunks, a
    DataFrame per message) and the CLI (a process, the Parquet tables written) against python-can + cantools per
    frame with the rows gathered into DataFrames (candump, BLF) and asammdf's extract_bus_logging + to_dataframe
    (MF4). Medians of ``repeats`` for ours, one run for the references."""
    import pandas as pd

    from fmtvproc import j1939
    from fmtvproc.canlog.read import iter_log
    from fmtvproc.decode import export as X

    jdb = j1939.load_database("fmtv_j1939")
    specs = X.message_specs(jdb.db)
    frames, tests = sample_traffic()
    n = len(frames)

    def api(path):
        parts: dict = {}
        for chunk in iter_log(path):
            for name, cols in X.decode_all(chunk, specs).items():
                parts.setdefault(name, []).append(cols)
        return [pd.DataFrame({k: np.concatenate([p[k] for p in ps]) for k in ps[0]}) for ps in parts.values()]

    lines = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, path, reference in _traffic_files(Path(tmp), frames):
            ours = median_s(lambda p=path: api(p), repeats)
            out = Path(tmp) / "out"
            cli = median_s(lambda p=path, o=out: subprocess.run(
                [str(Path(sys.executable).parent / "fmtvproc"), "decode", str(p), "--dbc", "fmtv_j1939",
                 "--all-signals", "--out", str(o)], check=True, capture_output=True), repeats)
            if reference == "python-can":
                ref = once_s(lambda p=path: _reference_export(p, jdb))
                how = " + cantools per frame, rows to DataFrames"
            else:
                ref = once_s(lambda p=path: _asammdf_decode(p, j1939.resolve_dbc("fmtv_j1939")))
                how = " extract_bus_logging + to_dataframe"
            lines.append(f"every DBC signal, a table per message ({tests} tests, {n / 1e6:.2f} M frames, {label}): "
                         f"API {ours:.2f} s vs {reference}{how} {ref:.1f} s: ratio {ref / ours:.1f}x; CLI to "
                         f"Parquet {cli:.2f} s: ratio {ref / cli:.1f}x")
            print(lines[-1], flush=True)
        lines.append(_export_memory(Path(tmp), frames))
        print(lines[-1], flush=True)
    return lines


def _peak_rss_mb(cmd: list[str]) -> float:
    """The peak resident memory [MB] of a command run as a process of its own (getrusage of its children)."""
    probe = ("import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=True, capture_output=True); "
             "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)")
    out = subprocess.run([sys.executable, "-c", probe, *cmd], check=True, capture_output=True, text=True)
    return int(out.stdout.split()[-1]) / 1024.0


def _export_memory(tmp: Path, frames, target_bytes: int = 2 << 30) -> str:
    """Issue 21: the export's memory is bounded by the reader's chunk, not the log: the CLI's peak resident memory
    on the traffic once (candump -L) and on copies of it one after the other up to ``target_bytes`` (2 GiB)."""
    from fmtvproc.canlog.frames import FrameArrays
    from fmtvproc.canlog.read import write_log

    one = write_log(tmp / "once.log", frames)
    copies = max(1, -(-target_bytes // one.stat().st_size))
    span = float(frames.timestamp_s[-1] - frames.timestamp_s[0]) + 1.0
    big = tmp / "big.log"
    with open(big, "wb") as out:
        for k in range(copies):
            part = write_log(tmp / "part.log", FrameArrays(frames.timestamp_s + k * span, frames.can_id,
                                                          frames.extended, frames.dlc, frames.data, False))
            out.write(part.read_bytes())
    exe = str(Path(sys.executable).parent / "fmtvproc")
    rss, took = {}, {}
    for path in (one, big):
        cmd = [exe, "decode", str(path), "--dbc", "fmtv_j1939", "--all-signals", "--out", str(tmp / "mem")]
        start = time.perf_counter()
        rss[path] = _peak_rss_mb(cmd)
        took[path] = time.perf_counter() - start
    line = (f"export memory (the CLI's peak resident memory, candump -L): {one.stat().st_size / 1e6:.0f} MB log "
            f"({len(frames) / 1e6:.2f} M frames) {rss[one]:.0f} MB in {took[one]:.1f} s; {big.stat().st_size / 1e9:.2f}"
            f" GB log ({copies * len(frames) / 1e6:.1f} M frames) {rss[big]:.0f} MB in {took[big]:.1f} s")
    for path in (one, big, tmp / "part.log"):
        path.unlink(missing_ok=True)
    return line


def bench_start_up(repeats: int = 5) -> str:
    """Issue 24: what a process pays before it works. ``fmtvproc --help`` and ``config check``; each command's
    ``--help`` (its options: the command's module, without the stage behind it); and each stage's fixed overhead,
    what a run of it imports before it reads a file (the CLI, the command and its ``fmtvproc.stages`` module,
    with the libraries they import at module level), against Python itself starting."""
    exe = str(Path(sys.executable).parent / "fmtvproc")

    def run(*args):
        return median_s(lambda: subprocess.run([exe, *args], check=True, capture_output=True), repeats)

    def imports(stage: str):
        code = f"import fmtvproc.cli.main, fmtvproc.cli.{stage}_cmd, fmtvproc.stages.{stage}"
        return median_s(lambda: subprocess.run([sys.executable, "-c", code], check=True), repeats)

    python = median_s(lambda: subprocess.run([sys.executable, "-c", "pass"], check=True), repeats)
    names = ("decode", "coastdown", "bsfc", "shifts", "economy", "converter", "simulate", "gap", "variants", "report")
    helps = {c: run(c, "--help") for c in names}
    fixed = {c: imports(c) for c in names}

    def spread(times: dict) -> str:
        slowest = max(times, key=times.get)
        return (f"{min(times.values()):.2f}-{times[slowest]:.2f} s ({slowest} the slowest; "
                + ", ".join(f"{c} {t:.2f}" for c, t in times.items()) + ")")

    return (f"start-up (medians of {repeats}): fmtvproc --help {run('--help'):.2f} s, config check "
            f"{run('config', 'check'):.2f} s; a command's --help {spread(helps)}; a stage's fixed overhead (its "
            f"imports) {spread(fixed)}; python -c pass {python:.2f} s")


def bench_coastdown(n_runs: int = 50) -> dict:
    """Issue 6: 50 coast-down runs (the sample's 20, repeated) through the whole stage — calibration on the
    runs' whole tests (5 of them), filters,
    per-run / per-day / campaign fits with HAC errors, analytical check — against the simplest road-load fit
    (one numpy quadratic of M_e dV/dt on V per run, no wind, no filter) on the same runs."""
    from fmtvproc.cli.main import run
    from fmtvproc.coastdown import stage as S
    from fmtvproc.coastdown.fit import VehicleMass
    from fmtvproc.coastdown.run import RunInput
    from fmtvproc.stages.coastdown import read_run

    sample = Path(__file__).resolve().parents[1] / "sample_logs" / "fmtv_m1078_2009" / "manifest.toml"
    with tempfile.TemporaryDirectory() as tmp:
        assert run(["decode", str(sample), "--out", tmp, "--tests", "021709_0020", "--tests", "021809_0001"]) == 0
        base = [read_run(f)[0] for f in sorted(Path(tmp, "runs").glob("*.parquet"))]
        tests = [read_run(f)[0] for f in sorted(Path(tmp, "decoded").glob("*.parquet"))]
    runs = [RunInput(name=f"{k:02d}_{r.name}", test=r.test, run=r.run, day=r.day, table=r.table)
            for k, r in zip(range(n_runs), (base * (n_runs // len(base) + 1)), strict=False)]
    # the whole tests the runs came from, as many as the runs fill (10 runs a test): the calibration's data
    n_tests = -(-n_runs // (len(base) // len(tests)))
    sessions = [RunInput(name=f"{k:02d}_{t.name}", test=t.test, run=0, day=t.day, table=t.table)
                for k, t in zip(range(n_tests), tests * n_tests, strict=False)]
    v = config.load_vehicle("fmtv_m1078_a1r")
    mass = VehicleMass(v.test_mass_kg, v.effective_mass_kg, v.frontal_area_m2)
    track, settings = config.load_track("apg_oval"), config.load_coastdown_settings()

    def full():
        S.analyse(runs, vehicle=mass, track=track, settings=settings, sessions=sessions)

    def baseline():
        for r in runs:
            t, speed = r.table["time_s"].to_numpy(), r.table["vehicle_speed_kph"].to_numpy() / 3.6
            np.polyfit(speed, -mass.effective_mass_kg * np.gradient(speed, t), 2)

    return {"runs": len(runs), "tests": len(sessions), "full_s": median_s(full, 5),
            "baseline_s": median_s(baseline, 5)}


def _sample_params(tmp: str) -> tuple[Path, list[str]]:
    """The shipped campaign decoded into ``tmp`` and through coastdown, bsfc, shifts and converter: (params
    folder, decoded tables)."""
    import contextlib
    import io

    from fmtvproc.cli.main import run

    sample = Path(__file__).resolve().parents[1] / "sample_logs" / "fmtv_m1078_2009" / "manifest.toml"
    params = Path(tmp, "params")
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert run(["decode", str(sample), "--out", tmp]) == 0
        decoded = sorted(str(f) for f in Path(tmp, "decoded").glob("*.parquet"))
        assert run(["coastdown", *sorted(str(f) for f in Path(tmp, "runs").glob("*.parquet")), "--out",
                    str(params), "--no-figures"]) == 0
        assert run(["bsfc", *decoded, "--out", str(params)]) == 0
        assert run(["shifts", *decoded, "--out", str(params)]) == 0
        assert run(["converter", *decoded, "--roadload", str(params / "roadload.parquet"), "--out", str(params)]) == 0
    return params, decoded


def bench_converter(repeats: int = 5) -> dict:
    """Issue 22: the converter stage on the shipped campaign (its computation, ``converter.analyse``, and the whole
    command with its figure and tables), against reading the decoded tables it needs with plain pyarrow."""
    import contextlib
    import io

    import numpy as np

    from fmtvproc import converter as C
    from fmtvproc.cli.main import run
    from fmtvproc.config import load_engine, load_transmission, load_vehicle
    from fmtvproc.fitted_io import read_road_load

    with tempfile.TemporaryDirectory() as tmp:
        params, decoded = _sample_params(tmp)
        arts = [artifacts.read_table(f) for f in decoded]
        cycles = [(a.config["test"], a.table) for a in arts if a.config.get("kind") == "drive_cycle"]
        others = [a.table for a in arts if a.config.get("kind") != "drive_cycle"]
        veh = load_vehicle(arts[0].config["vehicle"])
        box, eng = load_transmission(veh.transmission), load_engine(veh.engine)
        rl = read_road_load(params / "roadload.parquet")
        dl = C.Driveline.from_configs(veh, box, eng, (rl.f0_n, rl.f1_n_per_kph,
                                                      rl.f2_mech_n_per_kph2 + rl.f2_aero_n_per_kph2))
        tc = box.torque_converter
        curve = C.ConfigCurve(np.asarray(tc.speed_ratio), np.asarray(tc.torque_ratio),
                              np.asarray(tc.capacity_factor_rpm_per_sqrt_nm))

        def analyse():
            C.analyse(cycles, others, dl, curve, torque_step_nm=0.01 * eng.reference_torque_nm,
                      config_lockup_kph=tc.lockup_speed_kph)

        def command():
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                assert run(["converter", *decoded, "--roadload", str(params / "roadload.parquet"), "--out",
                            str(Path(tmp, "conv"))]) == 0

        def baseline():
            for f in decoded:
                pq.read_table(f).to_pandas()

        return {"tests": len(cycles), "analyse_s": median_s(analyse, repeats), "command_s": median_s(command, 3),
                "baseline_s": median_s(baseline, repeats)}


def bench_gap(repeats: int = 3) -> dict:
    """Issue 9: `fmtvproc gap` on the shipped campaign (seven drive-cycle tests; every round screens nine
    candidates, confirms by re-simulation and bootstraps), against the least it must do: one kinematic and one
    dynamic run of each test with the fitted model (the gap "before")."""
    import contextlib
    import io

    from fmtvproc import gap as G
    from fmtvproc.cli.main import run
    from fmtvproc.sim.model import load_sim_model

    with tempfile.TemporaryDirectory() as tmp:
        params, decoded = _sample_params(tmp)
        drive = [f for f in decoded if artifacts.read_table(f).config.get("kind") == "drive_cycle"]

        def gap(workers: int = 2):
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                assert run(["gap", *drive, "--params", str(params), "--out", str(Path(tmp, "gap")),
                            "--cycle", "ftp72", "--workers", str(workers)]) == 0

        sm = load_sim_model("fmtv_allison_baseline")
        p = sm.params()
        tests = [G.from_decoded(artifacts.read_table(f).table, Path(f).stem, config.load_cycle("ftp72"))[0]
                 for f in drive]

        def baseline():
            for m in tests:
                G.simulate(G.test_params(p, m), m, sm.driver, sm.time_step_s)

        def one_kinematic():
            G.simulate(G.test_params(p, tests[0]), tests[0], sm.driver, sm.time_step_s, dynamic=False)

        gap_s = median_s(gap, repeats)
        start = time.perf_counter()
        gap(1)  # once: warm already
        one_thread_s = time.perf_counter() - start
        return {"tests": len(drive), "gap_s": gap_s, "gap_one_thread_s": one_thread_s,
                "baseline_s": median_s(baseline, repeats), "kinematic_s": median_s(one_kinematic, 20)}


def bench_variants(repeats: int = 3) -> dict:
    """Issue 10: the whole `fmtvproc variants` study (five optimizations, six variants over three cycles, 40
    paired draws, readings, figures) on the sample campaign's fitted parameters, with both cores (2 threads)
    against the same study on one thread; and the kernel runs it makes against one FTP-72 run."""
    import contextlib
    import io

    from fmtvproc.cli.main import run

    with tempfile.TemporaryDirectory() as tmp:
        params, _ = _sample_params(tmp)

        def study(workers: int):
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(io.StringIO()):
                assert run(["--json", "variants", "--params", str(params), "--out", str(Path(tmp, "sim")),
                            "--workers", str(workers)]) == 0
            return json.loads(buf.getvalue())

        summary = study(2)
        two = median_s(lambda: study(2), repeats)
        one = median_s(lambda: study(1), repeats)
    runs = sum(o["runs"] for o in summary["optimizations"].values())
    return {"two_s": two, "one_s": one, "optimizer_runs": runs}


def bench_pipeline(repeats: int = 3) -> dict:
    """Issue 11: the sample campaign's nine decodes as one `fmtvproc decode` process (the simple baseline), as
    make -j2 (a process per test), and as `fmtvproc batch` on a 2-worker LocalCluster (cluster start included);
    and a make that finds everything up to date (reading the generated rules and the files' times), and one that
    re-decodes the one test whose file was touched."""
    import shutil

    repo = Path(__file__).resolve().parents[1]
    exe = str(Path(sys.executable).parent / "fmtvproc")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        folder = root / "camp"
        shutil.copytree(repo / "sample_logs" / "fmtv_m1078_2009", folder)
        make = ["make", "-s", "-j2", "-f", str(repo / "pipelines" / "campaign.mk"), f"CAMPAIGN={folder}",
                f"FMTVPROC={exe}"]

        def fresh(cmd):
            def go():
                shutil.rmtree(root / "build" / "camp" / "decoded", ignore_errors=True)
                shutil.rmtree(root / "build" / "camp" / "runs", ignore_errors=True)
                subprocess.run(cmd, cwd=root, check=True, capture_output=True)
            return go

        one = median_s(fresh([exe, "--campaign", str(folder), "decode", "--csv"]), repeats)
        by_make = median_s(fresh([*make, "decode"]), repeats)
        by_batch = median_s(fresh([exe, "batch", str(folder), "--stage", "decode", "--force"]), repeats)
        current = median_s(lambda: subprocess.run([*make, "decode"], cwd=root, check=True, capture_output=True),
                           repeats)

        def touched():
            (folder / "021709_0005_lapdaq.csv.gz").touch()
            subprocess.run([*make, "decode"], cwd=root, check=True, capture_output=True)

        one_test = median_s(touched, repeats)
    return {"one_s": one, "make_s": by_make, "batch_s": by_batch, "current_s": current, "touched_s": one_test}


def _print_start_up() -> None:
    print(bench_start_up(), flush=True)


def _print_artifacts() -> None:
    w = bench_artifact_write()
    print(f"artifact write, {w['rows']} rows x 16 cols: {w['write_ms']:.1f} ms median of {REPEATS} "
          f"(atomic + metadata) vs plain pyarrow {w['plain_write_ms']:.1f} ms: ratio "
          f"{w['write_ms'] / w['plain_write_ms']:.2f}")
    print(f"artifact read with schema check: {w['read_ms']:.1f} ms vs plain pyarrow {w['plain_read_ms']:.1f} ms: "
          f"ratio {w['read_ms'] / w['plain_read_ms']:.2f}")
    c = bench_config_load()
    print(f"load and validate every config: {c['load_all_ms']:.1f} ms median of {REPEATS}")


def _print_simulator() -> None:
    b = bench_simulator()
    fast, slow = b["compiled"], b["plain"]
    print(f"dynamic FTP-72, baseline Allison model, step {fast['time_step_s']} s ({fast['steps']} steps): "
          f"{fast['median_s'] * 1e3:.2f} ms median of 21, minimum {fast['min_s'] * 1e3:.2f} ms (numba, warm; issue "
          f"24: at most 4 ms) vs plain-Python step loop of the same "
          f"code {slow['median_s'] * 1e3:.0f} ms median of 3: ratio {slow['median_s'] / fast['median_s']:.0f}x")


def _print_coastdown() -> None:
    cd = bench_coastdown()
    print(f"coastdown, {cd['runs']} runs (calibration on {cd['tests']} whole tests, filters, fits per "
          "run/day/campaign, analytical check): "
          f"{cd['full_s']:.2f} s median of 5 (issue 6: under 2 s) vs one numpy quadratic per run "
          f"{cd['baseline_s'] * 1e3:.1f} ms: ratio {cd['full_s'] / cd['baseline_s']:.0f}x")


def _print_converter() -> None:
    cv = bench_converter()
    print(f"converter on the sample campaign ({cv['tests']} drive cycles and the coast-downs' neutral idle: samples, "
          f"output mass, curve with 400 bootstrap resamples, lock-up): {cv['analyse_s']:.2f} s median of 5, the "
          f"command with its figure and tables {cv['command_s']:.2f} s, vs reading the decoded tables with pyarrow "
          f"{cv['baseline_s']:.2f} s: ratio {cv['analyse_s'] / cv['baseline_s']:.1f}x")


def _print_gap() -> None:
    gp = bench_gap()
    print(f"gap on the sample campaign ({gp['tests']} FTP-72 tests, search to 'nothing passes', before/after, "
          f"windows, artifacts, figure): {gp['gap_s']:.1f} s median of 3 on 2 threads (issue 18: at most 60 s; "
          f"{gp['gap_one_thread_s']:.1f} s on one) vs one kinematic and one dynamic run per test "
          f"{gp['baseline_s']:.2f} s: ratio {gp['gap_s'] / gp['baseline_s']:.0f}x; vs one kinematic run of one test "
          f"{gp['kinematic_s'] * 1e3:.1f} ms: ratio {gp['gap_s'] / gp['kinematic_s']:.0f}x")


def _print_variants() -> None:
    va = bench_variants()
    print(f"variants study (5 optimizations, {va['optimizer_runs']} optimizer runs, 6 variants x 3 cycles x 40 "
          f"draws): {va['two_s']:.1f} s median of 3 on 2 threads (issue 10: under 60 s) vs {va['one_s']:.1f} s on "
          f"one: ratio {va['one_s'] / va['two_s']:.2f}x")


def _print_pipeline() -> None:
    pl = bench_pipeline()
    print(f"decode the sample campaign (9 tests): one fmtvproc decode {pl['one_s']:.1f} s vs make -j2 "
          f"{pl['make_s']:.1f} s (ratio {pl['one_s'] / pl['make_s']:.2f}x) vs fmtvproc batch, 2 workers, "
          f"{pl['batch_s']:.1f} s (ratio {pl['one_s'] / pl['batch_s']:.2f}x), medians of 3; make with nothing to "
          f"do {pl['current_s']:.2f} s, after touching one test's file {pl['touched_s']:.1f} s (a process per "
          f"step pays its start-up, the line above: the gain is in what is not rerun)")


def _print_synthetic_decode() -> None:
    print("the same decode on synthetic frames (random ids, most of which the DBC lacks, so the decoder skips them "
          "cheaply: a second line, not the campaign's traffic):")
    bench_decode_end_to_end()


#: the bench's sections in the order ``make bench`` runs them; ``pipelines/bench.py NAME ...`` runs some
SECTIONS = {"start-up": _print_start_up, "decode": bench_decode_real_traffic, "export": bench_export,
            "artifacts": _print_artifacts,
            "simulator": _print_simulator, "coastdown": _print_coastdown, "converter": _print_converter,
            "gap": _print_gap, "variants": _print_variants, "pipeline": _print_pipeline,
            "synthetic-decode": _print_synthetic_decode}


def main(names: list[str]) -> None:
    unknown = [n for n in names if n not in SECTIONS]
    if unknown:
        raise SystemExit(f"bench: no section {', '.join(unknown)}; the sections are {', '.join(SECTIONS)}")
    load = os.getloadavg()
    print(f"machine: {os.cpu_count()} cores, load average {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} (1/5/15 min) "
          "at the start", flush=True)
    for name, section in SECTIONS.items():
        if not names or name in names:
            section()
            sys.stdout.flush()
    load = os.getloadavg()
    print(f"machine load average at the end {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f}")


if __name__ == "__main__":
    if "--plain-sim" in sys.argv:
        print(json.dumps(sim_kernel_run(3)))
    else:
        main(sys.argv[1:])
