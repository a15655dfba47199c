"""A multi-class LWR for single-lane rings: vehicle classes with their own equilibrium curves,
no overtaking (a baseline for GSOM, DESIGN 2.4).

Classes c = 1..C (vehicle types a user knows: HV, each AV controller). Each class keeps its own
equilibrium spacing at a given speed, linear in the speed:

    spacing_c(v) = a_c + T_c v          (a_c = length + standstill gap, m; T_c = time gap, s)

On one lane nobody overtakes, so all classes in a cell drive at one speed, and a mixture with
class fractions f_c (shares of the cell's vehicles) at density rho satisfies spacing additivity
1 / rho = sum_c f_c spacing_c(v):

    V(rho; f) = min(v_max, max(0, (1 / rho - A) / B)),   A = sum_c f_c a_c,   B = sum_c f_c T_c,

a triangular fundamental diagram per composition (free speed v_max, jam density 1 / A, wave
speed -A / B). Each class density is conserved, d_t rho_c + d_x (rho_c V(rho; f)) = 0, so the
composition travels with the vehicles (the classes are Lagrangian, as GSOM's omega is, but
known by label instead of calibrated per driver). With one class this is LWR with a triangular
FD.

Scheme (Godunov / supply-demand, the GSOM scheme with the composition as attribute): at the
interface i + 1/2 the intermediate state keeps the upstream composition (A_i, B_i) and takes the
downstream speed v_{i+1}; demand D_i = Q(min(rho_i, rho_crit,i)), supply
S = rho* v_{i+1} with rho* = 1 / (A_i + B_i v_{i+1}) (or the capacity Q_max,i when
v_{i+1} >= v_max); F = min(D_i, S), class flux F_c = (rho_c,i / rho_i) F. CFL:
dt = cfl dx / max_i max(v_i, A_i / B_i). Every class density stays >= 0 and is conserved to
round-off on the ring. A readable reference is ``tests/macro/reference.py::multiclass_direct``.

Calibration (:func:`fit_multiclass_lwr`): linear least squares of the cells' mean spacing,
1 / rho_cell = sum_c f_c,cell (a_c + T_c v_cell), in the 2C unknowns, refined by nonlinear
least squares of the speed residual V(rho; f) - v (the quantity the comparison scores), inside
bounds (a_c in ``spacing_bounds_m``, T_c in ``time_gap_bounds_s``; the bounds that bind are
reported), v_max a parameter too (in [half the slowest, ``v_max_factor`` x the fastest training
cell]); the nonlinear fit starts from the spacing fit and two other points and keeps the best.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from .compare import CellFields

__all__ = ["MulticlassLWR", "class_fractions", "fit_multiclass_lwr", "predict_multiclass_fields", "run_multiclass"]


@dataclass(frozen=True)
class MulticlassLWR:
    """Class names, their spacing intercepts a_c (m) and time gaps T_c (s), the free speed (m/s)."""

    classes: tuple[str, ...]
    spacing_m: np.ndarray
    time_gap_s: np.ndarray
    v_max_mps: float
    report: dict = field(default_factory=dict)

    def speed(self, rho_vpm, fractions) -> np.ndarray:
        """V(rho; f) for densities (n,) and fractions (C, n)."""
        rho = np.asarray(rho_vpm, float)
        f = np.asarray(fractions, float)
        a = np.tensordot(self.spacing_m, f, axes=1)
        b = np.tensordot(self.time_gap_s, f, axes=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            v = (1.0 / rho - a) / b
        return np.clip(np.where(rho > 0, v, self.v_max_mps), 0.0, self.v_max_mps)


def class_fractions(cells, vehicle_class: np.ndarray, n_classes: int) -> np.ndarray:
    """Time shares (C, n_t, n_x) of each class in each cell; ``vehicle_class`` holds the class
    index of every vehicle code of ``cells.per_vehicle`` (-1: unknown, left out). NaN in empty cells."""
    pv = cells.per_vehicle
    if pv is None:
        raise ValueError("class_fractions needs the per-vehicle cell totals (reconstruct with per_vehicle=True)")
    n_t, n_x = cells.grid.shape
    cid = pv.t_index * n_x + pv.x_index
    k = np.asarray(vehicle_class)[pv.vehicle]
    out = np.zeros((n_classes, n_t * n_x))
    for c in range(n_classes):
        out[c] = np.bincount(cid[k == c], weights=pv.time_s[k == c], minlength=n_t * n_x)
    tot = out.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(tot > 0, out / np.where(tot > 0, tot, 1.0), np.nan)
    return out.reshape(n_classes, n_t, n_x)


def fit_multiclass_lwr(
    density_vpm,
    speed_mps,
    fractions,
    classes,
    *,
    spacing_bounds_m: tuple[float, float] = (2.0, 80.0),
    time_gap_bounds_s: tuple[float, float] = (0.05, 5.0),
    v_max_factor: float = 1.25,
) -> MulticlassLWR:
    """Fit a_c, T_c to training cells (rho (n,), v (n,), fractions (C, n)); see the module docstring."""
    from scipy.optimize import least_squares, lsq_linear

    rho = np.asarray(density_vpm, float).ravel()
    v = np.asarray(speed_mps, float).ravel()
    f = np.asarray(fractions, float).reshape(len(classes), -1)
    ok = (rho > 0) & np.isfinite(v) & np.all(np.isfinite(f), axis=0)
    rho, v, f = rho[ok], v[ok], f[:, ok]
    C = len(classes)
    if rho.size < 2 * C:
        raise ValueError(f"multi-class LWR: {rho.size} usable cells for {2 * C} parameters")
    present = f.sum(axis=1) > 0
    X = np.concatenate([f.T, (f * v).T], axis=1)
    lb = np.concatenate([np.full(C, spacing_bounds_m[0]), np.full(C, time_gap_bounds_s[0]), [0.5 * float(np.min(v))]])
    ub = np.concatenate(
        [np.full(C, spacing_bounds_m[1]), np.full(C, time_gap_bounds_s[1]), [v_max_factor * float(v.max())]]
    )
    lin = lsq_linear(X, 1.0 / rho, bounds=(lb[:-1], ub[:-1])).x

    def speed_resid(p):
        a, b = p[:C] @ f, p[C:-1] @ f
        return np.clip((1.0 / rho - a) / b, 0.0, p[-1]) - v

    # then in the scored quantity, the speed, with v_max free; from several starts (the clipped speed
    # has flat parts where a start can stall): the spacing fit, the same with the median speed as v_max,
    # and a generic law
    starts = [
        np.append(lin, ub[-1]),
        np.append(lin, float(np.median(v))),
        np.concatenate([np.full(C, 7.0), np.full(C, 1.0), [float(np.median(v))]]),
    ]
    best = None
    for z0 in starts:
        z0 = np.clip(z0, lb, ub)
        z1 = least_squares(speed_resid, z0, bounds=(lb, ub)).x
        for z in (z0, z1):
            sse = float(np.sum(speed_resid(z) ** 2))
            if best is None or sse < best[0]:
                best = (sse, z)
    assert best is not None
    z = best[1]
    names = [f"spacing_m[{c}]" for c in classes] + [f"time_gap_s[{c}]" for c in classes] + ["v_max_mps"]
    active = [
        f"{n} {'lower' if abs(x - lo) <= 1e-9 * max(1.0, abs(lo)) else 'upper'}"
        for n, x, lo, hi, c_ok in zip(names, z, lb, ub, np.concatenate([present, present, [True]]))
        if c_ok and (abs(x - lo) <= 1e-9 * max(1.0, abs(lo)) or abs(x - hi) <= 1e-9 * max(1.0, abs(hi)))
    ]
    model = MulticlassLWR(tuple(classes), z[:C].copy(), z[C:-1].copy(), float(z[-1]))
    resid = model.speed(rho, f) - v
    report = {
        "method": "spacing additivity 1/rho = sum_c f_c (a_c + T_c v): least squares of the spacing, then of the "
        "speed V(rho; f) - v with v_max free (best of three starts), over the training cells",
        "classes": list(classes),
        "spacing_m": z[:C].tolist(),
        "time_gap_s": z[C:-1].tolist(),
        "v_max_mps": model.v_max_mps,
        "classes_present": present.tolist(),
        "active_bounds": active,
        "rms_speed_residual_mps": float(np.sqrt(np.mean(resid**2))),
        "cells": int(rho.size),
    }
    return MulticlassLWR(model.classes, model.spacing_m, model.time_gap_s, model.v_max_mps, report)


@njit(cache=True, error_model="numpy")
def _run(rc, a_c, t_c, vmax, dx, t0, stops, cfl, vacuum, acc_rho, acc_q, max_steps):  # pragma: no cover - compiled
    n_cls, n = rc.shape
    A = np.empty(n)
    B = np.empty(n)
    v = np.empty(n)
    rho = np.empty(n)
    F = np.empty(n)
    A_last = np.full(n, np.nan)
    B_last = np.full(n, np.nan)
    t = t0
    s = 0
    steps = 0
    while s < stops.size and steps < max_steps:
        amax = 0.0
        for i in range(n):
            r = 0.0
            sa = 0.0
            sb = 0.0
            for c in range(n_cls):
                r += rc[c, i]
                sa += rc[c, i] * a_c[c]
                sb += rc[c, i] * t_c[c]
            rho[i] = r
            if r > vacuum:
                A[i] = sa / r
                B[i] = sb / r
                A_last[i] = A[i]
                B_last[i] = B[i]
            else:  # an empty cell keeps its last composition (the mean class otherwise)
                A[i] = A_last[i] if A_last[i] == A_last[i] else np.mean(a_c)
                B[i] = B_last[i] if B_last[i] == B_last[i] else np.mean(t_c)
            if r > vacuum:
                vi = (1.0 / r - A[i]) / B[i]
                vi = min(vmax, max(0.0, vi))
            else:
                vi = vmax
            v[i] = vi
            am = max(vi, A[i] / B[i])
            if am > amax:
                amax = am
        dt = cfl * dx / amax if amax > 0.0 else np.inf
        hit = False
        if t + dt >= stops[s] * (1.0 - 1e-15):
            dt = stops[s] - t
            hit = True
        if dt > 0.0:
            for i in range(n):
                j = i + 1 if i + 1 < n else 0
                rcrit = 1.0 / (A[i] + B[i] * vmax)
                r1 = min(rho[i], rcrit)
                dem = r1 * vmax if r1 < rcrit else (1.0 - A[i] * r1) / B[i]
                if v[j] >= vmax:
                    sup = rcrit * vmax
                else:
                    sup = v[j] / (A[i] + B[i] * v[j])
                F[i] = max(0.0, min(dem, sup))
            r = dt / dx
            for i in range(n):
                acc_rho[s, i] += rho[i] * dt
                acc_q[s, i] += rho[i] * v[i] * dt
            for c in range(n_cls):
                fl = F[n - 1] * (rc[c, n - 1] / rho[n - 1] if rho[n - 1] > vacuum else 0.0)
                for i in range(n):
                    fi = F[i] * (rc[c, i] / rho[i] if rho[i] > vacuum else 0.0)
                    rc[c, i] -= r * (fi - fl)
                    fl = fi
            t += dt
            steps += 1
        if hit:
            t = stops[s]
            s += 1
    return steps


def run_multiclass(
    model: MulticlassLWR,
    class_density0_vpm,
    dx_m: float,
    times_s,
    *,
    t0_s: float = 0.0,
    cfl: float = 0.9,
    vacuum_vpm: float = 1e-9,
    max_steps: int = 100_000_000,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integrate class densities (C, N) on a periodic grid through the output ``times_s``;
    returns (time-mean density (S, N), time-mean flow (S, N), final class densities (C, N))."""
    rc = np.array(class_density0_vpm, dtype=np.float64, copy=True)
    if rc.ndim != 2 or rc.shape[0] != len(model.classes):
        raise ValueError(f"class densities must be ({len(model.classes)}, n_cells), got {rc.shape}")
    if not np.all(np.isfinite(rc)) or np.any(rc < 0):
        raise ValueError("class densities must be finite and >= 0")
    if not 0 < cfl <= 1:
        raise ValueError(f"cfl must be in (0, 1], got {cfl}")
    stops = np.asarray(times_s, dtype=np.float64).ravel()
    if stops.size == 0 or np.any(np.diff(stops) <= 0) or stops[0] <= t0_s:
        raise ValueError("times_s must be increasing and after t0_s")
    S, N = stops.size, rc.shape[1]
    acc_rho, acc_q = np.zeros((S, N)), np.zeros((S, N))
    _run(
        rc,
        np.ascontiguousarray(model.spacing_m, dtype=np.float64),
        np.ascontiguousarray(model.time_gap_s, dtype=np.float64),
        float(model.v_max_mps),
        float(dx_m),
        float(t0_s),
        stops,
        float(cfl),
        float(vacuum_vpm),
        acc_rho,
        acc_q,
        int(max_steps),
    )
    spans = np.diff(np.concatenate([[t0_s], stops]))
    return acc_rho / spans[:, None], acc_q / spans[:, None], rc


