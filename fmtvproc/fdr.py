"""Engine speed per vehicle speed (N/V) and the final drive ratio that gives a target N/V (study §7.3).

N/V [rpm per km/h] = 2652.5824 × R_total / R_R [mm], R_total = R_gear × R_transfer_case × R_rear_TC × R_axle.
R_axle is the overall axle ratio: final drive × wheel end (3.9 × 2 = 7.8 on the base truck). The "final drive"
of §7.3 (3.766, then 4.50) replaces that overall 7.8, wheel end included (docs/transmission_ratios.md, finding 3).
Pure computation: no printing, no files.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from fmtvproc.config.transmission import TransmissionConfig
from fmtvproc.config.vehicle import VehicleConfig
from fmtvproc.constants import NV_CONSTANT
from fmtvproc.errors import UsageError

#: [rpm] engine speed at max vehicle speed, "an efficient portion of the engine map" (study §7.3).
STUDY_ENGINE_SPEED_RPM = 1200.0
#: last-gear ratio, "average of .778 and .74 = 0.76" (ZF direct-drive 12th and Eaton 8th, study §7.3).
STUDY_LAST_GEAR_RATIO = 0.76
#: overall axle ratio the study chose over 3.766 for torque reserve, "adjusted up to a value of 4.50" (study §7.3).
STUDY_REVISED_AXLE_RATIO = 4.50


def _positive(value, what: str, hint: str):
    """``value`` as float or array if every element is finite and > 0, else a UsageError."""
    arr = np.asarray(value, dtype=float)
    if arr.size == 0 or not np.all(np.isfinite(arr) & (arr > 0)):
        raise UsageError(f"{what} must be a positive number, got {value!r}", hint=hint)
    return arr if arr.ndim else float(arr)


def nv_rpm_per_kph(overall_ratio, rolling_radius_m):
    """N/V [rpm per km/h] = 2652.5824 × R_total / R_R [mm] (study §7.3, eq. for N/V).

    Parameters
    ----------
    overall_ratio : engine-to-wheel ratio R_total (gear × transfer case × rear transfer case × axle) [-].
    rolling_radius_m : effective wheel rolling radius R_R [m] (574 mm in the study).
    """
    ratio = _positive(overall_ratio, "overall ratio", "give the engine-to-wheel ratio, > 0")
    radius = _positive(rolling_radius_m, "rolling radius [m]", "give the wheel rolling radius in metres, > 0")
    return NV_CONSTANT * ratio / (radius * 1000.0)


def final_drive_for_nv(nv_rpm_per_kph, last_gear_ratio, transfer_case_ratio, rear_transfer_case_ratio,
                       rolling_radius_m):
    """Overall axle ratio R_FD [-] that gives N/V [rpm per km/h] in the last gear (study §7.3, eq. for R_FINAL_DRIVE).

    R_FD = N/V × R_R [mm] / 2652.5824 / (R_last × R_transfer_case × R_rear_TC); 13.333 → 3.766 in the study.
    """
    nv = _positive(nv_rpm_per_kph, "target N/V [rpm per km/h]", "give engine speed / vehicle speed, > 0")
    last = _positive(last_gear_ratio, "last-gear ratio", "give the top-gear ratio, > 0, e.g. the study's 0.76")
    tc = _positive(transfer_case_ratio, "transfer case ratio", "give a ratio > 0 (1.2 in the study)")
    rear = _positive(rear_transfer_case_ratio, "rear transfer case ratio", "give a ratio > 0 (0.84 in the study)")
    radius = _positive(rolling_radius_m, "rolling radius [m]", "give the wheel rolling radius in metres, > 0")
    return nv * radius * 1000.0 / NV_CONSTANT / (last * tc * rear)


def gt_drive_final_drive(final_drive_ratio, rear_transfer_case_ratio):
    """GT-Drive's one final drive parameter, R_FD × R_rear_TC [-] (study §7.3: 3.766 × 0.84 = 3.163)."""
    fd = _positive(final_drive_ratio, "final drive ratio", "give a ratio > 0")
    rear = _positive(rear_transfer_case_ratio, "rear transfer case ratio", "give a ratio > 0 (0.84 in the study)")
    return fd * rear


