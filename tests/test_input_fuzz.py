"""Damaged text inputs (issue 19): the manifest, the LapDAQ and weather CSVs, a CSV table given to the stages,
every kind of config (TOML, the cycles' CSV) and the DBC, truncated or with bytes changed at random, give either
a result or the project's own error (one line naming the file), never an uncaught exception. The CAN log readers
have the same fuzz in test_canlog.py. CI runs a fixed sequence of FMTVPROC_FUZZ_EXAMPLES examples per input (40
by default)."""

from __future__ import annotations

import gzip
import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fmtvproc.errors import FmtvprocError

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "sample_logs" / "fmtv_m1078_2009"
FUZZ_EXAMPLES = int(os.environ.get("FMTVPROC_FUZZ_EXAMPLES", "40"))

damage = st.one_of(
    st.tuples(st.just("truncate"), st.floats(0, 1)),
    st.tuples(st.just("mutate"), st.lists(st.tuples(st.floats(0, 1), st.sampled_from(
        [0, 9, 10, 32, 34, 35, 44, 45, 46, 48, 57, 61, 91, 93, 123, 125, 65, 122, 255, 0xC3]) | st.integers(0, 255)),
        min_size=1, max_size=8)),
)


def _damaged(text: bytes, change) -> bytes:
    raw = bytearray(text)
    kind, arg = change
    if kind == "truncate":
        return bytes(raw[:int(arg * len(raw))])
    for where, value in arg:
        raw[min(int(where * len(raw)), len(raw) - 1)] = value
    return bytes(raw)


def _lapdaq_head(lines: int = 120) -> bytes:
    text = gzip.decompress((SAMPLE / "021709_0003_lapdaq.csv.gz").read_bytes()).decode()
    return ("\n".join(text.splitlines()[:lines]) + "\n").encode()


def _decoded_csv() -> bytes:
    import pandas as pd

    t = pd.read_parquet(REPO / "build" / "fmtv_m1078_2009" / "decoded" / "021709_0003.parquet") \
        if (REPO / "build" / "fmtv_m1078_2009" / "decoded" / "021709_0003.parquet").is_file() else None
    if t is None:
        import numpy as np

        time = np.arange(300) * 0.1
        t = pd.DataFrame({"time_s": time, "vehicle_speed_kph": 30 + 5 * np.sin(time), "engine_speed_rpm": 1500.0,
                          "engine_torque_pct": 40.0, "engine_torque_nm": 300.0, "fuel_flow_kgph": 12.0,
                          "fuel_rate_lph": 14.0})
    return t.drop(columns=["campaign", "test"], errors="ignore").head(300).to_csv(index=False).encode()


def _run(suffix: str, data: bytes, read) -> None:
    """``read(path)`` on the damaged bytes: a result or an FmtvprocError, nothing else."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"input{suffix}"
        path.write_bytes(data)
        try:
            read(path)
        except FmtvprocError as exc:
            assert exc.message() and "\n" not in exc.message(), exc.message()


def _manifest(path: Path):
    from fmtvproc.decode.manifest import load_manifest

    for f in SAMPLE.iterdir():  # the files the manifest names, beside it
        if f.name != "manifest.toml" and not (path.parent / f.name).exists():
            (path.parent / f.name).symlink_to(f)
    target = path.parent / "manifest.toml"
    path.replace(target)
    load_manifest(target)


def _lapdaq(path: Path):
    from fmtvproc.config import load_track
    from fmtvproc.decode.lapdaq import read_lapdaq

    read_lapdaq(path, load_track("apg_oval"))


def _weather(path: Path):
    from fmtvproc.decode.weather import read_weather

    read_weather(path)


def _stage_table(path: Path):
    from fmtvproc import artifacts
    from fmtvproc import bsfc as B
    from fmtvproc.config import load_fuel
    from fmtvproc.economy import economy_of_test

    art = artifacts.read_table(path, required=("time_s", "vehicle_speed_kph"))
    economy_of_test(art.table, load_fuel("df2"), test_id="x", path=path)
    B.combine_tests([("x", art.table)])


def _config(kind: str):
    def read(path: Path):
        from fmtvproc.config import load

        load(kind, path)
    return read


def _dbc(path: Path):
    from fmtvproc import j1939

    j1939.load_database(str(path))


#: one shipped file of every config kind, and the DBC
CONFIGS = {"vehicles": "vehicles/fmtv_m1078_a1r.toml", "engines": "engines/cat_c7.toml",
           "transmissions": "transmissions/allison_3700sp.toml", "shift_schedules": "shift_schedules/zf_base_fd.toml",
           "tracks": "tracks/apg_oval.toml", "fuels": "fuels/df2.toml", "fuel_maps": "fuel_maps/cat_c7_willans.toml",
           "coastdown": "coastdown/j2263.toml", "variants": "variants/study_s7.toml",
           "report": "report/study_tables.toml", "cycles": "cycles/ftp72.csv",
           "models": "models/fmtv_allison_baseline.toml"}

INPUTS = {
    "manifest": (".toml", lambda: (SAMPLE / "manifest.toml").read_bytes(), _manifest),
    "lapdaq": (".csv", _lapdaq_head, _lapdaq),
    "weather": (".csv", lambda: "\n".join((SAMPLE / "weather_20090217.csv").read_text().splitlines()[:40]).encode(),
                _weather),
    "stage_table": (".csv", _decoded_csv, _stage_table),
    **{f"config_{kind}": (Path(rel).suffix, lambda rel=rel: (REPO / "configs" / rel).read_bytes(), _config(kind))
       for kind, rel in CONFIGS.items()},
    "dbc": (".dbc", lambda: (REPO / "configs" / "dbc" / "fmtv_j1939.dbc").read_bytes(), _dbc),
}
_ORIGINALS: dict[str, bytes] = {}


@pytest.mark.parametrize("name", list(INPUTS))
def test_the_undamaged_inputs_read(name):
    suffix, original, read = INPUTS[name]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"input{suffix}"
        path.write_bytes(original())
        read(path)


@pytest.mark.parametrize("name", list(INPUTS))
@settings(max_examples=FUZZ_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(change=damage)
def test_damaged_inputs_give_a_result_or_one_error(name, change):
    suffix, original, read = INPUTS[name]
    if name not in _ORIGINALS:
        _ORIGINALS[name] = original()
    _run(suffix, _damaged(_ORIGINALS[name], change), read)


def test_a_cycle_with_a_byte_that_is_not_utf8_is_one_error(tmp_path):
    """Found by this fuzz: a damaged cycle CSV once ended in a UnicodeDecodeError."""
    from fmtvproc.config import load_cycle
    from fmtvproc.errors import ConfigError

    raw = bytearray((REPO / "configs" / "cycles" / "ftp72.csv").read_bytes())
    raw[int(0.015625 * len(raw))] = 0x80
    path = tmp_path / "c.csv"
    path.write_bytes(bytes(raw))
    try:
        load_cycle(path)
    except ConfigError as exc:
        assert "\n" not in exc.message()
