"""N/V and final drive ratio (fmtvproc.fdr, ``fmtvproc fdr``) against the printed numbers of study §7.3.

Expected values come from the study text via ``study.fdr_text()``, never from our configs. Tolerances: §7.3
prints ratios to 3 decimals (half a unit: 0.0005) and first-gear N/V as integers (within 1: the Allison's
6.93 × 7.8 × 1.2 × 0.84 × 2652.58 / 574 = 251.8 is printed 251, so the study truncates or rounds).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from fmtvproc import config, fdr
from fmtvproc.cli.main import run
from fmtvproc.constants import NV_CONSTANT
from fmtvproc.errors import UsageError

RATIO_TOL = 0.0005  # half a unit of the 3rd decimal §7.3 prints ratios and N/V with


@pytest.fixture(scope="module")
def vehicle():
    return config.load_vehicle("fmtv_m1078_a1r")


def test_study_inputs_are_the_defaults(study):
    s = study.fdr_text()
    assert NV_CONSTANT == pytest.approx(s["k"], abs=0.00005)  # printed to 4 decimals
    assert (fdr.STUDY_LAST_GEAR_RATIO, fdr.STUDY_REVISED_AXLE_RATIO) == (s["last_gear"], s["fd_revised"])


def test_final_drive_from_the_printed_inputs(study):
    s = study.fdr_text()
    fd = fdr.final_drive_for_nv(s["nv"], s["last_gear"], s["transfer_case"], s["rear_tc"], s["rr_mm"] / 1000)
    assert fd == pytest.approx(s["fd"], abs=RATIO_TOL)  # study: 13.333 -> 3.766
    # the study multiplies its rounded 3.766 by 0.84 and prints 3.163
    assert fdr.gt_drive_final_drive(s["fd"], s["rear_tc"]) == pytest.approx(s["combined"], abs=RATIO_TOL)


def test_study_for_the_truck(study, vehicle):
    s = study.fdr_text()
    r = fdr.final_drive_study(vehicle)  # 1200 rpm at the vehicle's 90 km/h, last gear 0.76
    assert r.nv_rpm_per_kph == pytest.approx(s["nv"], abs=RATIO_TOL)
    assert r.final_drive_ratio == pytest.approx(s["fd"], abs=RATIO_TOL)
    # full precision 3.7662 x 0.84 = 3.1636: the study's rounding of 3.766 (x 0.84) plus its own printing of 3.163
    assert r.gt_drive_final_drive_ratio == pytest.approx(s["combined"], abs=RATIO_TOL * (1 + s["rear_tc"]))


@pytest.mark.parametrize("who,name,revised", [("Allison", "allison_3700sp", False),
                                              ("Eaton", "eaton_ultrashift_plus_10", True),
                                              ("ZF", "zf_astronic_12_implied", True)])
def test_first_gear_nv(study, vehicle, who, name, revised):
    s = study.fdr_text()
    axle = s["fd_revised"] if revised else vehicle.axle_ratio_overall  # Allison on the truck's own 3.9 x 2 = 7.8
    (row,) = fdr.final_drive_study(vehicle, [(config.load_transmission(name), axle)]).first_gear
    assert abs(row.nv_rpm_per_kph - s["nv_first"][who]) < 1  # printed as an integer (251.8 printed 251)


def test_figure_6_zf_does_not_give_258(study, vehicle):
    s = study.fdr_text()
    fig6 = config.load_transmission("zf_astronic_12_fig6")
    (row,) = fdr.final_drive_study(vehicle, [(fig6, s["fd_revised"])]).first_gear
    # independent: Figure 6's printed first gear through §7.3's printed formula and constants (10.369 -> 217.4)
    expected = study.gear_table(6)[0]["ratio"] * s["fd_revised"] * s["transfer_case"] * s["rear_tc"] * s["k"] / (
        s["rr_mm"])
    assert row.nv_rpm_per_kph == pytest.approx(expected, rel=1e-6)  # same inputs; 1e-6 covers the 4-decimal k
    assert row.nv_rpm_per_kph < s["nv_first"]["ZF"] - 30


def test_arrays_and_bad_values():
    nv = fdr.nv_rpm_per_kph(np.array([1.0, 2.0]), 0.574)
    assert nv == pytest.approx(NV_CONSTANT / 574 * np.array([1.0, 2.0]), rel=1e-12)  # same formula by hand
    for bad in (0.0, -1.0, math.nan, [1.0, 0.0]):
        with pytest.raises(UsageError, match="must be a positive number"):
            fdr.final_drive_for_nv(13.333, bad, 1.2, 0.84, 0.574)


def test_cli_json(study, capsys):
    s = study.fdr_text()
    assert run(["--json", "fdr"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["nv_rpm_per_kph"] == pytest.approx(s["nv"], abs=RATIO_TOL)
    assert out["final_drive_ratio"] == pytest.approx(s["fd"], abs=RATIO_TOL)
    assert out["gt_drive_final_drive_ratio"] == pytest.approx(s["combined"], abs=RATIO_TOL * (1 + s["rear_tc"]))
    nv = {row["transmission"]: row["nv_rpm_per_kph"] for row in out["first_gear"]}
    for who, name in [("Allison", "allison_3700sp"), ("Eaton", "eaton_ultrashift_plus_10"),
                      ("ZF", "zf_astronic_12_implied")]:
        assert abs(nv[name] - s["nv_first"][who]) < 1  # printed as integers
    assert nv["zf_astronic_12_fig6"] < s["nv_first"]["ZF"] - 30 and "Figure 6" in out["note"]


def test_cli_text_and_bad_value(capsys):
    assert run(["fdr"]) == 0
    text = capsys.readouterr().out
    assert "zf_astronic_12_fig6" in text and text.rstrip().splitlines()[-1].startswith("note:")
    assert run(["fdr", "--last-gear-ratio", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: last-gear ratio must be a positive number")
