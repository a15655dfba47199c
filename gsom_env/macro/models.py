"""Macroscopic models as FDs for the one GSOM solver: GSOM, ARZ and LWR.

- GSOM: any two-input V(rho, w) (``gsom_env.recon.fd``): a neural V(rho, omega) is tabulated on a
  (rho, w) grid once and interpolated bilinearly (``tabulate``; the error of the table against
  the network on random points is reported); ``ScaledFD(GreenshieldsFD)`` has a closed form.
- ARZ: GSOM with V = w - p(rho) and the pressure p(rho) = v_ref (rho / rho_m)^gamma
  (:class:`ARZPressure`). w is then the "empty-road speed" a driver keeps, w = v + p(rho): ARZ
  carries a family of equilibrium curves v = w - p(rho), one per value of w.
  :func:`fit_arz_pressure` fits v_ref, rho_m, gamma to cells by least squares on one member of
  that family, v = v_ref - p(rho) (as if every driver had the same w = v_ref; ARZ calibrated in its
  own sense, w constant along each trajectory, is :mod:`gsom_env.macro.arz_calibration`), inside physical bounds
  (:class:`ARZPressureBounds`: v_ref between half the fastest cell's speed and 40 m/s, rho_m between the
  densest cell and 0.2 veh/m, gamma in [0.5, 4]; gamma > 0 keeps the flow rho (w - p) concave)
  and reports the fit, the bounds it sits on and its residual. On data that cover a narrow density
  band (a ring) the equilibrium curve is not identified and an unbounded fit runs off (measured:
  v_ref = 161 m/s, gamma = 0.16 on the simulated 800 m ring; gamma = 0.10 on the Arizona ring):
  a pressure that is nearly a step at rho = 0, with a residual only 1-5 % below the bounded fit's.
- LWR: a one-input V(rho) (w plays no role; constant omega).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import fd_kernels as K

__all__ = [
    "ARZPressure",
    "ARZPressureBounds",
    "MacroModel",
    "arz_model",
    "calibrate_arz_pressure",
    "fit_arz_pressure",
    "gsom_model",
    "lwr_model",
    "tabulate",
]


@dataclass(frozen=True)
class MacroModel:
    """What the solver needs of an FD: family ``kind`` and its packed ``params`` (see
    fd_kernels; a table lives inside them), the density range and the w range it is valid on."""

    name: str
    kind: int
    params: np.ndarray
    rho_max_vpm: float
    w_range: tuple[float, float]
    info: dict = field(default_factory=dict)

    @classmethod
    def make(cls, name, kind, family, rho_max_vpm, w_range, table=None, info=None) -> MacroModel:
        return cls(
            name,
            kind,
            K.pack_params(kind, family, rho_max_vpm, table),
            float(rho_max_vpm),
            (float(w_range[0]), float(w_range[1])),
            info or {},
        )

    def speed(self, rho, w=0.0) -> np.ndarray:
        rho = np.asarray(rho, dtype=np.float64)
        return K.fd_speed_array(self.kind, self.params, rho, w).reshape(rho.shape)

    def flow(self, rho, w=0.0) -> np.ndarray:
        return np.asarray(rho, dtype=np.float64) * self.speed(rho, w)


@dataclass(frozen=True)
class ARZPressure:
    """p(rho) = v_ref (rho / rho_m)^gamma (m/s)."""

    v_ref_mps: float
    rho_m_vpm: float
    gamma: float

    def __call__(self, rho):
        return self.v_ref_mps * (np.maximum(np.asarray(rho, dtype=np.float64), 0.0) / self.rho_m_vpm) ** self.gamma


def tabulate(fd, rho_max_vpm: float, w_range, n_rho: int = 401, n_w: int = 101, *, seed: int = 0):
    """Tabulate ``fd(rho, w)`` on a grid; return (table, error report).

    The report compares bilinear interpolation of the table with the FD itself at 20 000
    random points: max and RMS absolute error (m/s) and the max relative to the FD's top speed.
    """
    tr = np.linspace(0.0, rho_max_vpm, n_rho)
    two = getattr(fd, "inputs", 1) == 2
    tw = np.linspace(w_range[0], w_range[1], n_w) if two else np.zeros(1)
    rr, ww = np.meshgrid(tr, tw, indexing="ij")
    tv = np.asarray(fd(rr, ww if two else None), dtype=np.float64).reshape(rr.shape)
    tv = np.maximum(tv, 0.0)
    # the solver inverts V(., w) node by node: enforce the non-increasing speed of a physical FD
    # (concave flow through the origin); report how much that changed the table
    mono = np.minimum.accumulate(tv, axis=0)
    monotone_fix = float(np.max(tv - mono))
    tv = mono
    q = rr * tv
    trc = tr[np.argmax(q, axis=0)]
    rng = np.random.default_rng(seed)
    pr = rng.uniform(0.0, rho_max_vpm, 20_000)
    pw = rng.uniform(w_range[0], w_range[1], 20_000) if two else np.zeros(20_000)
    exact = np.maximum(np.asarray(fd(pr, pw if two else None), dtype=np.float64), 0.0)
    approx = K.fd_speed_array(K.TABLE, K.pack_params(K.TABLE, (), rho_max_vpm, (tr, tw, tv, trc)), pr, pw)
    err = np.abs(approx - exact)
    scale = max(float(np.max(tv)), 1e-12)
    report = {
        "n_rho": n_rho,
        "n_w": int(tw.size),
        "max_abs_error_mps": float(err.max()),
        "max_monotonicity_fix_mps": monotone_fix,
        "rms_error_mps": float(np.sqrt(np.mean(err**2))),
        "max_rel_error": float(err.max() / scale),
    }
    return (tr, tw, np.ascontiguousarray(tv), trc), report


def _analytic_kind(fd):
    from ..recon import fd as fdm

    if isinstance(fd, fdm.GreenshieldsFD):
        return K.GREENSHIELDS, [fd.v_free_mps, fd.rho_jam_vpm]
    if isinstance(fd, fdm.TriangularFD):
        return K.TRIANGULAR, [fd.v_free_mps, fd.wave_speed_mps, fd.rho_jam_vpm]
    if isinstance(fd, fdm.ScaledFD) and isinstance(fd.base, fdm.GreenshieldsFD):
        return K.SCALED_GREENSHIELDS, [fd.base.v_free_mps, fd.base.rho_jam_vpm]
    return None, None


def lwr_model(fd, *, rho_max_vpm: float | None = None, n_rho: int = 2001) -> MacroModel:
    """LWR from a one-input V(rho): closed form for Greenshields/triangular, else a 1-D table."""
    kind, params = _analytic_kind(fd)
    rho_max = float(rho_max_vpm or fd.rho_max_vpm)
    if kind in (K.GREENSHIELDS, K.TRIANGULAR):
        return MacroModel.make("lwr", kind, params, rho_max, (0.0, 0.0))
    table, rep = tabulate(lambda r, w=None: fd(r, None), rho_max, (0.0, 0.0), n_rho=n_rho, n_w=1)
    return MacroModel.make("lwr", K.TABLE, (), rho_max, (0.0, 0.0), table, {"tabulation": rep})


def gsom_model(
    fd, *, rho_max_vpm: float | None = None, w_range=None, n_rho: int = 401, n_w: int = 101, tabulate_fd: bool = True
) -> MacroModel:
    """GSOM from a two-input V(rho, w). Neural FDs are tabulated (the only route for them in the
    compiled solver); ``w_range`` defaults to the FD's omega range (what it was fitted on)."""
    if getattr(fd, "inputs", 1) != 2:
        raise ValueError("GSOM needs a two-input FD V(rho, omega); use lwr_model for V(rho)")
    kind, params = _analytic_kind(fd)
    rho_max = float(rho_max_vpm or fd.rho_max_vpm)
    wr = tuple(float(x) for x in (w_range or fd.omega_range))
    if kind is not None:
        return MacroModel.make("gsom", kind, params, rho_max, wr)
    if not tabulate_fd:
        raise ValueError("only tabulated neural FDs run in the compiled solver")
    table, rep = tabulate(fd, rho_max, wr, n_rho=n_rho, n_w=n_w)
    return MacroModel.make("gsom", K.TABLE, (), rho_max, wr, table, {"tabulation": rep})


