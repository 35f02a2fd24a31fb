"""Fuel-rate map: the default Willans map, bilinear lookup, the generator, strict loading of configs and artifacts."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fmtvproc import artifacts, config
from fmtvproc.errors import ConfigError, InputDataError

REPO = Path(__file__).resolve().parents[1]
MAP_TOML = config.configs_root() / "fuel_maps" / "cat_c7_willans.toml"
ROUNDING_KGPH = 0.0005  # the map is written to 3 decimals


@pytest.fixture(scope="module")
def fmap():
    return config.load_fuel_map("cat_c7_willans")


def stated_scale() -> float:
    """The calibrated efficiency scale c as the map's `assumed` text states it."""
    text = config.load_fuel_map("cat_c7_willans").provenance["grid.fuel_kgph"].text
    return float(re.search(r"c = ([0-9.]+)", text).group(1))


def willans_kgph(speed_rpm, torque_nm):
    """The Willans line as the map's `assumed` text states it, written out again from the configs it names."""
    engine, fuel = config.load_engine("cat_c7"), config.load_fuel("df2")
    n = np.asarray(speed_rpm, dtype=float)
    friction_nm = np.interp(n, engine.friction_speed_rpm, engine.friction_torque_nm)
    eta = stated_scale() * (0.46 - 0.03 * ((n - 1300.0) / 1000.0) ** 2)
    power_kw = (np.asarray(torque_nm, dtype=float) + friction_nm) * n * 2 * np.pi / 60.0 / 1000.0
    return power_kw * 3600.0 / (eta * fuel.lower_heating_value_mj_per_kg * 1000.0)


def test_default_map_loads(fmap):
    assert fmap.name == "cat_c7_willans" and fmap.path == MAP_TOML
    assert fmap.speed_rpm.tolist() == list(range(600, 2601, 100))
    assert fmap.torque_nm.tolist() == list(range(0, 1301, 50))
    assert fmap.fuel_kgph.shape == (21, 27) and fmap.fuel_kgph.dtype == np.float64
    assert {o.kind for o in fmap.provenance.values()} == {"assumed"}
    assert "0.46 - 0.03" in fmap.provenance["grid.fuel_kgph"].text
    for array in (fmap.speed_rpm, fmap.torque_nm, fmap.fuel_kgph):
        with pytest.raises(ValueError):
            array[0] = 1.0


def test_lookup_at_nodes_between_nodes_and_clamped(fmap):
    n, t = np.meshgrid(fmap.speed_rpm, fmap.torque_nm, indexing="ij")
    assert np.array_equal(fmap.fuel_kgph_at(n, t), fmap.fuel_kgph)  # exact: weights are 0 and 1 at nodes
    # hand bilinear at 1234 rpm, 567 N·m: cell 1200-1300 rpm (row 6) x 550-600 N·m (column 11)
    f = fmap.fuel_kgph
    u, v = 34 / 100, 17 / 50
    low_t = f[6, 11] + u * (f[7, 11] - f[6, 11])
    high_t = f[6, 12] + u * (f[7, 12] - f[6, 12])
    assert fmap.fuel_kgph_at(1234, 567) == pytest.approx(low_t + v * (high_t - low_t), abs=1e-12)
    # outside the grid the inputs are clamped to its edges
    assert fmap.fuel_kgph_at([100, 3000], [-50, 5000]).tolist() == [f[0, 0], f[-1, -1]]
    assert np.isnan(fmap.bsfc_gpkwh_at(1500, 0)) and np.isnan(fmap.bsfc_gpkwh_at(1500, -10))
    assert fmap.bsfc_gpkwh_at(1500, 500) == pytest.approx(f[9, 10] * 1000 / (500 * 1500 * np.pi / 30 / 1000))


