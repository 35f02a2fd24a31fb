"""The truth of a synthetic campaign: every parameter the emulated truck, its sensors and the days really have.

The truth is deliberately richer than the analysis models, so estimators face model error: the aero drag
depends on yaw through sin²(Y), not the J2263 quartic; the fuel map has a part-load efficiency penalty, not the
nine-term polynomial nor the default Willans map; the converter's capacity factor differs from the config's;
shift speeds scatter around the (order-corrected) study §4.4 schedule; the anemometer reads the disturbed flow
at its mounting point. Values are drawn from a seeded generator around study-like centres.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from fmtvproc.config.fuel_map import FuelMap
from fmtvproc.constants import KPH_PER_MPS, REFERENCE_BARO_KPA, REFERENCE_TEMP_C
from fmtvproc.sim.params import air_density_kg_m3 as air_density

#: the fuel-map grid of the truth (same axes as configs/fuel_maps/cat_c7_willans.toml)
MAP_SPEED_RPM = np.arange(600.0, 2601.0, 100.0)
MAP_TORQUE_NM = np.arange(0.0, 1301.0, 50.0)
LHV_MJ_PER_KG = 42.8  # configs/fuels/df2.toml


@dataclass(frozen=True)
class Day:
    """Weather of one test day: means over the test (station) and the wind's gust model."""

    date: str  # ISO date
    air_temp_c: float
    baro_kpa: float
    rel_humidity_pct: float
    wind_speed_mps: float  # mean wind speed
    wind_from_deg: float  # mean direction the wind comes from, track frame (0 = along A->B heading)
    gust_sd_mps: float  # standard deviation of the gusts (Ornstein-Uhlenbeck)
    gust_time_s: float  # gust correlation time
    dir_sd_deg: float  # standard deviation of the direction wander


@dataclass(frozen=True)
class Truth:
    """Every true parameter of a campaign (written to truth.toml)."""

    seed: int
    # vehicle and road load at the J2263 reference (20 degC, 98.21 kPa), V in km/h
    test_mass_kg: float
    wheel_inertia_kgm2: float
    mech_a_n: float
    mech_b_n_per_kph: float
    mech_c_n_per_kph2: float
    frontal_area_m2: float
    cd_zero_yaw: float
    cd_yaw_gain: float  # Cd(Y) = cd0 (1 + gain sin²Y)
    # engine and driveline
    eta_peak: float  # indicated efficiency at the best point
    eta_speed_curvature: float  # loss of efficiency per ((N - 1350)/1000)²
    eta_part_load: float  # loss of efficiency at zero load, fading with load (not a Willans line)
    accessory_kw: float
    converter_k_factor: float  # capacity factor at stall [rpm/sqrt(N*m)], the config's curve scaled to it
    up_kph: dict = field(default_factory=dict)  # "g-h" -> speed
    down_kph: dict = field(default_factory=dict)
    # sensors and logger
    anemometer_speed_factor: float = 1.0  # indicated / free-stream relative wind speed
    anemometer_angle_factor: float = 1.0  # indicated / free-stream yaw
    anemometer_angle_offset_deg: float = 0.0
    vane_offset_deg: float = 180.0  # vane angle = wind direction + 180 (dead band aft), docs/contract.md §2
    fuel_meter_lag_s: float = 1.5
    # drive-cycle days only. Study §4.4 saw "a limit strategy" above 90 km/h; the truth's limit is lower, so that
    # the truck falls behind the FTP-72 between 200 and 300 s near 90 km/h, where the study's model used 114 g more
    # fuel than its truck (§6.4): the sample's hidden high-speed effect for fmtvproc gap (issue 9)
    speed_limiter_kph: float = 86.0
    driver_kp: float = 30.0
    driver_ki: float = 0.3
    driver_lookahead_s: float = -0.3  # negative: a human reaction delay behind the trace [s]
    days: dict = field(default_factory=dict)  # date -> Day
    # the oval's true curve slope (run per rise): the config takes the study's "1:42" as grade and flags it
    # "verify against survey"; the truth is that it is mostly banking, a far milder climb
    track_curve_run_per_rise: float = 420.0
    # a load-dependent shift schedule: shift speeds + gain x pedal (0 = speed-based, as the study found)
    shift_load_gain_kph: float = 0.0
    outlier_test: str = ""
    outlier_accessory_kw: float = 0.0

    @property
    def mech_c_total_n_per_kph2(self) -> float:
        """Still-air f2 at the reference: mechanical plus 1/2 rho A Cd0 [N/(km/h)²]."""
        return self.mech_c_n_per_kph2 + 0.5 * air_density(REFERENCE_TEMP_C, REFERENCE_BARO_KPA) \
            * self.frontal_area_m2 * self.cd_zero_yaw / KPH_PER_MPS**2

    def as_dict(self) -> dict:
        d = asdict(self)
        d["days"] = {k: asdict(v) for k, v in self.days.items()}
        d["still_air_road_load"] = {"f0_n": self.mech_a_n, "f1_n_per_kph": self.mech_b_n_per_kph,
                                    "f2_n_per_kph2": self.mech_c_total_n_per_kph2}
        return d


