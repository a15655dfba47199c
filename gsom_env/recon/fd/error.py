"""The calibration error of an FD, E_FD (DESIGN 2.6), written once.

    E_FD = sqrt(mean(((V_hat - v) / v)^2)) x 100 %   over cells with v >= MIN_SPEED_FOR_ERROR_MPS

(slower cells would dominate a relative error; their count is reported by callers). The
compiled scalar form :func:`efd_accumulate` adds one cell to running sums (the streaming
reconstruction of the env scores cells as they complete); :func:`efd_sums` is the batched form
over arrays and :func:`efd_pct` turns sums into the percentage. :func:`speed_error_pct` and
:func:`fd_error_pct` are what scripts call; :func:`relative_l2_pct` is the norm-based
alternative that near-stopped cells cannot dominate.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "MIN_SPEED_FOR_ERROR_MPS",
    "efd_accumulate",
    "efd_sums",
    "efd_pct",
    "speed_error_pct",
    "fd_error_pct",
    "relative_l2_pct",
]

MIN_SPEED_FOR_ERROR_MPS = 0.5


@njit(cache=True, inline="always")
def efd_accumulate(v_hat, v, min_speed, sums, i):  # pragma: no cover - compiled
    """Add cell (v_hat, v) to ``sums[i]`` (squared relative error) and ``sums[i + 1]`` (count)."""
    if v >= min_speed:
        d = (v_hat - v) / v
        sums[i] += d * d
        sums[i + 1] += 1.0


@njit(cache=True)
def _efd_sums(v_hat, v, min_speed):  # pragma: no cover - compiled
    sums = np.zeros(2)
    for k in range(v.size):
        efd_accumulate(v_hat[k], v[k], min_speed, sums, 0)
    return sums


def efd_sums(v_hat, v, min_speed_mps: float = MIN_SPEED_FOR_ERROR_MPS) -> tuple[float, int]:
    """(sum of squared relative errors, cells scored) over arrays of predicted and measured speeds."""
    v_hat = np.ascontiguousarray(v_hat, dtype=np.float64).ravel()
    v = np.ascontiguousarray(v, dtype=np.float64).ravel()
    if v_hat.shape != v.shape:
        raise ValueError(f"predicted and measured speeds differ in size ({v_hat.size} vs {v.size})")
    s = _efd_sums(v_hat, v, float(min_speed_mps))
    return float(s[0]), int(s[1])


def efd_pct(sum_sq, count):
    """E_FD (%) from running sums; NaN where no cell was scored (arrays or scalars)."""
    sum_sq, count = np.asarray(sum_sq, dtype=np.float64), np.asarray(count, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(count > 0, np.sqrt(sum_sq / np.maximum(count, 1.0)) * 100.0, np.nan)
    return float(out) if out.ndim == 0 else out


def speed_error_pct(v_hat, v, *, min_speed_mps: float = MIN_SPEED_FOR_ERROR_MPS) -> float:
    """E_FD (%) of predicted speeds ``v_hat`` against measured ``v``."""
    return efd_pct(*efd_sums(v_hat, v, min_speed_mps))


def fd_error_pct(fd, rho, v, omega=None, *, min_speed_mps: float = MIN_SPEED_FOR_ERROR_MPS) -> tuple[float, int]:
    """E_FD (%) of ``fd`` on cells (rho, v, omega); returns (E_FD, cells scored)."""
    rho = np.asarray(rho, dtype=np.float64).ravel()
    v = np.asarray(v, dtype=np.float64).ravel()
    m = v >= min_speed_mps
    if not np.any(m):
        return float("nan"), 0
    om = None if omega is None else np.asarray(omega, dtype=np.float64).ravel()[m]
    s, n = efd_sums(fd(rho[m], om), v[m], min_speed_mps)
    return efd_pct(s, n), n


def relative_l2_pct(v_hat, v) -> float:
    """||v_hat - v|| / ||v|| x 100: a relative error that near-stopped cells cannot dominate."""
    v_hat, v = np.asarray(v_hat, float).ravel(), np.asarray(v, float).ravel()
    return float(np.linalg.norm(v_hat - v) / max(float(np.linalg.norm(v)), 1e-12) * 100.0)
