"""Per-step traffic metrics shared by the env's episode statistics and the evaluation protocol."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["fuel_rate_mlps", "fuel_rate_scalar", "BRAKE_THRESHOLD_MPS2"]

# fuel model constants: a 1500 kg passenger car
MASS_KG, ROLLING, CDA_M2, AIR_KGPM3, G = 1500.0, 0.015, 0.7, 1.2, 9.81
IDLE_MLPS, ML_PER_KJ = 0.35, 0.11
BRAKE_THRESHOLD_MPS2 = 1.0  # a braking event: the AV's deceleration crosses this


@njit(cache=True, inline="always")
def fuel_rate_scalar(v, a):  # pragma: no cover - compiled
    """Fuel rate (mL/s) of one vehicle; see :func:`fuel_rate_mlps`."""
    power = MASS_KG * (a + G * ROLLING) * v + 0.5 * AIR_KGPM3 * CDA_M2 * v * v * v
    return IDLE_MLPS + ML_PER_KJ * max(power, 0.0) / 1000.0


def fuel_rate_mlps(speed_mps, accel_mps2):
    """Fuel rate (mL/s) = idle + ML_PER_KJ x max(P, 0) / 1000, with tractive power
    P = m (a + g C_r) v + rho_air C_d A v^3 / 2 (W). Constants: m = 1500 kg, C_r = 0.015,
    C_d A = 0.7 m^2, rho_air = 1.2 kg/m^3, idle 0.35 mL/s, 0.11 mL per kJ at the wheels (about
    30 % engine efficiency on 32 MJ/L gasoline). Braking recovers nothing (P clipped at 0)."""
    v = np.asarray(speed_mps, float)
    a = np.asarray(accel_mps2, float)
    power = MASS_KG * (a + G * ROLLING) * v + 0.5 * AIR_KGPM3 * CDA_M2 * v**3
    return IDLE_MLPS + ML_PER_KJ * np.maximum(power, 0.0) / 1000.0
