"""The analysis model from a campaign's fitted parameters, and draws of their uncertainty.

The parameter stages write (docs/contract.md §1, ``build/<campaign>/params/``): the still-air road load at standard
conditions (``roadload.parquet``, coastdown stage, the row marked ``selected``), the fuel map (``bsfc_map.parquet``
with its regression in ``bsfc_fit.parquet``, bsfc stage) and the measured shift schedule
(``shift_schedule.parquet``, shifts stage), and the torque converter's curve (``converter.parquet``, converter
stage, where it ran). ``CampaignParams.apply`` puts the road load, the map with the engine's standing idle speed
(bsfc stage) and, on the gearbox they were measured on, the converter and the shift timing (delay and duration,
shifts stage) into a model's parameter set in place of the configs' values; ``measured_schedule`` gives the
schedule. A campaign correlated by
the gap stage (``build/<campaign>/gap/accepted.parquet``) also carries the truck's own effects the gap accepted
(accessory, payload, speed limiter, fuel cut-off, lock-up: ``effects.VEHICLE_EFFECTS``); ``CampaignParams.apply``
adds them after the road load and the map.

Uncertainty (``CampaignParams.draw``), for paired comparisons (the same draw for every variant):

- road load: (A, B, C, a0) from a normal law with the coastdown fit's standard errors and correlations (HAC,
  coastdown stage); f0 = A, f1 = B, the mechanical f2 = C, the aerodynamic f2 scaled with a0;
- fuel map: the regression's scaled coefficients from a normal law with their Newey-West covariance (bsfc
  stage); the change of the polynomial is added at every fitted node, carried to the idle and extrapolated nodes
  of a speed row from its nearest fitted node (they are built from those nodes), never to the overrun edge;
  the map is then kept >= 0 and non-decreasing in torque as the bsfc stage keeps it;
- what the model assumes and the campaign does not measure (the converter, an AMT's shift and launch, the gearbox
  efficiencies: ``fmtvproc.sim.assumptions``), per gearbox, applied after the campaign's parameters (the
  converter's spread on the converter stage's curve where it ran, from its standard errors).

Pure computation: ``fmtvproc.fitted_io`` reads these objects from the stage artifacts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fmtvproc.config.fuel_map import FuelMap
from fmtvproc.sim import assumptions as A
from fmtvproc.sim import effects as E
from fmtvproc.sim.params import SimParams, idle_set_point_rpm

#: the road-load terms whose standard errors and correlations the coastdown stage gives
RL_TERMS = ("A", "B", "C", "a0")


@dataclass(frozen=True, eq=False)
class RoadLoad:
    """Still-air road load at standard conditions: f0 [N], f1 [N/(km/h)], f2 split into a mechanical and an
    aerodynamic part [N/(km/h)²]; ``mean``/``cov`` of (A [N], B [N/(km/h)], C [N/(km/h)²], a0 [-])."""

    f0_n: float
    f1_n_per_kph: float
    f2_mech_n_per_kph2: float
    f2_aero_n_per_kph2: float
    mean: np.ndarray
    cov: np.ndarray

    def apply(self, p: SimParams) -> SimParams:
        return p.with_(road_load_f0_n=self.f0_n, road_load_f1_n_per_kph=self.f1_n_per_kph,
                       road_load_f2_mech_n_per_kph2=self.f2_mech_n_per_kph2,
                       road_load_f2_aero_n_per_kph2=self.f2_aero_n_per_kph2)

    def drawn(self, rng: np.random.Generator) -> RoadLoad:
        a, b, c, a0 = rng.multivariate_normal(self.mean, self.cov)
        aero = self.f2_aero_n_per_kph2 * a0 / self.mean[3]
        return RoadLoad(f0_n=a, f1_n_per_kph=b, f2_mech_n_per_kph2=c, f2_aero_n_per_kph2=aero, mean=self.mean,
                        cov=self.cov)


@dataclass(frozen=True, eq=False)
class FittedMap:
    """The bsfc stage's map with what is needed to draw it: the regressors at every node (``design``), which
    node takes the change of which fitted node (``carry``, -1: none) and the coefficients' covariance."""

    fuel_map: FuelMap
    coef_scaled: np.ndarray
    cov_scaled: np.ndarray
    design: np.ndarray  # (nodes, 9)
    carry: np.ndarray  # (speeds, torques) -> flat index of the fitted node whose change a node takes, or -1
    # the engine's standing idle [rpm] and its brake torque there [N·m] (NaN: not read; the model keeps its own)
    idle_speed_rpm: float = math.nan
    idle_torque_nm: float = math.nan

    def apply(self, p: SimParams, fuel_kgph: np.ndarray | None = None) -> SimParams:
        """The map (or a draw's) and the idle governor's set speed at which the model stands where the truck
        stood (``idle_set_point_rpm`` on the model's own full-load and friction curves)."""
        m = self.fuel_map
        p = p.with_(fuel_speed_rpm=np.asarray(m.speed_rpm, float), fuel_torque_nm=np.asarray(m.torque_nm, float),
                    fuel_kgph=np.ascontiguousarray(m.fuel_kgph if fuel_kgph is None else fuel_kgph, dtype=float))
        if not (math.isfinite(self.idle_speed_rpm) and math.isfinite(self.idle_torque_nm)):
            return p
        return p.with_(idle_speed_rpm=idle_set_point_rpm(p, self.idle_speed_rpm, self.idle_torque_nm))

    def drawn_fuel_kgph(self, rng: np.random.Generator) -> np.ndarray:
        delta_coef = rng.multivariate_normal(np.zeros(self.coef_scaled.size), self.cov_scaled)
        node_delta = self.design @ delta_coef
        shape = self.carry.shape
        delta = np.where(self.carry >= 0, node_delta[np.maximum(self.carry, 0).ravel()].reshape(shape), 0.0)
        fuel = np.maximum(np.asarray(self.fuel_map.fuel_kgph) + delta, 0.0)
        return np.maximum.accumulate(fuel, axis=1)


