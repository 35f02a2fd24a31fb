"""Write configs/fuel_maps/cat_c7_willans.toml: the ASSUMED default C7 fuel-rate map from a Willans-line model.

The study's own map (§4.4 Figure 12) is not recoverable: its Appendix 1 regression prints the N·Trq², N²·Trq and
N²·Trq² coefficients as 0.000000. This map is therefore assumed, with every parameter stated in the file:

    fuel_kgph = 3600 · (P_brake_kw + P_friction_kw) / (eta_ind(N) · LHV_kj_per_kg),   P_kw = T_nm · N_rpm · π/30 / 1000
    eta_ind(N) = 0.46 − 0.03 · ((N − 1300)/1000)²

with the friction torque of configs/engines/cat_c7.toml [friction] (linear in speed) and the LHV of
configs/fuels/df2.toml. Usage: ``python pipelines/make_fuel_map.py [OUT.toml]``; the output is deterministic.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from fmtvproc import config

ENGINE, FUEL, NAME = "cat_c7", "df2", "cat_c7_willans"
ETA_PEAK, ETA_CURVATURE, ETA_PEAK_SPEED_RPM, ETA_SPEED_SCALE_RPM = 0.46, 0.03, 1300.0, 1000.0  # assumed
SPEED_RPM = np.arange(600.0, 2600.0 + 1, 100.0)
TORQUE_NM = np.arange(0.0, 1300.0 + 1, 50.0)
DECIMALS = 3


def eta_indicated(speed_rpm):
    """Indicated efficiency [-] at engine speed [rpm]: 0.46 − 0.03·((N − 1300)/1000)² (assumed)."""
    x = (np.asarray(speed_rpm, dtype=float) - ETA_PEAK_SPEED_RPM) / ETA_SPEED_SCALE_RPM
    return ETA_PEAK - ETA_CURVATURE * x**2


def willans_fuel_kgph(speed_rpm, torque_nm, engine, fuel):
    """Fuel rate [kg/h] at engine speed [rpm] and brake torque [N·m]: (brake + friction power) / (eta_ind · LHV)."""
    speed = np.asarray(speed_rpm, dtype=float)
    power_kw = (np.asarray(torque_nm, dtype=float) + engine.friction_torque_at(speed)) * speed * np.pi / 30.0 / 1e3
    return 3600.0 * power_kw / (eta_indicated(speed) * fuel.lower_heating_value_mj_per_kg * 1e3)


def render(engine, fuel) -> str:
    """The TOML text of the map (deterministic: the same configs give the same bytes)."""
    n, t = np.meshgrid(SPEED_RPM, TORQUE_NM, indexing="ij")
    grid = np.round(willans_fuel_kgph(n, t, engine, fuel), DECIMALS)
    lhv = fuel.lower_heating_value_mj_per_kg
    formula = (f"fuel_kgph = 3600 (P_b + P_f) / (eta_ind LHV) with P = T N pi/30 [kW], friction torque T_f(N) of "
               f"engines/{engine.name}.toml [friction] (linear in speed, held at its ends), eta_ind(N) = "
               f"{ETA_PEAK:g} - {ETA_CURVATURE:g} ((N - {ETA_PEAK_SPEED_RPM:g})/{ETA_SPEED_SCALE_RPM:g})^2, "
               f"LHV = {lhv:g} MJ/kg (fuels/{fuel.name}.toml)")
    assumed = (f"Willans-line model, not the study's map (study Appendix 1 prints the N*Trq^2, N^2*Trq and "
               f"N^2*Trq^2 coefficients as 0.000000, so Figure 12 cannot be rebuilt): {formula}; the peak "
               f"indicated efficiency {ETA_PEAK:g} at {ETA_PEAK_SPEED_RPM:g} rpm and its fall-off "
               f"{ETA_CURVATURE:g} are assumed for a 2008 HD diesel; rounded to 0.001 kg/h; written by "
               f"pipelines/make_fuel_map.py")
    width = max(len(f"{v:.{DECIMALS}f}") for v in grid.ravel())
    rows = [f"  [{', '.join(f'{v:{width}.{DECIMALS}f}' for v in row)}],  # {s:.0f} rpm"
            for s, row in zip(SPEED_RPM, grid, strict=True)]
    lines = [
        f"# ASSUMED fuel-rate map of the {engine.description}: written by pipelines/make_fuel_map.py, do not edit.",
        "# The study's map (§4.4 Figure 12) is not recoverable from its printed Appendix 1 regression. Willans line:",
        "#   fuel_kgph = 3600 (P_b + P_f) / (eta_ind(N) LHV),  P = T N pi/30 / 1000 [kW]",
        f"#   P_f from the friction torque of configs/engines/{engine.name}.toml [friction], linear in speed",
        f"#   eta_ind(N) = {ETA_PEAK:g} - {ETA_CURVATURE:g} ((N - {ETA_PEAK_SPEED_RPM:g})/{ETA_SPEED_SCALE_RPM:g})^2"
        "  (assumed)",
        f"#   LHV = {lhv:g} MJ/kg (configs/fuels/{fuel.name}.toml)",
        "# Torques beyond the full-load curve are included: the simulator limits torque itself.",
        f'name = "{NAME}"',
        f'description = "{engine.description}: Willans-line fuel map (assumed)"',
        "",
        "[grid]",
        f'assumed = "{assumed}"',
        f"speed_rpm = [{', '.join(f'{v:.0f}' for v in SPEED_RPM)}]",
        f"torque_nm = [{', '.join(f'{v:.0f}' for v in TORQUE_NM)}]",
        "# fuel rate [kg/h], one row per speed_rpm, one column per torque_nm",
        "fuel_kgph = [",
        *rows,
        "]",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str]) -> int:
    out = Path(argv[0]) if argv else config.configs_root() / "fuel_maps" / f"{NAME}.toml"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(render(config.load_engine(ENGINE), config.load_fuel(FUEL)), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
