"""Engine config: full-load curve, friction, inertia, idle (study §3.1 Figures 3 and 4)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np

from fmtvproc.config.registry import resolve
from fmtvproc.config.toml_node import Node
from fmtvproc.constants import NM_PER_LBFT, W_PER_HP


@dataclass(frozen=True, eq=False)
class EngineConfig:
    """An engine. Speeds [rpm], torques [N·m], inertia [kg·m²]."""

    name: str
    description: str
    displacement_l: float
    inertia_kgm2: float
    idle_speed_min_rpm: float
    idle_speed_max_rpm: float
    idle_speed_rpm: float
    max_speed_rpm: float
    reference_torque_nm: float
    wot_speed_rpm: tuple[float, ...]
    wot_torque_nm: tuple[float, ...]
    wot_power_printed_kw: tuple[float, ...]
    friction_speed_rpm: tuple[float, ...]
    friction_torque_nm: tuple[float, ...]
    provenance: MappingProxyType
    path: Path

    def wot_torque_at(self, speed_rpm) -> np.ndarray:
        """Full-load brake torque [N·m] at engine speed [rpm], linear in the table, 0 outside it."""
        return np.interp(speed_rpm, self.wot_speed_rpm, self.wot_torque_nm, left=0.0, right=0.0)

    def friction_torque_at(self, speed_rpm) -> np.ndarray:
        """Motoring (friction) torque [N·m] at engine speed [rpm], linear in the table, held at its ends."""
        return np.interp(speed_rpm, self.friction_speed_rpm, self.friction_torque_nm)


def load_engine(ref: str | Path) -> EngineConfig:
    path = resolve("engines", ref)
    root = Node.from_file(path)
    name = root.string("name")
    description = root.string("description")
    spec = root.child("spec")
    displacement = spec.number("displacement_l", positive=True)
    inertia = spec.number("inertia_kgm2", positive=True)
    idle_min = spec.number("idle_speed_min_rpm", positive=True)
    idle_max = spec.number("idle_speed_max_rpm", min=idle_min)
    max_speed = spec.number("max_speed_rpm", min=idle_max)
    cal = root.child("calibration")
    idle = cal.number("idle_speed_rpm", min=idle_min, max=idle_max)
    reference = cal.number("reference_torque_nm", positive=True)

    wot = root.child("wot")
    speed = wot.numbers("speed_rpm", min_length=2, increasing=True, positive=True)
    torque_lbft = wot.numbers("torque_lbft", length=len(speed), min=0.0)
    power_bhp = wot.numbers("power_bhp", length=len(speed), min=0.0)
    torque_nm = tuple(t * NM_PER_LBFT for t in torque_lbft)
    power_kw = tuple(p * W_PER_HP / 1000.0 for p in power_bhp)
    # the printed power must follow from torque x speed: a typo in either column shows here
    for i, (n, t, p) in enumerate(zip(speed, torque_nm, power_kw, strict=True)):
        computed_kw = t * n * np.pi / 30.0 / 1000.0
        if abs(computed_kw - p) > 0.5 * W_PER_HP / 1000.0 + 0.005 * p:
            wot.error(f"power_bhp[{i}]", f"{power_bhp[i]} bhp at {n} rpm does not match torque "
                      f"{torque_lbft[i]} lb-ft (= {computed_kw * 1000 / W_PER_HP:.1f} bhp)")
    if speed[-1] < max_speed:
        wot.error("speed_rpm", f"full-load curve ends at {speed[-1]} rpm, below the max speed {max_speed} rpm")

    fric = root.child("friction")
    f_speed = fric.numbers("speed_rpm", min_length=2, increasing=True, positive=True)
    f_torque = fric.numbers("torque_nm", length=len(f_speed), min=0.0)
    root.finish()
    return EngineConfig(
        name=name, description=description, displacement_l=displacement, inertia_kgm2=inertia,
        idle_speed_min_rpm=idle_min, idle_speed_max_rpm=idle_max, idle_speed_rpm=idle, max_speed_rpm=max_speed,
        reference_torque_nm=reference, wot_speed_rpm=speed, wot_torque_nm=torque_nm, wot_power_printed_kw=power_kw,
        friction_speed_rpm=f_speed, friction_torque_nm=f_torque, provenance=MappingProxyType(root.provenance),
        path=path)
