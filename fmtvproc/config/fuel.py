"""Fuel config: density for L <-> kg and mi/gal (study §4, §6.4)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from fmtvproc.config.registry import resolve
from fmtvproc.config.toml_node import Node
from fmtvproc.constants import KM_PER_MI, L_PER_US_GAL


@dataclass(frozen=True, eq=False)
class Fuel:
    name: str
    description: str
    density_kg_per_l: float
    lower_heating_value_mj_per_kg: float
    provenance: MappingProxyType
    path: Path

    def mpg(self, fuel_g, distance_km):
        """Fuel economy [mi/gal] of ``fuel_g`` [g] over ``distance_km`` [km] (US gallon)."""
        gallons = fuel_g / 1000.0 / self.density_kg_per_l / L_PER_US_GAL
        return distance_km / KM_PER_MI / gallons


def load_fuel(ref: str | Path) -> Fuel:
    path = resolve("fuels", ref)
    root = Node.from_file(path)
    fuel = Fuel(name=root.string("name"), description=root.string("description"),
                density_kg_per_l=root.number("density_kg_per_l", min=0.5, max=1.2),
                lower_heating_value_mj_per_kg=root.number("lower_heating_value_mj_per_kg", min=10.0, max=60.0),
                provenance=MappingProxyType(root.provenance), path=path)
    root.finish()
    return fuel