def track(truth: Truth):
    """The oval as it really is: the config's layout with the truth's curve slope."""
    from dataclasses import replace

    from fmtvproc.config import load_track

    return replace(load_track("apg_oval"), curve_grade=1.0 / truth.track_curve_run_per_rise)


def cd_of_yaw(truth: Truth, yaw_deg):
    """Truth drag coefficient at yaw [deg]: cd0 (1 + gain sin²Y)."""
    return truth.cd_zero_yaw * (1.0 + truth.cd_yaw_gain * np.sin(np.radians(yaw_deg)) ** 2)


def fuel_map(truth: Truth, friction_speed_rpm, friction_torque_nm) -> FuelMap:
    """The truth fuel map: fuel power = (brake + friction power) / eta(N, T) with a part-load penalty."""
    n, t = np.meshgrid(MAP_SPEED_RPM, MAP_TORQUE_NM, indexing="ij")
    t_fr = np.interp(n, friction_speed_rpm, friction_torque_nm)
    load = np.clip(t / 1169.0, 0.0, 1.2)
    eta = (truth.eta_peak - truth.eta_speed_curvature * ((n - 1350.0) / 1000.0) ** 2
           - truth.eta_part_load * (1.0 - np.minimum(load, 1.0)) ** 3)
    power_w = (t + t_fr) * n * math.pi / 30.0
    fuel = power_w / (eta * LHV_MJ_PER_KG * 1e6) * 3600.0  # kg/h
    fuel = np.maximum.accumulate(fuel, axis=1)
    return FuelMap(name="truth", description="synthetic truth fuel map", speed_rpm=MAP_SPEED_RPM,
                   torque_nm=MAP_TORQUE_NM, fuel_kgph=np.round(fuel, 4), provenance={}, path=None)


#: study §4.4 Allison schedule, order-corrected (configs/shift_schedules/allison_experimental.toml)
_UP = {"2-3": 11.05, "3-4": 22.46, "4-5": 28.23, "5-6": 33.67, "6-7": 53.68}
_DOWN = {"3-2": 8.72, "4-3": 16.95, "5-4": 24.05, "6-5": 31.99, "7-6": 47.30}

DRIVE_DAYS = ("2009-02-17", "2009-02-19")
COASTDOWN_DAYS = ("2009-02-17", "2009-02-18")


def sample_truth(seed: int, overrides: dict | None = None) -> Truth:
    """Draw a truth around study-like centres; ``overrides`` set fields by name (the --effect options)."""
    rng = np.random.default_rng(seed)
    u = lambda lo, hi: float(rng.uniform(lo, hi))  # noqa: E731
    up = {k: round(v + float(rng.normal(0, 0.4)), 2) for k, v in _UP.items()}
    down = {k: round(v + float(rng.normal(0, 0.4)), 2) for k, v in _DOWN.items()}
    days = {
        # Yucca AZ (~500 m): pressure well below and temperature below the 20 degC / 98.21 kPa reference
        "2009-02-17": Day("2009-02-17", u(9, 13), u(94.0, 95.0), u(20, 40), u(0.8, 1.5), u(0, 360), 0.4, 8.0, 10.0),
        "2009-02-18": Day("2009-02-18", u(13, 17), u(93.3, 94.3), u(15, 30), u(3.0, 4.0), u(0, 360), 1.2, 6.0, 20.0),
        "2009-02-19": Day("2009-02-19", u(8, 12), u(94.2, 95.2), u(25, 45), u(0.5, 1.5), u(0, 360), 0.3, 8.0, 10.0),
    }
    fields = dict(
        seed=seed, test_mass_kg=8402.0, wheel_inertia_kgm2=229.6,
        mech_a_n=u(680, 760), mech_b_n_per_kph=u(15.0, 17.5), mech_c_n_per_kph2=u(0.03, 0.05),
        frontal_area_m2=6.0, cd_zero_yaw=u(0.86, 0.94), cd_yaw_gain=u(0.9, 1.4),
        eta_peak=u(0.425, 0.435), eta_speed_curvature=u(0.03, 0.05), eta_part_load=u(0.05, 0.07),
        accessory_kw=u(2.5, 3.5), converter_k_factor=u(58.0, 66.0), up_kph=up, down_kph=down,
        anemometer_speed_factor=u(1.04, 1.10), anemometer_angle_factor=u(0.85, 0.95),
        anemometer_angle_offset_deg=u(-2.0, 2.0), fuel_meter_lag_s=u(1.0, 2.0), speed_limiter_kph=86.0,
        driver_kp=u(45, 60), driver_ki=u(0.4, 0.6), driver_lookahead_s=u(-0.3, -0.1), days=days,
        outlier_test="021709_0005", outlier_accessory_kw=u(6.0, 7.0), track_curve_run_per_rise=u(380.0, 460.0),
        shift_load_gain_kph=0.0,
    )
    for key, value in (overrides or {}).items():
        if key not in fields:
            raise KeyError(key)
        fields[key] = type(fields[key])(value) if not isinstance(fields[key], dict) else value
    return Truth(**fields)
