"""Readable references for the macro solver: a direct ARZ Godunov scheme written from the ARZ
formulas (not through the GSOM FD machinery), and exact LWR Riemann solutions."""

import numpy as np


def arz_direct(rho, w, dx, t_end, v_ref, rho_m, gamma, cfl=0.9):
    """ARZ, V = w - p(rho), p = v_ref (rho / rho_m)^gamma, conserved (rho, rho w), periodic.

    Supply-demand Godunov with the ARZ intermediate state rho* = p^-1(w_l - v_r) (DESIGN 2.4)."""
    rho = np.array(rho, float)
    y = rho * np.asarray(w, float)

    def p(r):
        return v_ref * (np.maximum(r, 0) / rho_m) ** gamma

    def p_inv(u):
        return rho_m * (np.maximum(u, 0) / v_ref) ** (1 / gamma)

    def speed(r, ww):
        return np.maximum(ww - p(r), 0.0)

    t = 0.0
    while t < t_end - 1e-15:
        w = np.where(rho > 1e-9, y / np.where(rho > 1e-9, rho, 1), w)
        v = speed(rho, w)
        dq = w - (1 + gamma) * p(rho)
        dt = min(cfl * dx / np.max(np.maximum(np.abs(v), np.abs(dq))), t_end - t)
        wl, rl = w, rho
        vr = np.roll(v, -1)
        rho_star = np.where(vr >= speed(0.0, wl), 0.0, p_inv(wl - vr))
        rho_c = rho_m * (np.maximum(wl, 0) / (v_ref * (1 + gamma))) ** (1 / gamma)
        r1, r2 = np.minimum(rl, rho_c), np.maximum(rho_star, rho_c)
        F = np.minimum(r1 * speed(r1, wl), r2 * speed(r2, wl))
        G = wl * F
        rho = rho - dt / dx * (F - np.roll(F, 1))
        y = y - dt / dx * (G - np.roll(G, 1))
        t += dt
    return rho, y


def lwr_riemann_exact(x_over_t, rho_l, rho_r, flux, dflux, dflux_inv):
    """Exact entropy solution of an LWR Riemann problem with a concave flux, at x/t."""
    xi = np.asarray(x_over_t, float)
    if rho_l < rho_r:  # shock
        s = (flux(rho_r) - flux(rho_l)) / (rho_r - rho_l)
        return np.where(xi < s, rho_l, rho_r)
    if rho_l == rho_r:
        return np.full_like(xi, rho_l)
    a_l, a_r = dflux(rho_l), dflux(rho_r)  # rarefaction: a_l < a_r
    inside = dflux_inv(np.clip(xi, a_l, a_r))
    return np.where(xi <= a_l, rho_l, np.where(xi >= a_r, rho_r, inside))


def multiclass_direct(rho_c, a_c, t_c, v_max, dx, t_end, cfl=0.9):
    """Multi-class LWR with spacing additivity (gsom_env.macro.multiclass), written from its
    formulas with numpy: per cell A = sum f a, B = sum f T, V = clip((1/rho - A) / B, 0, v_max);
    Godunov flux min(D(rho_i; A_i, B_i), S) with the intermediate state at the upstream composition
    and the downstream speed; class flux = upstream fraction x F. Every cell must be occupied."""
    rc = np.array(rho_c, float)
    a_c, t_c = np.asarray(a_c, float), np.asarray(t_c, float)
    t = 0.0
    while t < t_end - 1e-15:
        rho = rc.sum(axis=0)
        f = rc / rho
        A, B = a_c @ f, t_c @ f
        v = np.clip((1.0 / rho - A) / B, 0.0, v_max)
        dt = min(cfl * dx / np.max(np.maximum(v, A / B)), t_end - t)
        rcrit = 1.0 / (A + B * v_max)
        r1 = np.minimum(rho, rcrit)
        demand = np.where(r1 < rcrit, r1 * v_max, (1.0 - A * r1) / B)
        v_down = np.roll(v, -1)
        supply = np.where(v_down >= v_max, rcrit * v_max, v_down / (A + B * v_down))
        F = np.maximum(0.0, np.minimum(demand, supply))
        Fc = f * F
        rc = rc - dt / dx * (Fc - np.roll(Fc, 1, axis=1))
        t += dt
    return rc