def test_map_reproduces_the_willans_formula_between_nodes(fmap):
    # Error bound. The formula f(N, T) = c (T + T_f(N)) N / eta(N) is affine in T at a fixed N, so interpolating
    # in torque is exact; the friction table's knots (every 200 rpm) lie on the 100 rpm grid, so f is smooth in N
    # inside a speed cell. Bilinear of an affine-in-T function is the convex combination of the linear-in-N
    # errors at the cell's two torques, each at most h²/8 max|d²f/dN²| (h = 100 rpm); the nodes are rounded to
    # 0.001 kg/h, which adds at most 0.0005. d²f/dN² is taken by second differences at 1 rpm inside the cell.
    for speed, torque in ((650, 25), (750, 0), (1234, 567), (1750, 1111), (2555, 1275)):
        lo = fmap.speed_rpm[np.searchsorted(fmap.speed_rpm, speed) - 1]
        hi = lo + 100.0
        t_lo = fmap.torque_nm[np.searchsorted(fmap.torque_nm, torque, side="right") - 1]
        n = np.arange(lo + 1, hi)
        curvature = max(np.abs(np.diff(willans_kgph(n, tq), 2)).max() for tq in (t_lo, t_lo + 50))
        bound = 100.0**2 / 8 * curvature + ROUNDING_KGPH
        assert abs(fmap.fuel_kgph_at(speed, torque) - willans_kgph(speed, torque)) <= bound, (speed, torque)
        assert bound < 0.05  # the bound itself is small against fuel rates of 1-80 kg/h


def test_minimum_bsfc_and_idle_fuel(fmap):
    engine = config.load_engine("cat_c7")
    speed = np.arange(800.0, 2601.0, 10.0)
    bsfc = fmap.bsfc_gpkwh_at(speed, engine.wot_torque_at(speed))  # minimum lies on the full-load curve
    k = int(np.argmin(bsfc))
    # the stated formula gives 3600/(c eta LHV) (1 + T_f/T) = 3600/(c 0.4597 42.8) (1 + 70.4/1169) at 1200 rpm:
    # 194.0 g/kWh before the calibration (the brief's 195-200 for a 2008 HD diesel), 194.0/c after it
    c = stated_scale()
    assert speed[k] == 1200.0
    assert bsfc[k] == pytest.approx(3600 / (c * 0.4597 * 42.8) * (1 + 70.4 / 1168.715), abs=0.1)
    n, t = np.meshgrid(fmap.speed_rpm, fmap.torque_nm[1:], indexing="ij")
    # beyond the full-load curve too, never below the indicated floor 3600/(c 0.46 LHV) (friction is > 0)
    assert np.nanmin(fmap.bsfc_gpkwh_at(n, t)) >= 3600 / (c * 0.46 * 42.8)
    # idle, 750 rpm, zero brake torque: the formula's 0.937/c kg/h ("about 1 kg/h" before the calibration)
    assert fmap.fuel_kgph_at(750, 0) == pytest.approx(0.937 / c, abs=0.002)


def test_the_calibrated_map_gives_the_study_baseline_result(fmap):
    # Issue 22: the configs' assumed parts are calibrated so that the study's baseline model over FTP-72 uses the
    # study's own GT-Drive result, 3921.26 g (section 6.4), within 2 %. The figure is the study's, not ours; the
    # calibration's scale is what the map states. Within 2 % as the issue asks; it lands within 0.01 % because
    # the scale is solved for (fuel is proportional to 1/c) and only the map's 0.001 kg/h rounding is left.
    from fmtvproc.config.cycle import load_cycle
    from fmtvproc.sim.model import load_sim_model
    from fmtvproc.sim.simulate import simulate_cycle

    model = load_sim_model("fmtv_allison_baseline")
    assert model.fuel_map.path == fmap.path
    run = simulate_cycle(model.params(), load_cycle("ftp72"), driver=model.driver, dt_s=model.time_step_s)
    fuel_g = float(run.table["fuel_cum_g"].iloc[-1])
    assert fuel_g == pytest.approx(3921.26, rel=0.02)
    # and the scale is a calibration, not an efficiency a real C7 has: the map says so
    assert "CALIBRATED, not measured" in fmap.provenance["grid.fuel_kgph"].text
    assert 0.5 < stated_scale() < 1.0  # the study's model used more fuel than the uncalibrated form


def test_generator_writes_the_committed_file(tmp_path):
    out = tmp_path / "map.toml"
    subprocess.run([sys.executable, str(REPO / "pipelines" / "make_fuel_map.py"), str(out)], check=True)
    assert out.read_bytes() == MAP_TOML.read_bytes()


def test_generator_rewrites_a_damaged_map(tmp_path):
    # the calibration run takes the grid being written, never the file it replaces: a configs copy whose map
    # is damaged (here not TOML at all) gets the committed bytes back
    configs = tmp_path / "configs"
    shutil.copytree(REPO / "configs", configs)
    damaged = configs / "fuel_maps" / MAP_TOML.name
    damaged.write_text("not a map\n", encoding="utf-8")
    subprocess.run([sys.executable, str(REPO / "pipelines" / "make_fuel_map.py")], check=True,
                   env={**os.environ, "FMTVPROC_CONFIGS": str(configs)})
    assert damaged.read_bytes() == MAP_TOML.read_bytes()


