"""Effects: composable model terms, switched on and parameterized by a model config (``[effects.<name>]``).

Each effect is a pure function of the parameter set: ``apply(params) -> params``; the solver has one general
physics and no special cases. With no effect the model is the study's analysis model: road load A + B·V + C·V²
on level ground in still air, the shift schedule and converter lock-up of the configs. Overrun fuel cut-off is
on by default (study §5.1 'simple fuel shutoff control during deceleration events'); the effect can turn it off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fmtvproc.config.track import Track
from fmtvproc.sim.params import SimParams

#: [m] the distance over which the tyres' warm-up is stated as a mean rise (``RollingResistanceWarmup.mean_rise``)
WARMUP_MEAN_OVER_M = 10_000.0


@dataclass(frozen=True)
class Grade:
    """Road grade from a track's elevation profile over lap distance, starting at ``start_lap_distance_m``."""

    track: Track
    start_lap_distance_m: float = 0.0

    def apply(self, p: SimParams) -> SimParams:
        distance, elevation = self.track.profile()
        slope = np.diff(elevation) / np.diff(distance)
        # a step table for linear interpolation: each segment's slope held up to its end
        d = np.repeat(distance, 2)[1:-1].copy()
        d[1::2] -= 1e-6
        return p.with_(grade_distance_m=d, grade_fraction=np.repeat(slope, 2),
                       grade_lap_length_m=self.track.lap_length_m, start_distance_m=self.start_lap_distance_m)


@dataclass(frozen=True)
class HeadWind:
    """Steady wind along the direction of travel [km/h]; positive is a head wind (adds to the aero speed)."""

    speed_kph: float

    def apply(self, p: SimParams) -> SimParams:
        return p.with_(head_wind_kph=self.speed_kph)


@dataclass(frozen=True)
class Accessory:
    """Constant accessory power [kW] taken off the engine (fan, alternator, compressor, steering)."""

    power_kw: float

    def apply(self, p: SimParams) -> SimParams:
        return p.with_(accessory_power_w=self.power_kw * 1000.0)


@dataclass(frozen=True)
class SpeedLimiter:
    """Road-speed limiter: pedal authority falls to zero over ``band_kph`` up to ``limit_kph`` (study §4.4)."""

    limit_kph: float
    band_kph: float = 2.0

    def apply(self, p: SimParams) -> SimParams:
        return p.with_(speed_limit_kph=self.limit_kph, speed_limit_band_kph=self.band_kph)


@dataclass(frozen=True)
class FuelMeterLag:
    """First-order lag [s] of the fuel flow meter behind the engine's consumption (study §4.4)."""

    time_constant_s: float

    def apply(self, p: SimParams) -> SimParams:
        return p.with_(fuel_meter_lag_s=self.time_constant_s)


@dataclass(frozen=True)
class Payload:
    """Mass added to the test mass [kg] (cargo): to the linear mass, and to the tyres' load, so the rolling part
    of the road load (f0, f1: the study's mechanical drag A + B·V, mostly the tyres') grows in proportion to the
    mass, as a tyre's rolling resistance grows with its load."""

    mass_kg: float

    def apply(self, p: SimParams) -> SimParams:
        k = (p.mass_kg + self.mass_kg) / p.mass_kg
        return p.with_(mass_kg=p.mass_kg + self.mass_kg, road_load_f0_n=p.road_load_f0_n * k,
                       road_load_f1_n_per_kph=p.road_load_f1_n_per_kph * k)


