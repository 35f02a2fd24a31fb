"""Simulation model configs (``configs/models/<name>.toml``): a vehicle with its transmission, shift schedule,
fuel map, fuel, driver, solver step and effects, loaded and cross-checked into one immutable object."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from fmtvproc.config.fuel import Fuel, load_fuel
from fmtvproc.config.fuel_map import FuelMap, load_fuel_map
from fmtvproc.config.model import VehicleModel, load_model
from fmtvproc.config.registry import resolve
from fmtvproc.config.toml_node import Node
from fmtvproc.config.transmission import TransmissionConfig
from fmtvproc.sim.effects import apply_all, parse_effect
from fmtvproc.sim.params import OUTPUT_PERIOD_S, Driver, SimParams, build_params


@dataclass(frozen=True, eq=False)
class SimModel:
    name: str
    description: str
    parts: VehicleModel
    fuel_map: FuelMap
    fuel: Fuel
    driver: Driver
    time_step_s: float
    axle_ratio_overall: float | None
    effects: tuple
    provenance: MappingProxyType
    path: Path

    def params(self, extra_effects=(), *, transmission: TransmissionConfig | None = None,
               axle_ratio_overall: float | None = None) -> SimParams:
        """The solver parameters with the model's effects (and ``extra_effects``) applied; ``transmission`` and
        ``axle_ratio_overall`` replace the model's (a variant study's readings, study §7.3)."""
        base = build_params(self.parts.vehicle, self.parts.engine, transmission or self.parts.transmission,
                            self.parts.schedule, self.fuel_map, fuel_density_kg_per_l=self.fuel.density_kg_per_l,
                            axle_ratio_overall=axle_ratio_overall or self.axle_ratio_overall)
        return apply_all(base, (*self.effects, *extra_effects))


def load_sim_model(ref: str | Path, *, fuel_map: FuelMap | None = None) -> SimModel:
    """The model config ``ref``; ``fuel_map`` in place of the map it names, which must carry that name (one being
    written, which cannot be read yet: pipelines/make_fuel_map.py)."""
    path = resolve("models", ref)
    root = Node.from_file(path)
    name = root.string("name")
    description = root.string("description")
    vehicle = root.string("vehicle")
    transmission = root.string("transmission", optional=True)
    schedule = root.string("shift_schedule", optional=True)
    parts = load_model(resolve("vehicles", vehicle, referenced_from=path),
                       transmission=resolve("transmissions", transmission, referenced_from=path)
                       if transmission else None,
                       schedule=resolve("shift_schedules", schedule, referenced_from=path) if schedule else None)
    map_ref = root.string("fuel_map")
    if fuel_map is None:
        fuel_map = load_fuel_map(resolve("fuel_maps", map_ref, referenced_from=path))
    elif fuel_map.name != map_ref:
        root.error("fuel_map", f"names '{map_ref}', not the map '{fuel_map.name}' handed in its place",
                   hint="hand in the map the model names")
    fuel = load_fuel(resolve("fuels", root.string("fuel"), referenced_from=path))
    axle = None
    dl = root.child("driveline", optional=True)
    if dl is not None:
        axle = dl.number("axle_ratio_overall", positive=True)
    drv = root.child("driver")
    driver = Driver(kp=drv.number("kp_pct_per_kph", min=0.0), ki=drv.number("ki_pct_per_kph_s", min=0.0),
                    kd=drv.number("kd_pct_s_per_kph", min=0.0), lookahead_s=drv.number("lookahead_s", min=0.0,
                                                                                       max=5.0))
    solver = root.child("solver")
    dt = solver.number("time_step_s", positive=True, max=OUTPUT_PERIOD_S)
    if abs(round(OUTPUT_PERIOD_S / dt) * dt - OUTPUT_PERIOD_S) > 1e-9:
        solver.error("time_step_s", f"{dt} s does not divide the {OUTPUT_PERIOD_S} s output period",
                     hint="use 0.1, 0.05, 0.025, 0.02, 0.01 s")
    effects = []
    eff_node = root.child("effects", optional=True)
    if eff_node is not None:
        for effect_name in eff_node.data_keys():
            effects.append(parse_effect(effect_name, eff_node.child(effect_name)))
    root.finish()
    return SimModel(name=name, description=description, parts=parts, fuel_map=fuel_map, fuel=fuel, driver=driver,
                    time_step_s=dt, axle_ratio_overall=axle, effects=tuple(effects),
                    provenance=MappingProxyType(root.provenance), path=path)


def model_for_vehicle(vehicle: str) -> str:
    """The one model config of ``vehicle`` with the vehicle's own gearbox (no other transmission named): the
    analysis model of a campaign whose manifest names none. None or several is a usage error that says what to
    write."""
    import tomllib

    from fmtvproc.config.registry import available
    from fmtvproc.config.vehicle import load_vehicle
    from fmtvproc.errors import UsageError

    own_box = load_vehicle(vehicle).transmission
    found = []
    for name in available("models"):
        try:
            raw = tomllib.loads(resolve("models", name).read_text(encoding="utf-8"))
        except (OSError, tomllib.TOMLDecodeError):
            continue  # a broken model config is load_sim_model's error when it is the one asked for
        if raw.get("vehicle") == vehicle and raw.get("transmission", own_box) == own_box:
            found.append(name)
    if len(found) == 1:
        return found[0]
    what = "no model config" if not found else f"{len(found)} model configs ({', '.join(found)})"
    raise UsageError(f"{what} of vehicle '{vehicle}' with its own gearbox '{own_box}'",
                     hint="name the analysis model in the manifest ([campaign] model = \"...\") or give --model")
