"""The Appendix B objective J of one car-following pair for a population of OVM parameter vectors.

The follower is simulated from its measured initial state, driven by the measured leader, with
the ring simulator's own vehicle update (:func:`gsom_env.micro.ring.advance_vehicle`, ballistic,
speed kept >= 0) from sample j - 1 to j at the pair's interval dt, and

    J = sum_{j=1}^{n-1} (s_hat_j - s_j)^2 + alpha (v_hat_j - v_j)^2,   alpha = (mean s / mean v)^2

(s in m, v in m/s, J in m^2). ``s_hat_j - s_j = x_meas_j - x_hat_j`` where x_meas is the follower
position that reproduces the measured gap. A non-finite J (it cannot happen for finite data and
parameters inside the search box) is returned as +inf so a search never keeps it.

The population is the inner loop (independent lanes, vectorised by the compiler); one call costs
n x P vehicle updates.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..micro.ring import _FASTMATH, advance_vehicle

__all__ = ["pair_cost", "population_costs"]


@njit(cache=True, fastmath=_FASTMATH, error_model="numpy")
def pair_cost(m, params, out, x0, v0, xl, vl, ll, s_meas, v_meas, n, dt, alpha):  # pragma: no cover - compiled
    """``out[p]`` = J of pair m for ``params[p]`` = (tau_s, beta_per_s, s0_m, time_gap_s, v_free_mps).

    Pair arrays: ``x0, v0, ll, n, dt, alpha`` (M,); ``xl, vl, s_meas, v_meas`` (M, K) padded."""
    P = params.shape[0]
    x = np.empty(P)
    v = np.empty(P)
    J = np.zeros(P)
    inv_tau = np.empty(P)
    beta = np.empty(P)
    s0 = np.empty(P)
    inv_tg = np.empty(P)
    vf = np.empty(P)
    for p in range(P):
        x[p] = x0[m]
        v[p] = v0[m]
        inv_tau[p] = 1.0 / params[p, 0]
        beta[p] = params[p, 1]
        s0[p] = params[p, 2]
        inv_tg[p] = 1.0 / params[p, 3]
        vf[p] = params[p, 4]
    lm = ll[m]
    am = alpha[m]
    dtm = dt[m]
    for j in range(1, n[m]):
        xlj = xl[m, j - 1]
        vlj = vl[m, j - 1]
        x_next = xl[m, j] - lm - s_meas[m, j]
        vm = v_meas[m, j]
        for p in range(P):
            xn, vn, an = advance_vehicle(
                x[p],
                v[p],
                xlj,
                vlj,
                lm,
                s0[p],
                inv_tg[p],
                vf[p],
                inv_tau[p],
                beta[p],
                0.0,
                0.0,
                False,
                -np.inf,
                np.inf,
                dtm,
                False,
                False,
            )
            x[p] = xn
            v[p] = vn
            ds = x_next - xn
            dv = vn - vm
            J[p] += ds * ds + am * dv * dv
    for p in range(P):
        out[p] = J[p] if np.isfinite(J[p]) else np.inf


@njit(cache=True, fastmath=_FASTMATH, error_model="numpy")
def pair_cost_reset(m, params, out, x0, v0, xl, vl, ll, s_meas, v_meas, n, dt, alpha, every):  # pragma: no cover
    """J with the simulated follower reset to the measured state every ``every`` samples."""
    P = params.shape[0]
    x = np.empty(P)
    v = np.empty(P)
    J = np.zeros(P)
    for p in range(P):
        x[p] = x0[m]
        v[p] = v0[m]
    lm = ll[m]
    am = alpha[m]
    dtm = dt[m]
    for j in range(1, n[m]):
        xlj = xl[m, j - 1]
        vlj = vl[m, j - 1]
        if (j - 1) % every == 0:
            for p in range(P):
                x[p] = xlj - lm - s_meas[m, j - 1]
                v[p] = v_meas[m, j - 1]
        x_next = xl[m, j] - lm - s_meas[m, j]
        vm = v_meas[m, j]
        for p in range(P):
            xn, vn, an = advance_vehicle(
                x[p],
                v[p],
                xlj,
                vlj,
                lm,
                params[p, 2],
                1.0 / params[p, 3],
                params[p, 4],
                1.0 / params[p, 0],
                params[p, 1],
                0.0,
                0.0,
                False,
                -np.inf,
                np.inf,
                dtm,
                False,
                False,
            )
            x[p] = xn
            v[p] = vn
            ds = x_next - xn
            dv = vn - vm
            J[p] += ds * ds + am * dv * dv
    for p in range(P):
        out[p] = J[p] if np.isfinite(J[p]) else np.inf


@njit(cache=True)
def reset_costs(params, x0, v0, xl, vl, ll, s_meas, v_meas, n, dt, alpha, every, out):  # pragma: no cover - compiled
    for m in range(params.shape[0]):
        pair_cost_reset(m, params[m], out[m], x0, v0, xl, vl, ll, s_meas, v_meas, n, dt, alpha, every)


@njit(cache=True)
def population_costs(params, x0, v0, xl, vl, ll, s_meas, v_meas, n, dt, alpha, out):  # pragma: no cover - compiled
    """``out[m, p]`` = J of pair m for ``params[m, p]`` (M, P, 5)."""
    for m in range(params.shape[0]):
        pair_cost(m, params[m], out[m], x0, v0, xl, vl, ll, s_meas, v_meas, n, dt, alpha)