@dataclass(frozen=True)
class OverrunFuelCutoff:
    """Fuel cut-off on overrun (pedal released above idle): on in the analysis model (study §5.1). A truck's
    cut-off acts only above ``min_rpm`` [rpm] (NaN: idle + the governor band) and after ``delay_s`` [s] on
    overrun; where it does not act the engine is fuelled at ``overrun_kgph`` [kg/h] (NaN: the map's idle
    quantity)."""

    enabled: bool
    min_rpm: float = math.nan
    delay_s: float = 0.0
    overrun_kgph: float = math.nan

    @classmethod
    def at(cls, min_rpm: float, delay_s: float, overrun_kgph: float) -> OverrunFuelCutoff:
        """Cut-off above ``min_rpm`` after ``delay_s`` (inf: the truck never cuts), fuelled at ``overrun_kgph``."""
        if not math.isfinite(min_rpm):
            return cls(False, overrun_kgph=overrun_kgph)
        return cls(True, min_rpm=min_rpm, delay_s=delay_s, overrun_kgph=overrun_kgph)

    def apply(self, p: SimParams) -> SimParams:
        return p.with_(overrun_fuel_cutoff=self.enabled, fuel_cutoff_min_rpm=self.min_rpm,
                       fuel_cutoff_delay_s=self.delay_s, overrun_fuel_kgph=self.overrun_kgph)


@dataclass(frozen=True)
class RollingResistanceWarmup:
    """Cold tyres: f0 and f1 raised by ``amplitude`` (fraction) decaying over ``distance_constant_m``
    (exp(-x / d), x the distance driven in the test)."""

    amplitude: float
    distance_constant_m: float

    def apply(self, p: SimParams) -> SimParams:
        return p.with_(rr_warmup_amplitude=self.amplitude, rr_warmup_distance_m=self.distance_constant_m)

    def mean_rise(self, over_m: float = WARMUP_MEAN_OVER_M) -> float:
        """[fraction] the rise of f0 and f1 averaged over the first ``over_m`` driven: what the tyres cost over a
        test, whatever the law's form (the amplitude at x = 0 is an extrapolation of the form)."""
        d = self.distance_constant_m
        return self.amplitude * d / over_m * -math.expm1(-over_m / d)


@dataclass(frozen=True)
class LockupSchedule:
    """Converter lock-up speed per gear [km/h] (0: always locked, inf: never), replacing the sequence's."""

    lockup_kph: tuple[float, ...]

    def apply(self, p: SimParams) -> SimParams:
        if len(self.lockup_kph) != p.gear_ratio.size:
            raise ValueError(f"lock-up schedule has {len(self.lockup_kph)} gears, the gearbox {p.gear_ratio.size}")
        return p.with_(lockup_kph=np.asarray(self.lockup_kph, dtype=float))


def lockup_at(p: SimParams, lockup_kph: float) -> LockupSchedule:
    """The lock-up schedule with the converter gears of ``p`` (those that lock at a finite positive speed) locking
    up at ``lockup_kph`` [km/h]; gears always locked and a gearbox without a converter are left as they are."""
    speeds = np.array(p.lockup_kph, float)
    converter = np.isfinite(speeds) & (speeds > 0)
    speeds[converter] = lockup_kph
    return LockupSchedule(tuple(speeds))


@dataclass(frozen=True)
class LoadDependentShifts:
    """Shift speeds that rise with load: both up and down speeds + ``gain_kph`` x pedal (0-1)."""

    gain_kph: float

    def apply(self, p: SimParams) -> SimParams:
        return p.with_(shift_load_gain_kph=self.gain_kph)


@dataclass(frozen=True)
class ShiftInertia:
    """The share of the engine's inertia released through a power upshift that reaches the output: 1 (the
    solver's physics) when the clutches pass it and the engine gives that much less torque; below 1 when they take
    part of it as heat and the engine keeps giving what the output needs (a gearbox whose torque management does not
    take the engine's inertia into account). The kinematic solver's; the dynamic solver keeps 1."""

    share: float

    def apply(self, p: SimParams) -> SimParams:
        if not 0.0 <= self.share <= 1.0:
            raise ValueError(f"shift inertia share {self.share} outside 0-1")
        return p.with_(shift_inertia_share=self.share)


EFFECTS = {
    "grade": Grade, "head_wind": HeadWind, "accessory": Accessory, "speed_limiter": SpeedLimiter,
    "fuel_meter_lag": FuelMeterLag, "payload": Payload, "overrun_fuel_cutoff": OverrunFuelCutoff,
    "rr_warmup": RollingResistanceWarmup, "tc_lockup": LockupSchedule, "load_dependent_shifts": LoadDependentShifts,
    "shift_inertia": ShiftInertia,
}


