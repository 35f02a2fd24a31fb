"""A vehicle model: a vehicle with its engine, transmission and shift schedule, cross-checked."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from fmtvproc.config.engine import EngineConfig, load_engine
from fmtvproc.config.registry import resolve
from fmtvproc.config.shift_schedule import ShiftSchedule, load_shift_schedule
from fmtvproc.config.transmission import TransmissionConfig, load_transmission
from fmtvproc.config.vehicle import VehicleConfig, load_vehicle
from fmtvproc.errors import ConfigError


@dataclass(frozen=True, eq=False)
class VehicleModel:
    vehicle: VehicleConfig
    engine: EngineConfig
    transmission: TransmissionConfig
    schedule: ShiftSchedule


def check_schedule_fits(schedule: ShiftSchedule, transmission: TransmissionConfig) -> None:
    """Refuse a schedule written for another gearbox or naming gears the gearbox does not have."""
    if schedule.transmission != transmission.name:
        raise ConfigError(f"schedule is for transmission '{schedule.transmission}', the model has "
                          f"'{transmission.name}'", path=schedule.path, key="transmission",
                          hint="choose a schedule of this transmission")
    beyond = [g for g in schedule.gears if g > transmission.n_gears]
    if beyond:
        raise ConfigError(f"schedule names gear {beyond[0]}, {transmission.name} has 1..{transmission.n_gears}",
                          path=schedule.path, key="up_kph", hint="correct the gear pairs")


def load_model(vehicle: str | Path, *, transmission: str | Path | None = None, schedule: str | Path | None = None,
               as_printed: bool = False) -> VehicleModel:
    """Load a vehicle and the parts it names; ``transmission`` and ``schedule`` replace the vehicle's own."""
    v = load_vehicle(vehicle)
    engine = load_engine(resolve("engines", v.engine, referenced_from=v.path))
    box = load_transmission(transmission if transmission is not None
                            else resolve("transmissions", v.transmission, referenced_from=v.path))
    sched = load_shift_schedule(schedule if schedule is not None
                                else resolve("shift_schedules", v.shift_schedule, referenced_from=v.path),
                                as_printed=as_printed)
    check_schedule_fits(sched, box)
    return VehicleModel(vehicle=v, engine=engine, transmission=box, schedule=sched)
