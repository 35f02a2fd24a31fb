"""Vehicle config: masses, tire, driveline ratios, road load, aero (study §3.1, §5.2.2, §6.1, §7.3)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from fmtvproc.config.registry import resolve
from fmtvproc.config.toml_node import Node


@dataclass(frozen=True)
class AxleLoads:
    """Static axle loads [kg] and the Figure 2 dimensions A, B [m] of one weight rating."""

    rating: str
    dim_a_m: float
    dim_b_m: float
    front_kg: float
    rear_kg: float
    total_kg: float


@dataclass(frozen=True, eq=False)
class VehicleConfig:
    """A vehicle. Masses [kg], inertia [kg·m²], radius [m]; road load F = f0 + f1·V + f2·V² with V [km/h]."""

    name: str
    description: str
    engine: str
    transmission: str
    shift_schedule: str
    test_mass_kg: float
    rotating_inertia_kgm2: float
    max_payload_kg: float
    rolling_radius_m: float
    tire: str
    axle_loads: tuple[AxleLoads, ...]
    final_drive_ratio: float
    wheel_end_ratio: float
    transfer_case_ratio: float
    rear_transfer_case_ratio: float
    front_torque_share: float
    transfer_case_efficiency: float
    axle_efficiency: float
    road_load_f0_n: float
    road_load_f1_n_per_kph: float
    road_load_f2_n_per_kph2: float
    max_speed_kph: float
    frontal_area_m2: float
    aero_yaw_coefficients: tuple[float, ...]  # a0..a4 of study §4.2, per deg^k
    provenance: MappingProxyType
    path: Path

    @property
    def effective_mass_kg(self) -> float:
        """M_e = M + I/R² [kg] (study §4.2), without engine and transmission inertia (study §5.2.2: 9099 kg)."""
        return self.test_mass_kg + self.rotating_inertia_kgm2 / self.rolling_radius_m**2

    @property
    def axle_ratio_overall(self) -> float:
        """Final drive × wheel end (the spec sheet's 7.8:1, study §5.2.2)."""
        return self.final_drive_ratio * self.wheel_end_ratio

    def overall_ratio(self, gear_ratio: float, axle_ratio_overall: float | None = None) -> float:
        """Engine-to-wheel ratio: gear × transfer case × rear transfer case × axle (study §7.3 R_TOTAL).

        ``axle_ratio_overall`` replaces final drive × wheel end, as the final drive of study §7.3 does."""
        axle = self.axle_ratio_overall if axle_ratio_overall is None else axle_ratio_overall
        return gear_ratio * self.transfer_case_ratio * self.rear_transfer_case_ratio * axle

    def road_load_n(self, speed_kph):
        """Road load [N] at speed [km/h] (study §6.1 coefficients)."""
        v = speed_kph
        return self.road_load_f0_n + self.road_load_f1_n_per_kph * v + self.road_load_f2_n_per_kph2 * v**2


def load_vehicle(ref: str | Path) -> VehicleConfig:
    path = resolve("vehicles", ref)
    root = Node.from_file(path)
    name = root.string("name")
    description = root.string("description")
    engine = root.string("engine")
    transmission = root.string("transmission")
    schedule = root.string("shift_schedule")

    mass = root.child("mass")
    test_mass = mass.number("test_mass_kg", positive=True)
    inertia = mass.number("rotating_inertia_kgm2", min=0.0)
    payload = mass.number("max_payload_kg", min=0.0)
    tire = root.child("tire")
    radius = tire.number("rolling_radius_m", min=0.1, max=2.0)
    designation = tire.string("designation", sourced=True)

    loads = []
    axle_node = root.child("axle_loads")
    for rating in axle_node.data_keys():
        node = axle_node.child(rating)
        front = node.number("front_kg", positive=True)
        rear = node.number("rear_kg", positive=True)
        total = node.number("total_kg", positive=True)
        # the study's own CLUB row is 5302 + 2903 = 8205 against a printed 8206: allow its 1 kg rounding
        if abs(front + rear - total) > 1.0:
            node.error("total_kg", f"{total} kg is not front {front} + rear {rear} kg")
        loads.append(AxleLoads(rating=rating, dim_a_m=node.number("dim_a_m", positive=True),
                               dim_b_m=node.number("dim_b_m", positive=True), front_kg=front, rear_kg=rear,
                               total_kg=total))

    dl = root.child("driveline")
    ratios = {k: dl.number(k, positive=True) for k in ("final_drive_ratio", "wheel_end_ratio", "transfer_case_ratio",
                                                        "rear_transfer_case_ratio")}
    split = dl.number("front_torque_share", min=0.0, max=1.0)
    tc_eff = dl.number("transfer_case_efficiency", positive=True, max=1.0)
    axle_eff = dl.number("axle_efficiency", positive=True, max=1.0)

    rl = root.child("road_load")
    f0 = rl.number("f0_n", min=0.0)
    f1 = rl.number("f1_n_per_kph")
    f2 = rl.number("f2_n_per_kph2", min=0.0)
    max_speed = root.child("speed").number("max_speed_kph", positive=True)
    aero = root.child("aero")
    area = aero.number("frontal_area_m2", positive=True)
    yaw = aero.numbers("yaw_coefficients", length=5)
    if yaw[0] <= 0:
        aero.error("yaw_coefficients", f"a0 (drag coefficient at zero yaw) must be positive, got {yaw[0]}")
    root.finish()
    return VehicleConfig(
        name=name, description=description, engine=engine, transmission=transmission, shift_schedule=schedule,
        test_mass_kg=test_mass, rotating_inertia_kgm2=inertia, max_payload_kg=payload, rolling_radius_m=radius,
        tire=designation, axle_loads=tuple(loads), **ratios, front_torque_share=split,
        transfer_case_efficiency=tc_eff, axle_efficiency=axle_eff, road_load_f0_n=f0, road_load_f1_n_per_kph=f1,
        road_load_f2_n_per_kph2=f2, max_speed_kph=max_speed, frontal_area_m2=area, aero_yaw_coefficients=yaw,
        provenance=MappingProxyType(root.provenance), path=path)