#: the truck's own effects among those the gap stage accepts, carried into the variants (study §7: "once the
#: model was correlated ... updates were made for the variants"); the sensor's, the track's and the test day's
#: (fuel meter lag, grade, wind, cold tyres) belong to the campaign's tests, not to the truck
VEHICLE_EFFECTS = ("accessory", "payload", "speed_limiter", "overrun_fuel_cutoff", "tc_lockup")


def vehicle_effects(accepted, p: SimParams) -> list:
    """The vehicle effects (:data:`VEHICLE_EFFECTS`) among a gap stage's accepted effects, in their order, built
    for the parameter set ``p``. ``accepted``: records with ``effect`` (a name) and ``params`` (its physical
    parameters, as ``fmtvproc gap`` writes them in ``accepted.parquet``)."""
    out = []
    for a in accepted:
        name, q = a["effect"], a["params"]
        if name == "accessory":
            out.append(Accessory(float(q["power_kw"])))
        elif name == "payload":
            out.append(Payload(float(q["mass_kg"])))
        elif name == "speed_limiter":
            out.append(SpeedLimiter(float(q["limit_kph"])))
        elif name == "overrun_fuel_cutoff":
            out.append(OverrunFuelCutoff.at(float(q["min_rpm"]), float(q["delay_s"]), float(q["overrun_kgph"])))
        elif name == "tc_lockup":
            out.append(lockup_at(p, float(q["lockup_kph"])))
    return out


def apply_all(params: SimParams, effects) -> SimParams:
    """Apply effects in order; the names are recorded in the parameter set."""
    for effect in effects:
        params = effect.apply(params)
    names = tuple(name for effect in effects for name, cls in EFFECTS.items() if isinstance(effect, cls))
    return params.with_(effects=params.effects + names)


def parse_effect(name: str, node) -> object:
    """An effect from its ``[effects.<name>]`` table of a model config (a ``toml_node.Node``)."""
    from fmtvproc.config.track import load_track

    if name == "grade":
        track = load_track(node.string("track"), referenced_from=node.path)
        return Grade(track=track, start_lap_distance_m=node.number("start_lap_distance_m", min=0.0))
    if name == "head_wind":
        return HeadWind(speed_kph=node.number("speed_kph", min=-150.0, max=150.0))
    if name == "accessory":
        return Accessory(power_kw=node.number("power_kw", min=0.0, max=200.0))
    if name == "speed_limiter":
        return SpeedLimiter(limit_kph=node.number("limit_kph", positive=True),
                            band_kph=node.number("band_kph", positive=True, optional=True, default=2.0))
    if name == "fuel_meter_lag":
        return FuelMeterLag(time_constant_s=node.number("time_constant_s", min=0.0, max=60.0))
    if name == "payload":
        return Payload(mass_kg=node.number("mass_kg", min=-5000.0, max=50000.0))
    if name == "overrun_fuel_cutoff":
        return OverrunFuelCutoff(
            enabled=node.flag("enabled"),
            min_rpm=node.number("min_rpm", positive=True, optional=True, default=math.nan),
            delay_s=node.number("delay_s", min=0.0, max=60.0, optional=True, default=0.0),
            overrun_kgph=node.number("overrun_kgph", min=0.0, max=50.0, optional=True, default=math.nan))
    if name == "rr_warmup":
        return RollingResistanceWarmup(amplitude=node.number("amplitude", min=0.0, max=2.0),
                                       distance_constant_m=node.number("distance_constant_m", positive=True))
    if name == "load_dependent_shifts":
        return LoadDependentShifts(gain_kph=node.number("gain_kph", min=0.0, max=50.0))
    if name == "shift_inertia":
        return ShiftInertia(share=node.number("share", min=0.0, max=1.0))
    if name == "tc_lockup":
        speeds = node.numbers("lockup_kph")  # 0: always locked, negative: never
        return LockupSchedule(lockup_kph=tuple(float("inf") if v < 0 else v for v in speeds))
    node.error("", f"unknown effect '{name}'", hint=f"known effects: {', '.join(EFFECTS)}")
    return None
