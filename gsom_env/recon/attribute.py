"""The cell traffic attribute omega from driver attributes (paper Sec. 4.1, DESIGN 2.5).

For cell (j, i) with vehicle set N_ji (vehicles that spent time T_jik > 0 in it):

    omega_ji = mean_{k in N_ji} V_f,k
             + sum_k exp(-omega^L_k) (V_jik - V_desired_jik) / sum_k exp(-omega^L_k)

with V_jik = X_jik / T_jik (vehicle k's mean speed inside the cell) and
V_desired_jik = V_opt,k(1 / rho_ji - l_k) (what vehicle k would drive at the cell's mean gap).
omega is a speed (m/s): the population's free speed, shifted by how far the drivers are from
their own equilibrium, weighted towards the less stochastic drivers (small omega^L).

Edge cases (documented behaviour):

- a cell no vehicle visited has no omega: NaN;
- a cell so dense that 1 / rho - l_k < 0 (gap below zero on average) gives V_opt = 0 by the
  clipped OVM law, so V_desired = 0 there: the formula stays defined and counts the drivers'
  residual speed (``overfull`` marks such cells);
- vehicles whose attributes are unknown (NaN V_f or omega^L) are left out of both sums; their
  time still counts in rho. A cell whose vehicles are all unknown has NaN omega.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..micro.ovm import v_opt
from .edie import EdieCells

__all__ = ["DriverTable", "cell_omega", "CellOmega"]


@dataclass(frozen=True)
class DriverTable:
    """Attributes per vehicle code (aligned with ``EdieCells.per_vehicle.vehicle_ids``): free
    speed, jerk attribute, and the OVM s0, T, length of V_opt (all 1-D arrays)."""

    v_free_mps: np.ndarray
    omega_L: np.ndarray
    s0_m: np.ndarray
    time_gap_s: np.ndarray
    length_m: np.ndarray

    @classmethod
    def from_frame(cls, drivers, vehicle_ids) -> DriverTable:
        """From a drivers table (``gsom-env attributes`` columns) in the order of ``vehicle_ids``."""
        d = drivers.set_index("vehicle_id").reindex(list(vehicle_ids))
        length = d["length_m"].to_numpy(float) if "length_m" in d else np.full(len(d), 5.0)
        return cls(
            d["v_free_mps"].to_numpy(float),
            d["omega_L"].to_numpy(float),
            d["s0_m"].to_numpy(float),
            d["T_s"].to_numpy(float),
            np.where(np.isfinite(length), length, 5.0),
        )


@dataclass(frozen=True)
class CellOmega:
    """omega (n_t, n_x) in m/s, and ``overfull`` cells where 1 / rho < the mean length."""

    omega: np.ndarray
    overfull: np.ndarray
    n_attributed: np.ndarray


def cell_omega(cells: EdieCells, drivers: DriverTable) -> CellOmega:
    """omega of every cell of ``cells`` (which must carry ``per_vehicle``)."""
    pv = cells.per_vehicle
    if pv is None:
        raise ValueError("cell_omega needs the per-vehicle cell totals: reconstruct with per_vehicle=True")
    n_t, n_x = cells.grid.shape
    k = pv.vehicle
    n_codes = len(pv.vehicle_ids)
    for name in ("v_free_mps", "omega_L", "s0_m", "time_gap_s", "length_m"):
        a = getattr(drivers, name)
        if a.shape != (n_codes,):
            raise ValueError(f"DriverTable.{name} has shape {a.shape}, expected ({n_codes},) (one per vehicle)")
    vf, wl, s0, tg, ln = (getattr(drivers, n)[k] for n in ("v_free_mps", "omega_L", "s0_m", "time_gap_s", "length_m"))
    known = np.isfinite(vf) & np.isfinite(wl) & np.isfinite(s0) & np.isfinite(tg) & (tg > 0)
    cell = pv.t_index * n_x + pv.x_index
    rho = cells.density_vpm.ravel()[cell]
    with np.errstate(divide="ignore", invalid="ignore"):
        gap = 1.0 / rho - ln
        v_des = v_opt(gap, s0, tg, vf)
        v_k = pv.distance_m / pv.time_s
    w = np.where(known, np.exp(-np.where(known, wl, 0.0)), 0.0)
    size = n_t * n_x
    cnt = np.bincount(cell, weights=known.astype(float), minlength=size)
    sum_vf = np.bincount(cell, weights=np.where(known, vf, 0.0), minlength=size)
    sum_w = np.bincount(cell, weights=w, minlength=size)
    sum_dev = np.bincount(cell, weights=np.where(known, w * (v_k - v_des), 0.0), minlength=size)
    overfull_v = np.bincount(cell, weights=(known & (gap < 0)).astype(float), minlength=size) > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        omega = np.where(cnt > 0, sum_vf / np.where(cnt > 0, cnt, 1) + sum_dev / np.where(sum_w > 0, sum_w, 1), np.nan)
    return CellOmega(omega.reshape(n_t, n_x), overfull_v.reshape(n_t, n_x), cnt.reshape(n_t, n_x).astype(int))
