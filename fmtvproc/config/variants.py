"""Transmission-variant studies (``configs/variants/<name>.toml``, study §7): which models, schedules, gears and
axle ratios to compare, against which baseline, on which cycles, with how many uncertainty draws, and which
readings of the study's own tables to run (the file's header says what each key means)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from fmtvproc.config.registry import resolve
from fmtvproc.config.toml_node import Node

SCHEDULES = ("measured", "model", "optimized")
STARTS = ("measured", "model", "interpolated")


@dataclass(frozen=True)
class Variant:
    name: str
    label: str
    model: str
    schedule: str  # one of SCHEDULES
    start: str | None  # one of STARTS, for schedule = "optimized"
    start_from: str | None  # the variant whose measured schedule is interpolated
    gears: tuple[int, int] | None
    axle_ratio_overall: float | None
    study_fuel_g: float | None


@dataclass(frozen=True)
class Reading:
    """Alternatives to run the study's printed ``schedules`` under, one per ``variants`` entry: overall axle
    ratios or transmission configs (exactly one of the two lists)."""

    name: str
    description: str
    variants: tuple[str, ...]
    schedules: tuple[str, ...]
    axle_ratio_overall: tuple[float, ...]
    transmissions: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class VariantStudy:
    name: str
    description: str
    baseline: str
    optimize_cycle: str
    cycles: tuple[str, ...]
    variants: tuple[Variant, ...]
    readings: tuple[Reading, ...]
    draws: int
    seed: int
    provenance: MappingProxyType
    path: Path

    def variant(self, name: str) -> Variant:
        return next(v for v in self.variants if v.name == name)


def _variant(node: Node) -> Variant:
    schedule = node.string("schedule", choices=SCHEDULES)
    start = node.string("start", choices=STARTS, optional=True)
    start_from = node.string("start_from", optional=True)
    if schedule == "optimized" and start is None:
        node.error("start", "an optimized schedule needs a start", hint=f"give start = one of {', '.join(STARTS)}")
    if schedule != "optimized" and start is not None:
        node.error("start", "only an optimized schedule has a start",
                   hint="drop the key or set schedule = \"optimized\"")
    if start == "interpolated" and start_from is None:
        node.error("start_from", "an interpolated start needs the variant whose measured schedule it interpolates",
                   hint="give start_from = \"<variant name>\"")
    gears = None
    if node.has("gears"):
        first, last = node.numbers("gears", length=2, increasing=True, integer=True, min=1)
        gears = (int(first), int(last))
    return Variant(name=node.string("name"), label=node.string("label"), model=node.string("model"),
                   schedule=schedule, start=start, start_from=start_from, gears=gears,
                   axle_ratio_overall=node.number("axle_ratio_overall", positive=True, optional=True),
                   study_fuel_g=node.number("study_fuel_g", positive=True, optional=True))


def _reading(node: Node, names: set[str]) -> Reading:
    variants = node.strings("variants", sourced=False)
    schedules = node.strings("schedules", length=len(variants), sourced=False)
    for v in variants:
        if v not in names:
            node.error("variants", f"names no variant '{v}'", hint=f"use one of {', '.join(sorted(names))}")
    axles = tuple(node.numbers("axle_ratio_overall", min_length=2)) if node.has("axle_ratio_overall") else ()
    transmissions = node.strings("transmissions", length=None, sourced=False) if node.has("transmissions") else ()
    if bool(axles) == bool(transmissions):
        node.error("axle_ratio_overall", "a reading varies either the axle ratio or the transmission, not both",
                   hint="give axle_ratio_overall = [...] or transmissions = [...]")
    return Reading(name=node.string("name"), description=node.string("description"), variants=variants,
                   schedules=schedules, axle_ratio_overall=axles, transmissions=transmissions)


def load_variant_study(ref: str | Path = "study_s7") -> VariantStudy:
    path = resolve("variants", ref)
    root = Node.from_file(path)
    variants = tuple(_variant(n) for n in root.children("variant"))
    names = [v.name for v in variants]
    if len(set(names)) != len(names):
        root.error("variant", f"variant names repeat: {', '.join(sorted(n for n in set(names) if names.count(n) > 1))}")
    baseline = root.string("baseline")
    if baseline not in names:
        root.error("baseline", f"names no variant '{baseline}'", hint=f"use one of {', '.join(names)}")
    for v in variants:
        if v.start_from is not None and v.start_from not in names:
            root.error("variant", f"variant {v.name}: start_from names no variant '{v.start_from}'",
                       hint=f"use one of {', '.join(names)}")
    readings = tuple(_reading(n, set(names)) for n in root.children("reading")) if root.has("reading") else ()
    unc = root.child("uncertainty")
    study = VariantStudy(name=root.string("name"), description=root.string("description"), baseline=baseline,
                         optimize_cycle=root.string("optimize_cycle"), cycles=root.strings("cycles", sourced=False),
                         variants=variants, readings=readings,
                         draws=int(unc.number("draws", min=0, integer=True)),
                         seed=int(unc.number("seed", min=0, integer=True)),
                         provenance=MappingProxyType(root.provenance), path=path)
    root.finish()
    return study
