"""Physical and conversion constants, each with its source, in one place (docs/contract.md §7)."""

import math

#: [km/h per m/s] 3600 s/h over 1000 m/km.
KPH_PER_MPS = 3.6
#: [(kg/h)·s per g] a fuel rate in kg/h held for dt seconds is rate · dt / 3.6 grams (3600 s/h over 1000 g/kg).
KGPH_S_PER_G = 3.6
#: [km/h per mph] international mile, 1609.344 m exactly (NIST SP 811, B.8).
KPH_PER_MPH = 1.609344
#: [km per mile] international mile.
KM_PER_MI = 1.609344
#: [L per US gallon] 231 in³ exactly (NIST SP 811, B.8).
L_PER_US_GAL = 3.785411784
#: [N·m per lbf·ft] 0.3048 m × 4.4482216152605 N (NIST SP 811, B.8).
NM_PER_LBFT = 0.3048 * 4.4482216152605
#: [W per mechanical horsepower] 550 ft·lbf/s (NIST SP 811, B.8).
W_PER_HP = 550.0 * 0.3048 * 4.4482216152605
#: [m/s²] gravitational acceleration as the study uses it (study §4.2, D_g).
G_MPS2 = 9.81
#: [rpm·mm/(km/h)] N/V constant of study §7.3: engine rpm per km/h for unit overall ratio at 1 mm rolling radius,
#: 10⁶ / (60 · 2π) = 2652.5824 (the study's "unit conversion constants").
NV_CONSTANT = 1.0e6 / (120.0 * math.pi)
#: [J/(kg·K)] specific gas constant of dry air (ISO 2533).
R_DRY_AIR = 287.05
#: [degC] and [kPa] reference conditions of the J2263 correction factors as the study writes them (study §4.5).
REFERENCE_TEMP_C = 20.0
REFERENCE_BARO_KPA = 98.21
#: [K] offset between degC and K (ISO 80000-5).
KELVIN_OFFSET = 273.15
#: [K] the rounded offset that the study's aerodynamic correction K_a = (273 + T)/293 · 98.21/p is written with
#: (study §4.5); kept apart so that a stage reproducing the study says which one it uses.
STUDY_KELVIN_OFFSET = 273.0
