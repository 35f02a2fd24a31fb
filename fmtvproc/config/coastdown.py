"""Coast-down analysis settings: the SAE J2263 thresholds and corrections (study §4.5, configs/coastdown/)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from fmtvproc.config.registry import resolve
from fmtvproc.config.toml_node import Node


@dataclass(frozen=True, eq=False)
class CoastdownSettings:
    """Every threshold of the coast-down stage (names carry their units)."""

    name: str
    outlier_sigma: float
    outlier_poly_degree: int
    moving_average_s: float
    yaw_max_deg: float
    rel_wind_rule: str  # "min_speed" or "difference"
    rel_wind_min_kph: float
    rel_wind_difference_max_kph: float
    speed_min_kph: float
    speed_max_kph: float
    min_points: int
    mech_temp_coeff_per_c: float
    reference_temp_c: float
    reference_baro_kpa: float
    kelvin_offset: float
    aero: str  # "density" or "k_a"
    yaw_powers: tuple[int, ...]
    min_yaw_span_deg: float
    max_condition: float
    station_wind_sd_mps: float
    calibration_speed_min_kph: float
    calibration_block_s: float
    calibrate: bool
    check_window_kph: tuple[float, float]
    provenance: MappingProxyType
    path: Path | None


def load_coastdown_settings(ref: str | Path = "j2263") -> CoastdownSettings:
    path = resolve("coastdown", ref)
    root = Node.from_file(path)
    f = root.child("filter")
    c = root.child("correction")
    a = root.child("aero")
    an = root.child("anemometer")
    ch = root.child("check")
    name = root.string("name")
    root.string("description")
    powers = tuple(int(p) for p in a.numbers("yaw_powers", integer=True, min=0, max=4, increasing=True))
    if powers[0] != 0:
        a.error("yaw_powers", "must start with 0 (the zero-yaw drag a0)")
    window = ch.numbers("window_kph", length=2, positive=True)
    if window[0] <= window[1]:
        ch.error("window_kph", f"must run from high to low speed, got {list(window)}")
    settings = CoastdownSettings(
        name=name,
        outlier_sigma=f.number("outlier_sigma", min=1.0),
        outlier_poly_degree=int(f.number("outlier_poly_degree", integer=True, min=1, max=6)),
        moving_average_s=f.number("moving_average_s", min=0.0, max=10.0),
        yaw_max_deg=f.number("yaw_max_deg", positive=True, max=180.0),
        rel_wind_rule=f.string("rel_wind_rule", choices=("min_speed", "difference")),
        rel_wind_min_kph=f.number("rel_wind_min_kph", min=0.0),
        rel_wind_difference_max_kph=f.number("rel_wind_difference_max_kph", positive=True),
        speed_min_kph=f.number("speed_min_kph", min=0.0),
        speed_max_kph=f.number("speed_max_kph", positive=True),
        min_points=int(f.number("min_points", integer=True, min=10)),
        mech_temp_coeff_per_c=c.number("mech_temp_coeff_per_c", min=0.0, max=0.05),
        reference_temp_c=c.number("reference_temp_c", min=-40.0, max=60.0),
        reference_baro_kpa=c.number("reference_baro_kpa", min=50.0, max=110.0),
        kelvin_offset=c.number("kelvin_offset", min=273.0, max=273.15),
        aero=c.string("aero", choices=("density", "k_a")),
        yaw_powers=powers,
        min_yaw_span_deg=a.number("min_yaw_span_deg", positive=True),
        max_condition=a.number("max_condition", min=10.0),
        station_wind_sd_mps=an.number("station_wind_sd_mps", positive=True),
        calibration_speed_min_kph=an.number("speed_min_kph", positive=True),
        calibration_block_s=an.number("block_s", positive=True),
        calibrate=an.flag("calibrate"),
        check_window_kph=(float(window[0]), float(window[1])),
        provenance=MappingProxyType(root.provenance), path=path)
    if settings.speed_min_kph >= settings.speed_max_kph:
        f.error("speed_min_kph", f"must be below speed_max_kph ({settings.speed_max_kph})")
    root.finish()
    return settings