@dataclass(frozen=True)
class FirstGearNV:
    """First-gear N/V [rpm per km/h] of one transmission at one overall axle ratio (study §7.3, last paragraph)."""

    transmission: str
    gear_label: str
    gear_ratio: float
    axle_ratio: float
    nv_rpm_per_kph: float


@dataclass(frozen=True)
class FinalDriveStudy:
    """The study §7.3 derivation for one vehicle: target N/V, final drive, GT-Drive value, first-gear N/V."""

    vehicle: str
    engine_speed_rpm: float
    max_speed_kph: float
    last_gear_ratio: float
    transfer_case_ratio: float
    rear_transfer_case_ratio: float
    rolling_radius_m: float
    nv_rpm_per_kph: float
    final_drive_ratio: float
    gt_drive_final_drive_ratio: float
    revised_axle_ratio: float
    first_gear: tuple[FirstGearNV, ...]

    def as_dict(self) -> dict:
        return asdict(self)


def final_drive_study(vehicle: VehicleConfig, first_gear: Sequence[tuple[TransmissionConfig, float]] = (), *,
                      engine_speed_rpm: float = STUDY_ENGINE_SPEED_RPM, max_speed_kph: float | None = None,
                      last_gear_ratio: float = STUDY_LAST_GEAR_RATIO,
                      revised_axle_ratio: float = STUDY_REVISED_AXLE_RATIO) -> FinalDriveStudy:
    """Study §7.3 for ``vehicle``: N/V = engine speed [rpm] / max speed [km/h], R_FD for it, first-gear N/V.

    ``first_gear`` pairs each transmission with the overall axle ratio [-] its first gear is judged at (the study:
    the Allison at the truck's 7.8, the AMTs at the revised 4.50). ``max_speed_kph`` defaults to the vehicle's.
    ``revised_axle_ratio`` is only checked and carried; the pairs say which axle each transmission gets.
    """
    rpm = _positive(engine_speed_rpm, "engine speed [rpm]", "give the target engine speed at max vehicle speed")
    kph = _positive(vehicle.max_speed_kph if max_speed_kph is None else max_speed_kph, "max vehicle speed [km/h]",
                    "give the vehicle's top speed, > 0")
    revised = _positive(revised_axle_ratio, "revised axle ratio", "give a ratio > 0, e.g. the study's 4.50")
    nv = rpm / kph
    fd = final_drive_for_nv(nv, last_gear_ratio, vehicle.transfer_case_ratio, vehicle.rear_transfer_case_ratio,
                            vehicle.rolling_radius_m)
    rows = []
    for transmission, axle in first_gear:
        axle = _positive(axle, f"axle ratio for {transmission.name}", "give a ratio > 0")
        ratio = transmission.gear_ratio(1)
        rows.append(FirstGearNV(transmission=transmission.name, gear_label=transmission.labels[0], gear_ratio=ratio,
                                axle_ratio=axle, nv_rpm_per_kph=float(nv_rpm_per_kph(
                                    vehicle.overall_ratio(ratio, axle), vehicle.rolling_radius_m))))
    return FinalDriveStudy(
        vehicle=vehicle.name, engine_speed_rpm=rpm, max_speed_kph=kph, last_gear_ratio=float(last_gear_ratio),
        transfer_case_ratio=vehicle.transfer_case_ratio, rear_transfer_case_ratio=vehicle.rear_transfer_case_ratio,
        rolling_radius_m=vehicle.rolling_radius_m, nv_rpm_per_kph=nv, final_drive_ratio=fd,
        gt_drive_final_drive_ratio=gt_drive_final_drive(fd, vehicle.rear_transfer_case_ratio),
        revised_axle_ratio=revised, first_gear=tuple(rows))