@dataclass(frozen=True, eq=False)
class FittedConverter:
    """The converter stage's curve (``params/converter.parquet``) for the gearbox it was measured on: K and TR at
    each speed ratio as the model takes them (fitted where the data cover them, the configs' shape beyond)."""

    transmission: str
    sr: np.ndarray
    torque_ratio: np.ndarray
    k_factor_rpm_per_sqrt_nm: np.ndarray
    covered: np.ndarray
    # relative standard errors of K and of TR - 1 over the covered speed ratios (NaN: the file has none)
    k_rel_sd: float = math.nan
    multiplication_rel_sd: float = math.nan

    def apply(self, p: SimParams, transmission: str) -> SimParams:
        """``p`` with this curve when its gearbox is the one measured; other gearboxes keep their own."""
        if transmission != self.transmission:
            return p
        return p.with_(tc_speed_ratio=np.asarray(self.sr, float), tc_torque_ratio=np.asarray(self.torque_ratio, float),
                       tc_capacity_factor=np.asarray(self.k_factor_rpm_per_sqrt_nm, float))


@dataclass(frozen=True)
class FittedShiftTiming:
    """The shifts stage's timing of the gearbox it was measured on: how long it shifts after passing its schedule's
    speed, and how long a shift takes [s]."""

    transmission: str
    delay_s: float
    duration_s: float

    def apply(self, p: SimParams, transmission: str) -> SimParams:
        if transmission != self.transmission:
            return p
        return p.with_(shift_delay_s=self.delay_s, shift_duration_s=self.duration_s)


@dataclass(frozen=True, eq=False)
class Draw:
    """One joint draw of the fitted parameters' uncertainty (module docstring)."""

    road_load: RoadLoad
    fuel_kgph: np.ndarray
    assumptions: A.AssumptionDraw

    def apply(self, p: SimParams, campaign: CampaignParams, transmission: str) -> SimParams:
        """``campaign.apply`` with this draw's road load and map on a model's own parameters ``p`` (the payload's
        tyre load scales the drawn road load), then this draw's assumptions for the gearbox."""
        p = campaign.apply(p, transmission=transmission, road_load=self.road_load, fuel_kgph=self.fuel_kgph)
        return self.assumptions.apply(p, transmission)


@dataclass(frozen=True, eq=False)
class CampaignParams:
    """A campaign's fitted road load and fuel map, the gap stage's accepted vehicle effects (``correlated``:
    records ``{"effect", "params"}``, empty when the model is not correlated), and the files they came from."""

    road_load: RoadLoad
    fitted_map: FittedMap
    sources: tuple[Path, ...]
    correlated: tuple = ()
    converter: FittedConverter | None = None
    shift_timing: FittedShiftTiming | None = None

    def apply(self, p: SimParams, *, transmission: str, road_load: RoadLoad | None = None,
              fuel_kgph: np.ndarray | None = None) -> SimParams:
        """A model's own parameters (of the gearbox ``transmission``) with the fitted road load and map (or a
        draw's) and the engine's idle speed, the fitted converter and shift timing where they are that gearbox's,
        then the vehicle effects."""
        p = self.fitted_map.apply((road_load or self.road_load).apply(p), fuel_kgph)
        if self.converter is not None:
            p = self.converter.apply(p, transmission)
        if self.shift_timing is not None:
            p = self.shift_timing.apply(p, transmission)
        return E.apply_all(p, E.vehicle_effects(self.correlated, p)) if self.correlated else p

    def correlated_by(self, accepted, source: Path) -> CampaignParams:
        """These parameters with the vehicle effects among a gap stage's ``accepted`` records."""
        mine = tuple({"effect": a["effect"], "params": dict(a["params"])} for a in accepted
                     if a["effect"] in E.VEHICLE_EFFECTS)
        return replace(self, correlated=mine, sources=(*self.sources, source))

    def spreads(self) -> A.Spreads:
        """The assumptions' spreads, the converter's from the converter stage's fit where it has them."""
        c = self.converter
        fitted = {} if c is None or not (math.isfinite(c.k_rel_sd) and math.isfinite(c.multiplication_rel_sd)) \
            else {c.transmission: (c.k_rel_sd, c.multiplication_rel_sd)}
        return A.Spreads(fitted)

    def draw(self, rng: np.random.Generator, transmissions: list[str]) -> Draw:
        return Draw(road_load=self.road_load.drawn(rng), fuel_kgph=self.fitted_map.drawn_fuel_kgph(rng),
                    assumptions=A.draw(rng, transmissions, self.spreads()))
