"""Fundamental diagrams V(rho, omega): analytic (:mod:`.analytic`), the physics-constrained neural
FD (:mod:`.neural`), their files (:mod:`.io`) and the calibration error E_FD (:mod:`.error`).

Common interface of every FD: ``fd(rho_vpm, omega=None) -> speed_mps`` on numpy arrays,
``fd.flow(rho, omega)``, ``fd.inputs`` (1 or 2), ``fd.rho_max_vpm``, ``fd.omega_range``.
"""

from .analytic import ANALYTIC_KINDS, GreenshieldsFD, OVMEquilibriumFD, ScaledFD, TriangularFD, analytic_from_spec
from .error import (
    MIN_SPEED_FOR_ERROR_MPS,
    efd_accumulate,
    efd_pct,
    efd_sums,
    fd_error_pct,
    relative_l2_pct,
    speed_error_pct,
)
from .io import load, save_analytic
from .neural import (
    FitReport,
    NeuralFD,
    NeuralFDConfig,
    constraint_check,
    constraint_penalties,
    fit_neural_fd,
    mlp,
    validate_fd_data,
)

__all__ = [
    "GreenshieldsFD",
    "TriangularFD",
    "OVMEquilibriumFD",
    "ScaledFD",
    "NeuralFD",
    "NeuralFDConfig",
    "FitReport",
    "fit_neural_fd",
    "fd_error_pct",
    "constraint_check",
    "load",
    "save_analytic",
    "validate_fd_data",
    "MIN_SPEED_FOR_ERROR_MPS",
    "relative_l2_pct",
    "constraint_penalties",
    "speed_error_pct",
    "efd_sums",
    "efd_pct",
    "efd_accumulate",
    "mlp",
    "analytic_from_spec",
    "ANALYTIC_KINDS",
]