def arz_model(pressure: ARZPressure, w_range, *, rho_max_vpm: float | None = None) -> MacroModel:
    """ARZ as GSOM with V = (w - p(rho))+; rho_max defaults to the jam density of the largest w."""
    lo, hi = (float(x) for x in w_range)
    rho_max = float(rho_max_vpm or pressure.rho_m_vpm * (max(hi, 1e-9) / pressure.v_ref_mps) ** (1 / pressure.gamma))
    return MacroModel.make(
        "arz",
        K.ARZ,
        (pressure.v_ref_mps, pressure.rho_m_vpm, pressure.gamma),
        rho_max,
        (lo, hi),
        info={"pressure": dict(pressure.__dict__)},
    )


@dataclass(frozen=True)
class ARZPressureBounds:
    """Physical bounds of the ARZ pressure fit.

    v_ref (the empty-road speed of the equilibrium curve) lies between half the fastest observed
    cell's speed and ``v_ref_max_mps`` (40 m/s = 144 km/h, above any free-flow speed); the jam density rho_m between the densest observed cell and
    ``rho_m_max_vpm`` (0.2 veh/m: one car per 5 m, bumper to bumper); the exponent in
    [``gamma_min``, ``gamma_max``]: gamma -> 0 makes p a step at rho = 0 (speed independent of
    density), large gamma a wall at rho_m.
    """

    v_ref_max_mps: float = 40.0
    rho_m_max_vpm: float = 0.2
    gamma_min: float = 0.5
    gamma_max: float = 4.0


