"""How far a fundamental-diagram scatter is from a single curve q(rho).

``fd_spread`` is the measure used for the Appendix C finding (homogeneous traffic lies near one
curve, heterogeneous traffic spreads) and for the environments' heterogeneity metrics:

1. bin the cells by density in bins of fixed width ``bin_width_vpm`` (veh/m);
2. the reference curve is the piecewise-linear interpolation through the (median density,
   median flow) of each bin: a single-valued q(rho) that assumes no shape (triangular,
   concave or otherwise);
3. spread = median over cells of |q - q_curve(rho)|, in the flow unit of the input.

Median statistics keep a few transitional cells from dominating. Fixed-width (not
equal-count) bins make the curve equally flexible across datasets with different density
ranges.
"""

from __future__ import annotations

import numpy as np

__all__ = ["fd_curve", "fd_spread", "equilibrium_flow_vps"]


def fd_curve(density, flow, bin_width: float):
    """Binned-median curve: returns (rho_nodes, q_nodes), sorted by density."""
    rho = np.asarray(density, dtype=np.float64).ravel()
    q = np.asarray(flow, dtype=np.float64).ravel()
    ok = np.isfinite(rho) & np.isfinite(q)
    rho, q = rho[ok], q[ok]
    if rho.size == 0:
        raise ValueError("fd_curve: no finite (density, flow) pairs")
    if not bin_width > 0:
        raise ValueError(f"bin_width must be > 0, got {bin_width}")
    b = np.floor(rho / bin_width).astype(np.int64)
    order = np.argsort(b, kind="stable")
    b, rho, q = b[order], rho[order], q[order]
    cuts = np.flatnonzero(np.diff(b)) + 1
    rho_nodes = np.array([np.median(part) for part in np.split(rho, cuts)])
    q_nodes = np.array([np.median(part) for part in np.split(q, cuts)])
    return rho_nodes, q_nodes


def fd_spread(density, flow, bin_width: float) -> float:
    """Median |q - q_curve(rho)| about the binned-median curve (unit of ``flow``); NaN if empty."""
    rho = np.asarray(density, dtype=np.float64).ravel()
    q = np.asarray(flow, dtype=np.float64).ravel()
    ok = np.isfinite(rho) & np.isfinite(q)
    if not np.any(ok):
        return float("nan")
    rho_nodes, q_nodes = fd_curve(rho[ok], q[ok], bin_width)
    return float(np.median(np.abs(q[ok] - np.interp(rho[ok], rho_nodes, q_nodes))))


def equilibrium_flow_vps(density_vpm, s0_m: float, time_gap_s: float, v_free_mps: float, length_m: float = 5.0):
    """OVM equilibrium flow q(rho) = rho V_opt(1/rho - l) for one vehicle type (veh/s)."""
    from ..micro.ovm import density_speed

    rho = np.asarray(density_vpm, dtype=np.float64)
    return rho * density_speed(rho, s0_m, time_gap_s, v_free_mps, length_m)
