"""Transmission config: gears, torque converter, shift sequence, AMT clutch (study §3.1-3.2, Figures 5-7, 20)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np

from fmtvproc.config.registry import resolve
from fmtvproc.config.toml_node import Node

_SEQUENCE_STEP = re.compile(r"^(\[)?(\d+)([CL])(\])?$")


@dataclass(frozen=True)
class SequenceStep:
    """One step of a shift sequence such as ``2C``: gear, converter (``C``) or lock-up (``L``), skippable."""

    gear: int
    lockup: bool
    optional: bool


@dataclass(frozen=True, eq=False)
class TorqueConverter:
    """Torque converter: torque ratio and capacity factor K = N_pump / sqrt(T_pump) [rpm/√(N·m)] vs speed ratio."""

    name: str
    stall_torque_ratio: float
    lockup_speed_kph: float
    speed_ratio: tuple[float, ...]
    torque_ratio: tuple[float, ...]
    capacity_factor_rpm_per_sqrt_nm: tuple[float, ...]

    def torque_ratio_at(self, speed_ratio) -> np.ndarray:
        return np.interp(speed_ratio, self.speed_ratio, self.torque_ratio)

    def capacity_factor_at(self, speed_ratio) -> np.ndarray:
        return np.interp(speed_ratio, self.speed_ratio, self.capacity_factor_rpm_per_sqrt_nm)


@dataclass(frozen=True)
class Clutch:
    """AMT dry clutch: torque capacity [N·m] and the engine speed [rpm] held during a launch."""

    capacity_nm: float
    launch_engine_speed_rpm: float


@dataclass(frozen=True, eq=False)
class TransmissionConfig:
    """A gearbox; gears are numbered 1..n in order of falling ratio, ``labels`` keep the maker's names."""

    name: str
    description: str
    kind: str  # "automatic" (converter, power shift) or "amt" (clutch, torque interruption)
    labels: tuple[str, ...]
    ratio: tuple[float, ...]
    inertia_kgm2: tuple[float, ...]
    efficiency: tuple[float, ...]
    shift_duration_s: float
    torque_interruption: bool
    skipped_gears: tuple[int, ...]
    sequence: tuple[SequenceStep, ...]
    torque_converter: TorqueConverter | None
    clutch: Clutch | None
    provenance: MappingProxyType
    path: Path

    @property
    def n_gears(self) -> int:
        return len(self.ratio)

    def gear_ratio(self, gear: int) -> float:
        """Ratio of gear number ``gear`` (1-based)."""
        if not 1 <= gear <= self.n_gears:
            raise IndexError(f"{self.name} has gears 1..{self.n_gears}, not {gear}")
        return self.ratio[gear - 1]

    def ratio_steps(self) -> tuple[float, ...]:
        """Step between each gear and the one below it, ratio[g-1] / ratio[g] (the 'step' column of Figs 5-7)."""
        return tuple(self.ratio[i - 1] / self.ratio[i] for i in range(1, self.n_gears))


def parse_sequence(text: str, node: Node, key: str, n_gears: int) -> tuple[SequenceStep, ...]:
    """Parse a shift sequence ``1C-[1L]-2C-2L-3L…`` (study §3.1 'Option 3'): C converter, L lock-up, [] optional."""
    steps = []
    for part in text.split("-"):
        match = _SEQUENCE_STEP.match(part.strip())
        if not match or bool(match.group(1)) != bool(match.group(4)):
            node.error(key, f"step '{part}' is not <gear>C or <gear>L, optionally in [ ]")
        gear = int(match.group(2))
        if not 1 <= gear <= n_gears:
            node.error(key, f"step '{part}' names gear {gear}, the transmission has 1..{n_gears}")
        step = SequenceStep(gear=gear, lockup=match.group(3) == "L", optional=bool(match.group(1)))
        if steps and (gear, step.lockup) <= (steps[-1].gear, steps[-1].lockup):
            node.error(key, f"step '{part}' does not follow '{steps[-1].gear}{'L' if steps[-1].lockup else 'C'}'"
                       " in order")
        steps.append(step)
    return tuple(steps)


def load_transmission(ref: str | Path) -> TransmissionConfig:
    path = resolve("transmissions", ref)
    root = Node.from_file(path)
    name = root.string("name")
    description = root.string("description")
    kind = root.string("kind", choices=("automatic", "amt"))

    gears = root.child("gears")
    labels = gears.strings("labels")
    n = len(labels)
    ratio = gears.numbers("ratio", length=n, positive=True)
    for i in range(1, n):
        if ratio[i] >= ratio[i - 1]:
            gears.error(f"ratio[{i}]", f"gear {i + 1} ratio {ratio[i]} is not below gear {i} ratio {ratio[i - 1]}",
                        hint="number the gears in order of falling ratio")
    inertia = gears.numbers("inertia_kgm2", length=n, min=0.0)
    efficiency = gears.numbers("efficiency", length=n, positive=True, max=1.0)

    shifting = root.child("shifting")
    duration = shifting.number("shift_duration_s", min=0.0, max=10.0)
    interruption = shifting.flag("torque_interruption")
    skipped: tuple[int, ...] = ()
    if shifting.has("skipped_gears"):
        skipped = shifting.numbers("skipped_gears", integer=True, min=1, max=n)
    sequence: tuple[SequenceStep, ...] = ()
    if shifting.has("sequence"):
        sequence = parse_sequence(shifting.string("sequence", sourced=True), shifting, "sequence", n)

    converter = None
    tc = root.child("torque_converter", optional=True)
    if tc is not None:
        stall = tc.number("stall_torque_ratio", min=1.0, max=5.0)
        lockup_kph = tc.number("lockup_speed_kph", min=0.0)
        tc_name = tc.string("name", sourced=True)
        curve = tc.child("curve")
        sr = curve.numbers("speed_ratio", min_length=2, increasing=True, min=0.0, max=1.0)
        tr = curve.numbers("torque_ratio", length=len(sr), positive=True)
        k = curve.numbers("capacity_factor_rpm_per_sqrt_nm", length=len(sr), positive=True)
        if sr[0] != 0.0:
            curve.error("speed_ratio", "must start at 0 (stall)")
        if abs(tr[0] - stall) > 1e-9:
            curve.error("torque_ratio", f"torque ratio at stall is {tr[0]}, the stall torque ratio is {stall}")
        converter = TorqueConverter(name=tc_name, stall_torque_ratio=stall, lockup_speed_kph=lockup_kph,
                                    speed_ratio=sr, torque_ratio=tr, capacity_factor_rpm_per_sqrt_nm=k)
    clutch = None
    cl = root.child("clutch", optional=True)
    if cl is not None:
        clutch = Clutch(capacity_nm=cl.number("capacity_nm", positive=True),
                        launch_engine_speed_rpm=cl.number("launch_engine_speed_rpm", positive=True))
    if kind == "automatic" and converter is None:
        root.error("torque_converter", "an automatic transmission needs a [torque_converter] table")
    if kind == "amt" and clutch is None:
        root.error("clutch", "an automated manual transmission needs a [clutch] table")
    root.finish()
    return TransmissionConfig(
        name=name, description=description, kind=kind, labels=labels, ratio=ratio, inertia_kgm2=inertia,
        efficiency=efficiency, shift_duration_s=duration, torque_interruption=interruption,
        skipped_gears=skipped, sequence=sequence, torque_converter=converter, clutch=clutch,
        provenance=MappingProxyType(root.provenance), path=path)
