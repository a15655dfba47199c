"""Numerical fluxes of GSOM at one interface: pure functions of the left and right states.

State (rho, w) left (upstream, cell i) and right (downstream, cell i + 1); conserved variables
rho and y = rho w; physical flux f = (rho V, y V).

``godunov`` (supply-demand, Lebacque et al. 2007, DESIGN 2.4): the intermediate state keeps the
upstream attribute and takes the downstream speed, V(rho*, w_l) = V(rho_r, w_r) (rho* = 0 when
that speed is at least V(0, w_l)); demand D(rho, w) = Q(min(rho, rho_c(w)), w), supply
S(rho, w) = Q(max(rho, rho_c(w)), w) with the *upstream* w;

    F = min(D(rho_l, w_l), S(rho*, w_l)),    G = w_l F.

``rusanov``: F = (f_l + f_r) / 2 - a (U_r - U_l) / 2, a = max of |V|, |dQ/drho| on both sides.
``hll``: two-wave HLL with s_l = min of the left/right eigenvalues (V, dQ/drho), s_r = max.
Both for comparison only: they are consistent but do not keep w a convex combination.
"""

from __future__ import annotations

from numba import njit

from .fd_kernels import TABLE, a_rho_c, a_speed, a_vinv, fd_dq, fd_speed, t_rho_c, t_speed, t_vinv

__all__ = ["GODUNOV", "RUSANOV", "HLL", "FLUXES", "interface_flux", "godunov_flux", "godunov_flux_a", "godunov_flux_t"]

GODUNOV, RUSANOV, HLL = 0, 1, 2
FLUXES = {"godunov": GODUNOV, "rusanov": RUSANOV, "hll": HLL}


@njit(cache=True, error_model="numpy")
def godunov_flux_a(kind, a, b, c, rho_l, w_l, v_r):  # pragma: no cover - compiled
    """Supply-demand flux, closed-form FD, given the downstream speed v_r = V(rho_r, w_r)."""
    rho_star = a_vinv(kind, a, b, c, v_r, w_l)
    rc = a_rho_c(kind, a, b, c, w_l)
    r1 = min(rho_l, rc)
    r2 = max(rho_star, rc)
    f = min(r1 * a_speed(kind, a, b, c, r1, w_l), r2 * a_speed(kind, a, b, c, r2, w_l))
    return f, w_l * f


@njit(cache=True, error_model="numpy", inline="always")
def godunov_flux_t(p, rho_l, w_l, v_r):  # pragma: no cover - compiled
    """Supply-demand flux, tabulated FD (the same formula as ``godunov_flux_a``)."""
    rho_star = t_vinv(p, v_r, w_l)
    rc = t_rho_c(p, w_l)
    r1 = min(rho_l, rc)
    r2 = max(rho_star, rc)
    f = min(r1 * t_speed(p, r1, w_l), r2 * t_speed(p, r2, w_l))
    return f, w_l * f


@njit(cache=True, error_model="numpy")
def godunov_flux(kind, p, rho_l, w_l, v_r):  # pragma: no cover - compiled
    if kind == TABLE:
        return godunov_flux_t(p, rho_l, w_l, v_r)
    return godunov_flux_a(kind, p[0], p[1], p[2], rho_l, w_l, v_r)


@njit(cache=True, error_model="numpy")
def interface_flux(flux_kind, kind, p, rho_l, w_l, rho_r, w_r):  # pragma: no cover - compiled
    """(F, G): fluxes of rho and y across the interface."""
    if flux_kind == GODUNOV:
        return godunov_flux(kind, p, rho_l, w_l, fd_speed(kind, p, rho_r, w_r))
    v_l = fd_speed(kind, p, rho_l, w_l)
    v_r = fd_speed(kind, p, rho_r, w_r)
    fl, fr = rho_l * v_l, rho_r * v_r
    yl, yr = rho_l * w_l, rho_r * w_r
    dq_l = fd_dq(kind, p, rho_l, w_l)
    dq_r = fd_dq(kind, p, rho_r, w_r)
    if flux_kind == RUSANOV:
        a = max(max(abs(v_l), abs(dq_l)), max(abs(v_r), abs(dq_r)))
        return 0.5 * (fl + fr) - 0.5 * a * (rho_r - rho_l), 0.5 * (yl * v_l + yr * v_r) - 0.5 * a * (yr - yl)
    s_l = min(min(v_l, dq_l), min(v_r, dq_r))
    s_r = max(max(v_l, dq_l), max(v_r, dq_r))
    if s_l >= 0.0:
        return fl, yl * v_l
    if s_r <= 0.0:
        return fr, yr * v_r
    inv = 1.0 / (s_r - s_l)
    return (
        (s_r * fl - s_l * fr + s_l * s_r * (rho_r - rho_l)) * inv,
        (s_r * yl * v_l - s_l * yr * v_r + s_l * s_r * (yr - yl)) * inv,
    )