def _edited(tmp_path, edit) -> Path:
    text = MAP_TOML.read_text(encoding="utf-8")
    new = edit(text)
    assert new != text, "the edit did not change the file"
    path = tmp_path / "bad_map.toml"
    path.write_text(new, encoding="utf-8")
    return path


def _row(text: str, speed_rpm: int, edit) -> str:
    return re.sub(rf"(?m)^(.*)(# {speed_rpm} rpm)$", lambda m: edit(m.group(1)) + m.group(2), text)


def _nth(row: str, k: int, new: str) -> str:
    """The row with its ``k``-th number (and the comma after it) replaced by ``new``."""
    numbers = list(re.finditer(r"[0-9.]+,", row))
    m = numbers[k]
    return row[:m.start()] + new + row[m.end():]


@pytest.mark.parametrize(("edit", "key", "what"), [
    (lambda t: _row(t, 900, lambda r: _nth(r, 2, "1.000,")), "grid.fuel_kgph[3][2]", "not decrease"),
    (lambda t: _row(t, 900, lambda r: _nth(r, 2, "")), "grid.fuel_kgph[3]", "27 numbers"),
    (lambda t: re.sub(r"(?m)^.*# 2600 rpm\n", "", t), "grid.fuel_kgph", "21 rows"),
    (lambda t: re.sub(r"(?m)^torque_nm = .*\n", "", t), "grid.torque_nm", "missing key"),
    (lambda t: t.replace("torque_nm = [0, ", "torque_nm = [10, "), "grid.torque_nm[0]", "must be 0"),
    (lambda t: _row(t, 900, lambda r: _nth(r, 0, '"x",')), "grid.fuel_kgph[3][0]", "must be a number"),
])
def test_bad_map_names_file_and_key(tmp_path, edit, key, what):
    path = _edited(tmp_path, edit)
    with pytest.raises(ConfigError) as info:
        config.load_fuel_map(path)
    assert info.value.key == key and what in info.value.message() and str(path) in info.value.message()


def _long(fmap) -> pd.DataFrame:
    n, t = np.meshgrid(fmap.speed_rpm, fmap.torque_nm, indexing="ij")
    table = pd.DataFrame({"engine_speed_rpm": n.ravel(), "engine_torque_nm": t.ravel(),
                          "fuel_kgph": fmap.fuel_kgph.ravel()})
    return table.sample(frac=1.0, random_state=0).reset_index(drop=True)  # row order must not matter


def test_artifact_round_trip(fmap, tmp_path, check_artifact):
    path = artifacts.write_table(_long(fmap), tmp_path / "bsfc_map.parquet", schema="bsfc_map/1")
    status, output = check_artifact(path)
    assert status == 0, output
    csv = tmp_path / "bsfc_map.csv"
    _long(fmap).to_csv(csv, index=False)
    for ref in (path, csv):
        back = config.load_fuel_map(ref)
        assert back.name == "bsfc_map" and back.path == ref
        for attr in ("speed_rpm", "torque_nm", "fuel_kgph"):
            assert np.array_equal(getattr(back, attr), getattr(fmap, attr)), (ref, attr)
        assert back.fuel_kgph_at(1234, 567) == fmap.fuel_kgph_at(1234, 567)


def test_incomplete_or_bad_artifact_is_refused(fmap, tmp_path):
    table = _long(fmap)
    gap = table[(table.engine_speed_rpm != 1500) | (table.engine_torque_nm != 650)]
    path = artifacts.write_table(gap, tmp_path / "gap.parquet", schema="bsfc_map/1")
    with pytest.raises(InputDataError) as info:
        config.load_fuel_map(path)
    assert str(path) in info.value.message() and "(1500 rpm, 650 N·m)" in info.value.message()
    bad = table.assign(fuel_kgph=np.where((table.engine_speed_rpm == 900) & (table.engine_torque_nm == 100), 0.5,
                                          table.fuel_kgph))
    path = artifacts.write_table(bad, tmp_path / "bad.parquet", schema="bsfc_map/1")
    with pytest.raises(InputDataError, match=r"fuel_kgph\[3\]\[2\]: must not decrease"):
        config.load_fuel_map(path)
    path = artifacts.write_table(table.drop(columns="fuel_kgph"), tmp_path / "nofuel.parquet", schema="bsfc_map/1")
    with pytest.raises(InputDataError, match="missing column"):
        config.load_fuel_map(path)
