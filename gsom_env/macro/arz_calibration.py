"""ARZ calibrated in its own sense: w = v + p(rho) is constant along each trajectory.

ARZ (DESIGN 2.4 with V = w - p(rho)) carries a family of equilibrium curves v = w - p(rho), one
per value of the Lagrangian attribute w, which each vehicle keeps. Fitting p as one equilibrium
curve through all cells (:func:`gsom_env.macro.models.fit_arz_pressure`) treats every vehicle as
having the same w; the data then say little about p on a ring (a narrow density band) and the
fit ends on a bound. Here the pressure is identified from the dynamics instead:

**Fixed effects** (:func:`fit_arz_fixed_effects`). Every vehicle k has its own w_k; its speed in
cell c is v_kc = w_k - p(rho_c) + e_kc, with p(rho) = c (rho / rho_ref)^gamma (c >= 0 in m/s,
gamma > 0; rho_ref the densest training cell). For a fixed gamma the model is linear in c and
the w_k; eliminating the w_k (within-vehicle demeaning, weighted by the time T_kc the vehicle
spent in the cell) leaves

    c(gamma) = - sum T v~ r~ / sum T r~^2,   r = (rho / rho_ref)^gamma,   ~ = minus the vehicle's mean,
    RSS(gamma) = sum T (v~ + c r~)^2,        w_k = mean_k(v + c r),

so only the *changes* of a vehicle's speed with the density around it identify p, never the
differences between vehicles (which the w_k absorb). gamma is profiled over
``gamma_bounds`` (a log-spaced grid, refined by a bounded scalar search); the fit with c = 0 (no
pressure) is the lower bound of c. Reported: the fit, the bounds that bind, the fit over the
wider ``wide_gamma`` range ("unbounded") with its residual, the within-vehicle share of speed
variance explained, the slope p'(rho) at the mean density, and the *admissible* sets: every
gamma in the bounds (and in the wide range) whose RSS is within ``admissible_tol`` of the best
there (the pressures the data cannot tell apart).

**Simulation error** (:func:`fit_arz_by_simulation`). Label-free (no vehicle identities): choose
(c, gamma) so that ARZ run from the first row of each training field predicts that field's later
rows best (the caller's objective; the Sec. 3 protocol uses the mean of the density, speed and
flow E_Y of :mod:`.metrics`), on a coarse grid then by Nelder-Mead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .models import ARZPressure

__all__ = ["ARZFit", "arz_pressure_from", "fit_arz_by_simulation", "fit_arz_fixed_effects", "within_vehicle_profile"]


@dataclass(frozen=True)
class ARZFit:
    """A calibrated ARZ: the pressure, the per-vehicle w (by vehicle code; NaN where unseen), the w
    range of the training cells and the report."""

    pressure: ARZPressure
    w_per_vehicle: np.ndarray
    w_range: tuple[float, float]
    report: dict


def arz_pressure_from(c_mps: float, gamma: float, rho_ref_vpm: float) -> ARZPressure:
    """p(rho) = c (rho / rho_ref)^gamma as an :class:`ARZPressure` (v_ref = c, rho_m = rho_ref)."""
    return ARZPressure(float(c_mps), float(rho_ref_vpm), float(gamma))


def _check(rho, v, vehicle, weight):
    rho, v, w = (np.asarray(a, float).ravel() for a in (rho, v, weight))
    vehicle = np.asarray(vehicle).ravel()
    if not (rho.shape == v.shape == w.shape == vehicle.shape):
        raise ValueError("rho, v, vehicle and weight must have one value per (vehicle, cell) entry")
    ok = np.isfinite(rho) & np.isfinite(v) & np.isfinite(w) & (rho > 0) & (w > 0)
    if ok.sum() < 3:
        raise ValueError("ARZ fixed-effects calibration needs at least 3 (vehicle, cell) entries with rho > 0")
    codes, inverse = np.unique(vehicle[ok], return_inverse=True)
    return rho[ok], v[ok], inverse, w[ok], codes, ok


def _demean(a, inverse, w, n):
    s = np.bincount(inverse, weights=w * a, minlength=n)
    tot = np.bincount(inverse, weights=w, minlength=n)
    return a - (s / tot)[inverse]


def within_vehicle_profile(rho, v, vehicle, weight, gammas, rho_ref_vpm: float) -> tuple[np.ndarray, np.ndarray]:
    """(c(gamma), RSS(gamma)) of the fixed-effects model over ``gammas`` (c clipped at 0)."""
    rho, v, inv, w, codes, _ = _check(rho, v, vehicle, weight)
    n = codes.size
    vt = _demean(v, inv, w, n)
    cs, rss = np.empty(len(gammas)), np.empty(len(gammas))
    x = rho / rho_ref_vpm
    for i, g in enumerate(gammas):
        rt = _demean(x**g, inv, w, n)
        den = float(np.sum(w * rt * rt))
        c = max(0.0, -float(np.sum(w * vt * rt)) / den) if den > 0 else 0.0
        cs[i] = c
        rss[i] = float(np.sum(w * (vt + c * rt) ** 2))
    return cs, rss


def _best_gamma(rho, v, vehicle, weight, lo, hi, rho_ref, n_grid):
    from scipy.optimize import minimize_scalar

    grid = np.geomspace(lo, hi, n_grid)
    cs, rss = within_vehicle_profile(rho, v, vehicle, weight, grid, rho_ref)
    k = int(np.argmin(rss))
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, n_grid - 1)]
    if b > a:
        res = minimize_scalar(
            lambda lg: within_vehicle_profile(rho, v, vehicle, weight, [np.exp(lg)], rho_ref)[1][0],
            bounds=(np.log(a), np.log(b)),
            method="bounded",
            options={"xatol": 1e-4},
        )
        g = float(np.exp(res.x))
        c1, r1 = within_vehicle_profile(rho, v, vehicle, weight, [g], rho_ref)
        if r1[0] <= rss[k]:
            return g, float(c1[0]), float(r1[0]), grid, cs, rss
    return float(grid[k]), float(cs[k]), float(rss[k]), grid, cs, rss


def fit_arz_fixed_effects(
    rho_vpm,
    speed_mps,
    vehicle,
    weight_s,
    *,
    n_vehicles: int | None = None,
    gamma_bounds: tuple[float, float] = (0.1, 5.0),
    wide_gamma: tuple[float, float] = (0.01, 20.0),
    admissible_tol: float = 0.01,
    n_grid: int = 121,
) -> ARZFit:
    """ARZ pressure and per-vehicle w from (vehicle, cell) entries (see the module docstring).

    Args:
        rho_vpm: density of the entry's cell (veh/m).
        speed_mps: the vehicle's own speed in the cell, X_kc / T_kc (m/s).
        vehicle: the vehicle's integer code (0 .. n_vehicles - 1).
        weight_s: the time T_kc it spent in the cell (s).
        n_vehicles: length of ``w_per_vehicle`` (default: the largest code + 1).
    """
    lo, hi = gamma_bounds
    if not 0 < lo < hi:
        raise ValueError(f"gamma_bounds must be 0 < low < high, got {gamma_bounds}")
    rho, v, inv, w, codes, _ = _check(rho_vpm, speed_mps, vehicle, weight_s)
    rho_ref = float(rho.max())
    g, c, rss, grid, cs, rss_grid = _best_gamma(rho, v, codes[inv], w, lo, hi, rho_ref, n_grid)
    gw, cw, rssw, grid_w, _, rss_w = _best_gamma(rho, v, codes[inv], w, wide_gamma[0], wide_gamma[1], rho_ref, n_grid)
    vt = _demean(v, inv, w, codes.size)
    tss = float(np.sum(w * vt * vt))
    tol = 1e-3 * (np.log(hi) - np.log(lo))
    active = []
    if abs(np.log(g) - np.log(lo)) < tol:
        active.append("gamma lower")
    if abs(np.log(g) - np.log(hi)) < tol:
        active.append("gamma upper")
    if c <= 0.0:
        active.append("c lower (no pressure)")
    adm = np.append(grid[rss_grid <= (1.0 + admissible_tol) * rss], g)  # the grid's near-best and the best
    adm_w = np.append(grid_w[rss_w <= (1.0 + admissible_tol) * rssw], gw)
    pres = arz_pressure_from(c, g, rho_ref)
    w_k = np.bincount(inv, weights=w * (v + pres(rho)), minlength=codes.size) / np.bincount(
        inv, weights=w, minlength=codes.size
    )
    n_out = int(n_vehicles if n_vehicles is not None else (int(codes.max()) + 1))
    w_all = np.full(n_out, np.nan)
    w_all[codes] = w_k
    w_cells = v + pres(rho)
    rho_mean = float(np.sum(w * rho) / np.sum(w))
    slope = c * g * (rho_mean / rho_ref) ** (g - 1.0) / rho_ref  # m/s per veh/m
    report = {
        "method": "fixed effects: w constant along each trajectory, pressure from within-vehicle changes",
        "c_mps": c,
        "gamma": g,
        "rho_ref_vpm": rho_ref,
        "rms_residual_mps": float(np.sqrt(rss / np.sum(w))),
        "within_vehicle_r2": 1.0 - rss / tss if tss > 0 else float("nan"),
        "bounds": {"gamma": list(gamma_bounds), "c_mps": [0.0, None]},
        "active_bounds": active,
        "unbounded": {
            "gamma_range": list(wide_gamma),
            "c_mps": cw,
            "gamma": gw,
            "rms_residual_mps": float(np.sqrt(rssw / np.sum(w))),
        },
        "admissible_gamma": [float(adm.min()), float(adm.max())],
        "admissible_gamma_unbounded": [float(adm_w.min()), float(adm_w.max())],
        "admissible_tol": admissible_tol,
        "dp_drho_at_mean_density_mps_per_vpkm": slope / 1000.0,
        "mean_density_vpkm": 1000.0 * rho_mean,
        "entries": int(rho.size),
        "vehicles": int(codes.size),
    }
    return ARZFit(pres, w_all, (float(np.min(w_cells)), float(np.max(w_cells))), report)


def fit_arz_by_simulation(
    objective,
    *,
    rho_ref_vpm: float,
    start: tuple[float, float] | None = None,
    gamma_bounds: tuple[float, float] = (0.1, 5.0),
    c_bounds_mps: tuple[float, float] = (0.01, 200.0),
    n_gamma: int = 8,
    n_c: int = 10,
    max_iter: int = 80,
) -> tuple[ARZPressure, dict]:
    """Minimise ``objective(pressure) -> error`` over (c, gamma) in the bounds: a log grid of
    ``n_gamma`` x ``n_c`` points (plus ``start``), then Nelder-Mead in (log c, log gamma) from the
    best, clipped to the bounds. Returns (pressure, report with the objective, the evaluations
    and the bounds that bind)."""
    from scipy.optimize import minimize

    lg = np.log(np.asarray(gamma_bounds, float))
    lc = np.log(np.asarray(c_bounds_mps, float))
    cache: dict[tuple[float, float], float] = {}

    def f(z):
        z = (float(np.clip(z[0], *lc)), float(np.clip(z[1], *lg)))
        if z not in cache:
            e = float(objective(arz_pressure_from(np.exp(z[0]), np.exp(z[1]), rho_ref_vpm)))
            cache[z] = e if np.isfinite(e) else 1e12
        return cache[z]

    pts = [(float(a), float(b)) for a in np.linspace(lc[0], lc[1], n_c) for b in np.linspace(lg[0], lg[1], n_gamma)]
    if start is not None and start[0] > 0:
        pts.append((float(np.log(start[0])), float(np.log(start[1]))))
    best = min(pts, key=f)
    res = minimize(f, np.array(best), method="Nelder-Mead", options={"maxiter": max_iter, "xatol": 1e-3, "fatol": 1e-4})
    z = (float(np.clip(res.x[0], *lc)), float(np.clip(res.x[1], *lg)))
    if f(z) > f(best):
        z = best
    c, g = float(np.exp(z[0])), float(np.exp(z[1]))
    tol = 1e-3
    active = [
        f"{name} {side}"
        for name, x, (lo, hi) in (("c_mps", z[0], lc), ("gamma", z[1], lg))
        for side, edge in (("lower", lo), ("upper", hi))
        if abs(x - edge) < tol
    ]
    report = {
        "method": "simulation error of ARZ run from the training fields' first row (the caller's objective)",
        "c_mps": c,
        "gamma": g,
        "rho_ref_vpm": float(rho_ref_vpm),
        "objective_pct": f(z),
        "evaluations": len(cache),
        "bounds": {"c_mps": list(c_bounds_mps), "gamma": list(gamma_bounds)},
        "active_bounds": active,
    }
    return arz_pressure_from(c, g, rho_ref_vpm), report