def predict_multiclass_fields(
    model: MulticlassLWR, fields: CellFields, fractions_row0, *, sub: int = 4, cfl: float = 0.9
) -> CellFields:
    """Predicted Edie fields from row 0 (as :func:`gsom_env.macro.compare.predict_fields`): the class
    densities of row 0 (density x its class fractions (C, n_x); an empty cell takes the nearest
    occupied cell's composition) are run from the mid-time of row 0."""
    n_t, n_x = fields.shape
    f0 = np.array(fractions_row0, dtype=np.float64).reshape(len(model.classes), n_x)
    ok = np.all(np.isfinite(f0), axis=0)
    if not ok.any():
        raise ValueError("no cell of the first row has a class composition")
    if not ok.all():
        idx = np.flatnonzero(ok)
        pos = np.arange(n_x)
        d = np.abs(pos[:, None] - idx[None, :])
        d = np.minimum(d, n_x - d)
        f0 = f0[:, idx[np.argmin(d, axis=1)]]
    rc0 = np.repeat(fields.density_vpm[0][None, :] * f0, sub, axis=1)
    t_start = 0.5 * float(fields.t_edges_s[0] + fields.t_edges_s[1])
    mr, mq, _ = run_multiclass(model, rc0, fields.dx_m / sub, fields.t_edges_s[1:], t0_s=t_start, cfl=cfl)
    rho = mr.reshape(n_t, n_x, sub).mean(axis=2)
    q = mq.reshape(n_t, n_x, sub).mean(axis=2)
    with np.errstate(invalid="ignore", divide="ignore"):
        v = np.where(rho > 0, q / np.where(rho > 0, rho, 1.0), np.nan)
    return CellFields(rho, v, q, fields.t_edges_s, fields.ring_length_m, None)
