"""What the variant study assumes and the campaign does not measure, each with the spread it is stated with
(issue 22; study §3, §5.2). The variants' band draws them beside the fitted parameters (the same draw for every
variant: paired), and the sensitivity table moves them one at a time.

Each assumption is a change of the model's parameters, on the gearboxes it concerns, drawn per gearbox from a
normal law (a value of one gearbox says nothing of another's):

- ``converter_capacity``: the converter's capacity factor K at every speed ratio, relative [-]. The configs'
  curve is assumed (study §5.2.2: Figure 20 is an "approximate curve", not tabulated): σ ``CONVERTER_K_SD``;
  the converter stage's curve where it ran on that gearbox: σ its own standard error (the median over the speed
  ratios the data cover, relative).
- ``converter_multiplication``: the converter's torque multiplication TR - 1 at every speed ratio, relative [-]:
  the configs' stall ratio is the cut sheet's 1.98 (study §3.1) but its fall to the coupling point is assumed,
  σ ``CONVERTER_TR_SD``; the converter stage's curve: its own standard error of TR - 1.
- ``amt_shift_s``: an automated manual's torque interruption per shift [s], σ ``AMT_SHIFT_SD_S`` (the configs'
  0.6 s is assumed from the 0.4-0.8 s of current heavy-duty AMTs: that range as ± 2σ).
- ``amt_launch_rpm``: the engine speed an automated manual's clutch holds while it slips at a launch [rpm], σ
  ``AMT_LAUNCH_SD_RPM`` (study §5.2.1: "surrogate GT-Drive values"; 800-1200 rpm as ± 2σ), never within
  ``LAUNCH_ABOVE_IDLE_RPM`` of idle.
- ``gear_efficiency``: one factor on all of a gearbox's efficiencies [-], σ ``GEAR_EFFICIENCY_SD`` (study Figures
  5-7 print them with no source; the Allison's are "based upon other transmissions", §3.1), no gear above
  ``GEAR_EFFICIENCY_MAX``.

Pure computation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fmtvproc.sim.params import SimParams

#: [-] relative σ of the configs' (assumed) converter capacity factor: ± 16 % at 2σ moves the C7's stall speed
#: by about ± 8 % (K ∝ N/√T at the stall point), the spread of stall speeds quoted for one converter behind
#: engines of this class
CONVERTER_K_SD = 0.08
#: [-] relative σ of the configs' (assumed) torque multiplication TR - 1
CONVERTER_TR_SD = 0.05
#: [s] σ of an AMT's torque interruption per shift
AMT_SHIFT_SD_S = 0.1
#: [s] no shift is drawn shorter than this
AMT_SHIFT_MIN_S = 0.2
#: [rpm] σ of an AMT's launch engine speed
AMT_LAUNCH_SD_RPM = 100.0
#: [rpm] the launch engine speed stays this far above idle
LAUNCH_ABOVE_IDLE_RPM = 50.0
#: [-] σ of a transmission's efficiency factor (a systematic error of the published efficiencies, not
#: gear-by-gear noise: the spread between published figures for the same class of gearbox)
GEAR_EFFICIENCY_SD = 0.01
#: [-] no gear is drawn more efficient than this
GEAR_EFFICIENCY_MAX = 0.995

NAMES = ("converter_capacity", "converter_multiplication", "amt_shift_s", "amt_launch_rpm", "gear_efficiency")
LABELS = {"converter_capacity": "converter capacity factor K", "converter_multiplication": "converter torque "
          "multiplication TR - 1", "amt_shift_s": "AMT torque interruption per shift",
          "amt_launch_rpm": "AMT launch engine speed", "gear_efficiency": "gearbox efficiencies"}
UNITS = {"converter_capacity": "", "converter_multiplication": "", "amt_shift_s": "s", "amt_launch_rpm": "rpm",
         "gear_efficiency": ""}


def has_converter(p: SimParams) -> bool:
    return bool(p.automatic)


def is_amt(p: SimParams) -> bool:
    return not p.automatic and bool(p.torque_interruption)


def concerns(name: str, p: SimParams) -> bool:
    """Whether the assumption ``name`` is one of the gearbox of ``p``."""
    if name.startswith("converter_"):
        return has_converter(p)
    if name.startswith("amt_"):
        return is_amt(p)
    return True


def changed(p: SimParams, name: str, value: float) -> SimParams:
    """``p`` with the assumption ``name`` moved by ``value`` (its unit: ``UNITS``); unchanged where it does not
    concern the gearbox."""
    if not concerns(name, p) or value == 0.0:
        return p
    if name == "converter_capacity":
        return p.with_(tc_capacity_factor=np.asarray(p.tc_capacity_factor, float) * max(1.0 + value, 0.1))
    if name == "converter_multiplication":
        tr = np.asarray(p.tc_torque_ratio, float)
        return p.with_(tc_torque_ratio=np.maximum(1.0 + (tr - 1.0) * max(1.0 + value, 0.0), 1.0))
    if name == "amt_shift_s":
        return p.with_(shift_duration_s=max(p.shift_duration_s + value, AMT_SHIFT_MIN_S))
    if name == "amt_launch_rpm":
        return p.with_(launch_engine_speed_rpm=max(p.launch_engine_speed_rpm + value,
                                                   p.idle_speed_rpm + LAUNCH_ABOVE_IDLE_RPM))
    if name == "gear_efficiency":
        return p.with_(gear_efficiency=np.minimum(np.asarray(p.gear_efficiency, float) * (1.0 + value),
                                                  GEAR_EFFICIENCY_MAX))
    raise KeyError(name)


@dataclass(frozen=True)
class Spreads:
    """The 1σ of every assumption per gearbox: the stated ones, the converter's from its fit where the converter
    stage ran on that gearbox (``fitted``: transmission -> (σ of K, σ of TR - 1), relative)."""

    fitted: dict

    def sd(self, name: str, transmission: str) -> float:
        if name.startswith("converter_") and transmission in self.fitted:
            k_sd, tr_sd = self.fitted[transmission]
            return k_sd if name == "converter_capacity" else tr_sd
        return {"converter_capacity": CONVERTER_K_SD, "converter_multiplication": CONVERTER_TR_SD,
                "amt_shift_s": AMT_SHIFT_SD_S, "amt_launch_rpm": AMT_LAUNCH_SD_RPM,
                "gear_efficiency": GEAR_EFFICIENCY_SD}[name]

    def source(self, name: str, transmission: str) -> str:
        fitted = name.startswith("converter_") and transmission in self.fitted
        return "the converter stage's standard error" if fitted else "stated (fmtvproc.sim.assumptions)"


@dataclass(frozen=True)
class AssumptionDraw:
    """One draw of every assumption for every gearbox: (name, transmission) -> value."""

    values: dict

    def apply(self, p: SimParams, transmission: str) -> SimParams:
        for name in NAMES:
            p = changed(p, name, self.values.get((name, transmission), 0.0))
        return p


def draw(rng: np.random.Generator, transmissions: list[str], spreads: Spreads) -> AssumptionDraw:
    """Every assumption of every gearbox from its normal law (in the order of ``NAMES``, then of the sorted
    gearboxes: a seed gives the same draw whatever else runs)."""
    return AssumptionDraw({(n, t): float(rng.normal(0.0, spreads.sd(n, t))) for n in NAMES
                           for t in sorted(transmissions)})


def relative_sd(value: np.ndarray, se: np.ndarray, covered: np.ndarray, min_value: float = 0.0) -> float:
    """The median relative standard error over the covered nodes whose value is above ``min_value`` (NaN where
    none has one)."""
    ok = covered & np.isfinite(se) & np.isfinite(value) & (value > min_value)
    return float(np.median(se[ok] / np.abs(value[ok]))) if ok.any() else math.nan
