"""Artifact I/O (docs/contract.md §1): metadata the checker accepts, atomic and deterministic writes, strict reads."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from fmtvproc import artifacts
from fmtvproc.errors import ArtifactError, InputDataError


def _decoded(n=50, seed=0):
    rng = np.random.default_rng(seed)
    return pd.DataFrame({
        "time_s": np.arange(n) * 0.1,
        "vehicle_speed_kph": rng.uniform(0, 90, n),
        "engine_speed_rpm": rng.uniform(700, 2600, n),
        "gear_selected": rng.integers(0, 8, n),
        "fuel_cum_g": np.cumsum(rng.uniform(0, 1, n)),
    })


def _write(path, table, src):
    return artifacts.write_table(table, path, schema="decoded/1", sources=artifacts.source_entries([src]),
                                 config={"vehicle": "fmtv_m1078_a1r"}, meta={"start_utc": "2009-02-17T16:02:11Z"})


@pytest.fixture
def src(tmp_path):
    p = tmp_path / "021709_0005.log"
    p.write_text("(0.000000) can0 18FEF100#FFFFFFFFFFFFFFFF\n")
    return p


def test_written_artifact_passes_the_design_checker(tmp_path, src, check_artifact):
    path = _write(tmp_path / "out" / "t.parquet", _decoded(), src)
    status, output = check_artifact(path)
    assert status == 0, output


def test_the_checker_is_not_blind(tmp_path, check_artifact):
    """A Parquet file without our metadata fails the checker: the test above can fail."""
    path = tmp_path / "plain.parquet"
    _decoded().to_parquet(path)
    status, output = check_artifact(path)
    assert status == 1 and "fmtvproc.units" in output


def test_round_trip_keeps_data_and_metadata(tmp_path, src):
    table = _decoded()
    path = _write(tmp_path / "t.parquet", table, src)
    art = artifacts.read_table(path, schema="decoded", required=["time_s", "vehicle_speed_kph"])
    pd.testing.assert_frame_equal(art.table, table)
    assert art.schema == "decoded/1"
    assert art.units["vehicle_speed_kph"] == "km/h" and art.units["fuel_cum_g"] == "g"
    assert art.units["gear_selected"] == ""
    assert art.sources == [{"file": src.name, "sha256": artifacts.sha256_of(src)}]
    assert art.config == {"vehicle": "fmtv_m1078_a1r"} and art.meta["start_utc"].startswith("2009")


def test_same_write_twice_gives_identical_bytes(tmp_path, src):
    a = _write(tmp_path / "a.parquet", _decoded(), src)
    b = _write(tmp_path / "b.parquet", _decoded(), src)
    assert a.read_bytes() == b.read_bytes()
    c = _write(tmp_path / "c.parquet", _decoded(seed=1), src)
    assert c.read_bytes() != a.read_bytes()  # and different data does change them


def test_interrupted_write_leaves_previous_file_intact(tmp_path, src, monkeypatch):
    path = _write(tmp_path / "t.parquet", _decoded(), src)
    before = path.read_bytes()
    def crash_midway(self, table, *args, **kwargs):
        raise KeyboardInterrupt  # the writer has put its header in the temporary file; then the process fails

    with monkeypatch.context() as m:
        m.setattr(pq.ParquetWriter, "write_table", crash_midway)
        with pytest.raises(KeyboardInterrupt):
            _write(path, _decoded(seed=3), src)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [src.name, "t.parquet"]  # no temporary file left


def test_unwritable_target_is_a_clear_error(tmp_path, src):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(ArtifactError):
        _write(blocker / "sub" / "t.parquet", _decoded(), src)


def test_physical_column_without_unit_suffix_is_refused(tmp_path, src):
    table = _decoded().rename(columns={"fuel_cum_g": "fuel_cumulative"})
    with pytest.raises(ArtifactError, match="fuel_cumulative"):
        _write(tmp_path / "t.parquet", table, src)


def test_read_names_missing_columns_and_wrong_schema(tmp_path, src):
    path = _write(tmp_path / "t.parquet", _decoded(), src)
    with pytest.raises(InputDataError, match="missing column\\(s\\) wind_yaw_deg"):
        artifacts.read_table(path, required=["time_s", "wind_yaw_deg"])
    with pytest.raises(InputDataError, match="schema is 'decoded/1', expected 'roadload'"):
        artifacts.read_table(path, schema="roadload")
    with pytest.raises(InputDataError, match="file not found"):
        artifacts.read_table(tmp_path / "none.parquet")
    junk = tmp_path / "junk.parquet"
    junk.write_bytes(b"not parquet")
    with pytest.raises(InputDataError, match="not a readable Parquet"):
        artifacts.read_table(junk)


def test_csv_with_the_same_header_is_accepted(tmp_path):
    path = tmp_path / "run.csv"
    _decoded().to_csv(path, index=False)
    art = artifacts.read_table(path, required=["time_s", "vehicle_speed_kph"])
    assert art.units["engine_speed_rpm"] == "rpm" and len(art.table) == 50
    assert json.loads(json.dumps(art.sources))[0]["file"] == "run.csv"


def test_the_toml_writer_round_trips_a_config_with_sourced_values():
    """``fmtvproc.toml_out`` (the gap's model configs, the emulator's manifests): what tomllib reads back is what
    was written; a sourced value ``{value, source}`` stays an inline table on its key's line; without
    ``inline_key`` the emulator's files come out as before (nested tables)."""
    import tomllib

    from fmtvproc.toml_out import dumps

    data = {"name": "m", "n": 3, "x": 0.1, "flags": [1.5, -1.0], "ok": True,
            "driver": {"kp": {"value": 40.0, "source": 'study §6.3 "PID"'}, "lookahead_s": 0.5},
            "effects": {"cutoff": {"enabled": {"value": True, "source": "§5.1"}},
                        "accessory": {"source": "gap", "power_kw": 3.518}},
            "test": [{"id": "a", "kind": "coastdown"}, {"id": "b", "kind": "drive_cycle"}]}
    text = dumps(data, "a header\nof two lines", inline_key="value")
    assert tomllib.loads(text) == data
    assert text.startswith("# a header\n# of two lines\n")
    assert 'kp = { value = 40.0, source = "study §6.3 \\"PID\\"" }' in text
    assert "[driver.kp]" not in text and "[effects.cutoff]" in text
    plain = dumps(data)
    assert tomllib.loads(plain) == data and "[driver.kp]" in plain