def fit_arz_pressure(rho_vpm, speed_mps, bounds: ARZPressureBounds | None = None) -> tuple[ARZPressure, dict]:
    """Least-squares fit of v = v_ref (1 - (rho / rho_m)^gamma) to cells (rho veh/m, v m/s) within
    ``bounds``; returns (pressure, report). The report holds the fitted values, the bounds used,
    which bounds are active (the fit sits on them), the RMS residual (m/s) and the same fit
    without upper bounds on v_ref and rho_m and with gamma down to 0.05, for comparison."""
    from scipy.optimize import least_squares

    b = bounds or ARZPressureBounds()
    rho = np.asarray(rho_vpm, float).ravel()
    v = np.asarray(speed_mps, float).ravel()
    ok = np.isfinite(rho) & np.isfinite(v) & (rho > 0)
    rho, v = rho[ok], v[ok]
    if rho.size < 3 or np.ptp(rho) <= 0:
        raise ValueError("ARZ pressure calibration needs at least 3 cells with different densities")
    v_top, rho_top = max(float(v.max()), 0.1), float(rho.max())
    if v_top > b.v_ref_max_mps:
        raise ValueError(f"a cell moves at {v_top:.1f} m/s, above the bound v_ref_max_mps = {b.v_ref_max_mps}")

    def resid(z):
        return z[0] * (1.0 - (rho / z[1]) ** z[2]) - v

    def solve(lb, ub):
        x0 = np.clip([v_top * 1.1, rho_top * 1.2, 1.0], lb, ub)
        z = least_squares(resid, x0, bounds=(lb, ub)).x
        return z, float(np.sqrt(np.mean(resid(z) ** 2)))

    lb = [0.5 * v_top, rho_top * 1.001, b.gamma_min]
    ub = [b.v_ref_max_mps, max(b.rho_m_max_vpm, rho_top * 1.05), b.gamma_max]
    z, rmse = solve(lb, ub)
    wide, wide_rmse = solve([0.5 * v_top, rho_top * 1.001, 0.05], [10.0 * v_top, rho_top * 50.0, 10.0])
    names = ("v_ref_mps", "rho_m_vpm", "gamma")
    active = [
        f"{n} {'lower' if abs(x - lo) <= 1e-6 * max(abs(lo), 1e-9) else 'upper'}"
        for n, x, lo, hi in zip(names, z, lb, ub)
        if abs(x - lo) <= 1e-6 * max(abs(lo), 1e-9) or abs(x - hi) <= 1e-6 * max(abs(hi), 1e-9)
    ]
    pres = ARZPressure(float(z[0]), float(z[1]), float(z[2]))
    report = {
        **dict(zip(names, map(float, z))),
        "rms_residual_mps": rmse,
        "cells": int(rho.size),
        "bounds": {"lower": dict(zip(names, map(float, lb))), "upper": dict(zip(names, map(float, ub)))},
        "active_bounds": active,
        "unbounded": {**dict(zip(names, map(float, wide))), "rms_residual_mps": wide_rmse},
    }
    return pres, report


def calibrate_arz_pressure(rho_vpm, speed_mps, bounds: ARZPressureBounds | None = None) -> ARZPressure:
    """The pressure of :func:`fit_arz_pressure` (physical bounds), without the report."""
    return fit_arz_pressure(rho_vpm, speed_mps, bounds)[0]
