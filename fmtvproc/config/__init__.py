"""Configs in TOML, loaded into validated, immutable objects (see configs/README.md for the file convention)."""

from fmtvproc.config.coastdown import CoastdownSettings, load_coastdown_settings
from fmtvproc.config.cycle import DriveCycle, load_cycle
from fmtvproc.config.engine import EngineConfig, load_engine
from fmtvproc.config.fuel import Fuel, load_fuel
from fmtvproc.config.fuel_map import FuelMap, load_fuel_map
from fmtvproc.config.model import VehicleModel, check_schedule_fits, load_model
from fmtvproc.config.registry import KINDS, available, configs_root, resolve
from fmtvproc.config.report import StudyTables, load_study_tables
from fmtvproc.config.shift_schedule import ShiftSchedule, load_shift_schedule, order_problems
from fmtvproc.config.track import Track, load_track
from fmtvproc.config.transmission import TransmissionConfig, load_transmission
from fmtvproc.config.variants import VariantStudy, load_variant_study
from fmtvproc.config.vehicle import VehicleConfig, load_vehicle

LOADERS = {
    "vehicles": load_vehicle,
    "engines": load_engine,
    "transmissions": load_transmission,
    "shift_schedules": load_shift_schedule,
    "tracks": load_track,
    "fuels": load_fuel,
    "fuel_maps": load_fuel_map,
    "coastdown": load_coastdown_settings,
    "variants": load_variant_study,
    "report": load_study_tables,
    "cycles": load_cycle,
}


def load(kind: str, ref):
    """Load a config of one kind (one of KINDS) by name or path."""
    if kind == "models":  # a simulation model names configs of every other kind: loaded by fmtvproc.sim
        from fmtvproc.sim.model import load_sim_model

        return load_sim_model(ref)
    return LOADERS[kind](ref)


__all__ = [
    "KINDS", "LOADERS", "CoastdownSettings", "DriveCycle", "EngineConfig", "Fuel", "FuelMap", "ShiftSchedule",
    "StudyTables", "Track", "TransmissionConfig", "VariantStudy", "VehicleConfig", "VehicleModel", "available",
    "check_schedule_fits", "configs_root", "load", "load_coastdown_settings", "load_cycle", "load_engine",
    "load_fuel", "load_fuel_map", "load_model", "load_shift_schedule", "load_study_tables", "load_track",
    "load_transmission", "load_variant_study", "load_vehicle", "order_problems", "resolve",
]
