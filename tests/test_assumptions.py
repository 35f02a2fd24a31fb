"""What the variant study assumes (fmtvproc.sim.assumptions): each assumption moves only the gearboxes it
concerns and by the amount stated, a draw is reproducible and per gearbox, and the converter's spread is the
converter stage's own standard error where that stage ran."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from fmtvproc import artifacts
from fmtvproc.fitted_io import read_converter
from fmtvproc.sim import assumptions as A
from fmtvproc.sim.model import load_sim_model


@pytest.fixture(scope="module")
def boxes():
    return {m: load_sim_model(m).params() for m in ("fmtv_allison_baseline", "fmtv_zf_base_fd")}


def test_each_assumption_moves_only_its_own_gearboxes(boxes):
    allison, zf = boxes["fmtv_allison_baseline"], boxes["fmtv_zf_base_fd"]
    k = A.changed(allison, "converter_capacity", 0.1)
    assert np.allclose(k.tc_capacity_factor, 1.1 * np.asarray(allison.tc_capacity_factor))
    tr = A.changed(allison, "converter_multiplication", -0.2)
    assert np.allclose(np.asarray(tr.tc_torque_ratio) - 1.0, 0.8 * (np.asarray(allison.tc_torque_ratio) - 1.0))
    assert A.changed(zf, "converter_capacity", 0.1) is zf  # an AMT has no converter
    assert A.changed(allison, "amt_shift_s", 0.3) is allison  # a power shift has no interruption
    assert A.changed(zf, "amt_shift_s", 0.2).shift_duration_s == pytest.approx(zf.shift_duration_s + 0.2)
    assert A.changed(zf, "amt_shift_s", -5.0).shift_duration_s == A.AMT_SHIFT_MIN_S
    low = A.changed(zf, "amt_launch_rpm", -1000.0)
    assert low.launch_engine_speed_rpm == pytest.approx(zf.idle_speed_rpm + A.LAUNCH_ABOVE_IDLE_RPM)
    for p in (allison, zf):
        eff = np.asarray(A.changed(p, "gear_efficiency", 0.01).gear_efficiency)
        assert np.all(eff <= A.GEAR_EFFICIENCY_MAX)
        free = np.asarray(p.gear_efficiency) * 1.01 < A.GEAR_EFFICIENCY_MAX
        assert np.allclose(eff[free], 1.01 * np.asarray(p.gear_efficiency)[free])


def test_a_draw_is_per_gearbox_and_reproducible():
    spreads = A.Spreads({})
    a = A.draw(np.random.default_rng(4), ["zf", "allison"], spreads)
    b = A.draw(np.random.default_rng(4), ["allison", "zf"], spreads)
    assert a.values == b.values
    assert a.values[("amt_shift_s", "zf")] != a.values[("amt_shift_s", "allison")]
    # the stated spreads: over many draws the sample σ is the stated one (2000 draws: ± 3 % at 2σ)
    many = [A.draw(np.random.default_rng(s), ["zf"], spreads).values for s in range(2000)]
    for name in A.NAMES:
        sd = float(np.std([v[(name, "zf")] for v in many]))
        assert sd == pytest.approx(spreads.sd(name, "zf"), rel=0.04), name


def test_the_converters_spread_is_its_fits_standard_error_where_it_ran(tmp_path):
    """A converter curve with K ± 3 % and TR - 1 ± 10 % (where TR - 1 ≥ 0.1; near the coupling point it goes
    to 0 and its relative error with it) gives those spreads to its own gearbox, the stated ones to others."""
    sr = np.array([0.0, 0.2, 0.4, 0.6, 0.8, 0.9])
    k = np.array([60.0, 61.0, 62.0, 65.0, 80.0, 120.0])
    tr = np.array([2.0, 1.8, 1.6, 1.3, 1.05, 1.0])
    table = pd.DataFrame({"sr": sr, "tr": tr, "k_factor_rpm_per_sqrt_nm": k, "covered": [True] * 5 + [False],
                          "k_factor_se_rpm_per_sqrt_nm": 0.03 * k, "tr_se": 0.1 * (tr - 1.0) + 0.004})
    path = tmp_path / "converter.parquet"
    artifacts.write_table(table, path, schema="converter/1", config={"transmission": "allison_3700sp"})
    c = read_converter(path)
    assert c.k_rel_sd == pytest.approx(0.03)
    assert c.multiplication_rel_sd == pytest.approx(0.1 + 0.004 / 0.6, rel=0.05)  # median of the four ≥ 0.1
    spreads = A.Spreads({c.transmission: (c.k_rel_sd, c.multiplication_rel_sd)})
    assert spreads.sd("converter_capacity", "allison_3700sp") == pytest.approx(0.03)
    assert spreads.sd("converter_capacity", "other") == A.CONVERTER_K_SD
    assert "standard error" in spreads.source("converter_capacity", "allison_3700sp")
    old = tmp_path / "old.parquet"  # a curve written before the stage gave its errors: no spread of its own
    artifacts.write_table(table.drop(columns=["k_factor_se_rpm_per_sqrt_nm", "tr_se"]), old, schema="converter/1",
                          config={"transmission": "allison_3700sp"})
    assert math.isnan(read_converter(old).k_rel_sd)
