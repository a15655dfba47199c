"""Macroscopic models on a ring: GSOM (rho, y = rho w conserved), ARZ and LWR, one solver; ARZ
calibrated in its own sense (:mod:`.arz_calibration`); a multi-class LWR (:mod:`.multiclass`)."""

from .arz_calibration import ARZFit, fit_arz_by_simulation, fit_arz_fixed_effects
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
from .multiclass import MulticlassLWR, fit_multiclass_lwr, predict_multiclass_fields
from .solver import CFLViolation, GSOMSolver, MacroRun

__all__ = [
    "ARZFit",
    "ARZPressure",
    "ARZPressureBounds",
    "CFLViolation",
    "GSOMSolver",
    "MacroModel",
    "MacroRun",
    "arz_model",
    "MulticlassLWR",
    "calibrate_arz_pressure",
    "fit_arz_by_simulation",
    "fit_arz_fixed_effects",
    "fit_arz_pressure",
    "fit_multiclass_lwr",
    "gsom_model",
    "lwr_model",
    "predict_multiclass_fields",
    "tabulate",
]
