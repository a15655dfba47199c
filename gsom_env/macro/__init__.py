"""Macroscopic models on a ring: GSOM (rho, y = rho w conserved), ARZ and LWR, one solver."""

from .models import (
    ARZPressure,
    ARZPressureBounds,
    MacroModel,
    arz_model,
    calibrate_arz_pressure,
    fit_arz_pressure,
    gsom_model,
    lwr_model,
    tabulate,
)
from .solver import CFLViolation, GSOMSolver, MacroRun

__all__ = [
    "ARZPressure",
    "ARZPressureBounds",
    "CFLViolation",
    "GSOMSolver",
    "MacroModel",
    "MacroRun",
    "arz_model",
    "calibrate_arz_pressure",
    "fit_arz_pressure",
    "gsom_model",
    "lwr_model",
    "tabulate",
]
