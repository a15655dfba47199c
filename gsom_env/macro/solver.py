"""Finite-volume solver of GSOM on a ring (periodic grid), one compiled loop over time steps.

    d_t rho + d_x (rho V) = 0,    d_t y + d_x (y V) = 0,    y = rho w,  V = V(rho, w)

Cells i = 0..N-1 of width dx; interface i + 1/2 lies between cells i and i + 1 (N - 1 and 0
wrap). Each step:

1. w = y / rho where rho > ``vacuum_vpm`` (elsewhere the cell keeps its last w);
2. dt = cfl dx / max_i max(|V|, |dQ/drho|) from the actual states (or the fixed ``dt_s``, which
   raises :class:`CFLViolation` if it breaks dt max speed <= dx), shortened to land exactly
   on the next output time;
3. F, G at every interface (``gsom_env.macro.flux``), then
   rho -= dt / dx (F_{i+1/2} - F_{i-1/2}), y -= dt / dx (G_{i+1/2} - G_{i-1/2}),
   in one pass over the cells (each interface flux from the old states).

With Godunov fluxes and cfl <= 1, rho stays >= 0, N = sum rho dx and I = sum y dx are conserved
to round-off (the update telescopes), and each new w is a convex combination of old neighbour
values (stays in its initial range). Outputs: the state at each requested time, and the time
averages of rho and of q = rho V(rho, w) over each interval between output times (to compare
with Edie cells, which are averages over their duration).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .fd_kernels import TABLE, a_dq, a_speed, t_dq, t_speed
from .flux import FLUXES, GODUNOV, godunov_flux_a, godunov_flux_t, interface_flux
from .models import MacroModel

__all__ = ["CFLViolation", "MacroRun", "GSOMSolver"]


class CFLViolation(ValueError):
    """A fixed time step larger than the CFL limit dx / max characteristic speed."""


@njit(cache=True, error_model="numpy")
def _run(
    rho, y, w, dx, t0, stops, cfl, dt_fixed, flux_kind, kind, p, vacuum, acc_rho, acc_q, snap_rho, snap_y, max_steps
):  # pragma: no cover - compiled
    n = rho.size
    F = np.empty(n)
    G = np.empty(n)
    v = np.empty(n)
    t = t0
    s = 0
    steps = 0
    dt_cfl = np.inf
    table = kind == TABLE
    a, b, c = p[0], p[1], p[2]
    while s < stops.size and steps < max_steps:
        amax = 0.0
        for i in range(n):
            if rho[i] > vacuum:
                w[i] = y[i] / rho[i]
            if table:
                vi = t_speed(p, rho[i], w[i])
                am = max(vi, abs(t_dq(p, rho[i], w[i])))
            else:
                vi = a_speed(kind, a, b, c, rho[i], w[i])
                am = max(vi, abs(a_dq(kind, a, b, c, rho[i], w[i])))
            v[i] = vi
            if am > amax:
                amax = am
        dt_cfl = cfl * dx / amax if amax > 0.0 else np.inf
        if dt_fixed > 0.0:
            if amax > 0.0 and dt_fixed * amax > dx * (1.0 + 1e-12):
                return -(steps + 1), dx / amax
            dt = dt_fixed
        else:
            dt = dt_cfl
        hit = False
        if t + dt >= stops[s] * (1.0 - 1e-15):
            dt = stops[s] - t
            hit = True
        if dt > 0.0:
            for i in range(n):
                j = i + 1 if i + 1 < n else 0
                if flux_kind == GODUNOV:
                    if table:
                        F[i], G[i] = godunov_flux_t(p, rho[i], w[i], v[j])
                    else:
                        F[i], G[i] = godunov_flux_a(kind, a, b, c, rho[i], w[i], v[j])
                else:
                    F[i], G[i] = interface_flux(flux_kind, kind, p, rho[i], w[i], rho[j], w[j])
            r = dt / dx
            fl = F[n - 1]
            gl = G[n - 1]
            for i in range(n):
                acc_rho[s, i] += rho[i] * dt
                acc_q[s, i] += rho[i] * v[i] * dt
                fi = F[i]
                gi = G[i]
                rho[i] -= r * (fi - fl)
                y[i] -= r * (gi - gl)
                fl = fi
                gl = gi
            t += dt
            steps += 1
        if hit:
            t = stops[s]
            for i in range(n):
                snap_rho[s, i] = rho[i]
                snap_y[s, i] = y[i]
            s += 1
    return steps, dt_cfl


@dataclass(frozen=True)
class MacroRun:
    """Solver output. ``times_s`` (S,), snapshots ``rho_vpm``/``y`` (S, N) at those times,
    interval averages ``mean_rho_vpm``/``mean_flow_vps`` (S, N) over [t_{s-1}, t_s]."""

    times_s: np.ndarray
    rho_vpm: np.ndarray
    y: np.ndarray
    mean_rho_vpm: np.ndarray
    mean_flow_vps: np.ndarray
    steps: int
    dx_m: float

    @property
    def omega(self) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.rho_vpm > 0, self.y / np.where(self.rho_vpm > 0, self.rho_vpm, 1.0), np.nan)

    @property
    def mean_speed_mps(self) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(
                self.mean_rho_vpm > 0,
                self.mean_flow_vps / np.where(self.mean_rho_vpm > 0, self.mean_rho_vpm, 1.0),
                np.nan,
            )


class GSOMSolver:
    """Periodic-grid GSOM solver for one model (ARZ and LWR are GSOM with their own V).

    Args:
        model: the :class:`~gsom_env.macro.models.MacroModel` (its FD).
        dx_m: cell width (m).
        flux: ``godunov`` (default), ``hll`` or ``rusanov``.
        cfl: Courant number for the adaptive step (<= 1).
        vacuum_vpm: below this density a cell keeps its previous w.
    """

    def __init__(
        self, model: MacroModel, dx_m: float, *, flux: str = "godunov", cfl: float = 0.9, vacuum_vpm: float = 1e-9
    ):
        if flux not in FLUXES:
            raise ValueError(f"unknown flux {flux!r}; use one of {list(FLUXES)}")
        if not 0 < cfl <= 1:
            raise ValueError(f"cfl must be in (0, 1], got {cfl}")
        if not dx_m > 0:
            raise ValueError(f"dx_m must be > 0, got {dx_m}")
        self.model, self.dx_m, self.flux, self.cfl, self.vacuum_vpm = model, float(dx_m), flux, float(cfl), vacuum_vpm

    def run(
        self, rho0_vpm, omega0, times_s, *, t0_s: float = 0.0, dt_s: float | None = None, max_steps: int = 100_000_000
    ) -> MacroRun:
        """Integrate from ``t0_s`` through the increasing output ``times_s``.

        ``omega0`` is clipped to the model's omega range (the range its FD was fitted on).
        """
        rho = np.array(rho0_vpm, dtype=np.float64, copy=True).ravel()
        w = np.array(np.broadcast_to(np.asarray(omega0, dtype=np.float64), rho.shape), copy=True).ravel()
        if not np.all(np.isfinite(rho)) or np.any(rho < 0):
            raise ValueError("initial density must be finite and >= 0")
        if not np.all(np.isfinite(w)):
            raise ValueError("initial omega must be finite in every cell; fill empty cells first")
        m = self.model
        w = np.clip(w, *m.w_range)
        y = rho * w
        stops = np.asarray(times_s, dtype=np.float64).ravel()
        if stops.size == 0 or np.any(np.diff(stops) <= 0) or stops[0] <= t0_s:
            raise ValueError("times_s must be increasing and after t0_s")
        if dt_s is not None and not dt_s > 0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        S, N = stops.size, rho.size
        acc_rho, acc_q = np.zeros((S, N)), np.zeros((S, N))
        snap_rho, snap_y = np.empty((S, N)), np.empty((S, N))
        steps, dt_info = _run(
            rho,
            y,
            w,
            self.dx_m,
            float(t0_s),
            stops,
            self.cfl,
            float(dt_s or 0.0),
            FLUXES[self.flux],
            m.kind,
            m.params,
            self.vacuum_vpm,
            acc_rho,
            acc_q,
            snap_rho,
            snap_y,
            int(max_steps),
        )
        if steps < 0:
            raise CFLViolation(
                f"dt_s={dt_s} s breaks the CFL condition at step {-steps}: the largest characteristic speed allows "
                f"at most dt = dx / max speed = {dt_info:.6g} s on dx = {self.dx_m} m; use a smaller dt_s or let the "
                "solver choose (dt_s=None)"
            )
        spans = np.diff(np.concatenate([[t0_s], stops]))
        return MacroRun(
            stops, snap_rho, snap_y, acc_rho / spans[:, None], acc_q / spans[:, None], int(steps), self.dx_m
        )
