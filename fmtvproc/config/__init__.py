"""Configs in TOML, loaded into validated, immutable objects (see configs/README.md for the file convention).

The names below load their module on first use (PEP 562), so ``fmtvproc.config.registry`` or ``KINDS`` do not
import pandas and numpy; ``from fmtvproc.config import load_cycle`` works as before."""

import importlib

from fmtvproc.config.registry import KINDS, available, configs_root, resolve

#: public name -> the module of this package that defines it
_WHERE = {
    "ChannelMap": "channels", "load_channel_map": "channels",
    "CoastdownSettings": "coastdown", "load_coastdown_settings": "coastdown",
    "DriveCycle": "cycle", "load_cycle": "cycle",
    "EngineConfig": "engine", "load_engine": "engine",
    "Fuel": "fuel", "load_fuel": "fuel",
    "FuelMap": "fuel_map", "load_fuel_map": "fuel_map",
    "VehicleModel": "model", "check_schedule_fits": "model", "load_model": "model",
    "StudyTables": "report", "load_study_tables": "report",
    "ShiftSchedule": "shift_schedule", "load_shift_schedule": "shift_schedule", "order_problems": "shift_schedule",
    "Track": "track", "load_track": "track",
    "TransmissionConfig": "transmission", "load_transmission": "transmission",
    "VariantStudy": "variants", "load_variant_study": "variants",
    "VehicleConfig": "vehicle", "load_vehicle": "vehicle",
}

#: config kind -> the name of its loader
LOADERS = {
    "vehicles": "load_vehicle",
    "engines": "load_engine",
    "transmissions": "load_transmission",
    "shift_schedules": "load_shift_schedule",
    "tracks": "load_track",
    "fuels": "load_fuel",
    "fuel_maps": "load_fuel_map",
    "coastdown": "load_coastdown_settings",
    "variants": "load_variant_study",
    "report": "load_study_tables",
    "cycles": "load_cycle",
    "channels": "load_channel_map",
}


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module 'fmtvproc.config' has no attribute '{name}'")
    value = getattr(importlib.import_module(f"fmtvproc.config.{_WHERE[name]}"), name)
    globals()[name] = value
    return value


def load(kind: str, ref):
    """Load a config of one kind (one of KINDS) by name or path."""
    if kind == "models":  # a simulation model names configs of every other kind: loaded by fmtvproc.sim
        from fmtvproc.sim.model import load_sim_model

        return load_sim_model(ref)
    return __getattr__(LOADERS[kind])(ref)


__all__ = [
    "KINDS", "LOADERS", "CoastdownSettings", "DriveCycle", "EngineConfig", "Fuel", "FuelMap", "ShiftSchedule",
    "StudyTables", "Track", "TransmissionConfig", "VariantStudy", "VehicleConfig", "VehicleModel", "available",
    "check_schedule_fits", "configs_root", "load", "load_coastdown_settings", "load_cycle", "load_engine",
    "load_fuel", "load_fuel_map", "load_model", "load_shift_schedule", "load_study_tables", "load_track",
    "load_transmission", "load_variant_study", "load_vehicle", "order_problems", "resolve",
]
