"""The Appendix B objective J of one car-following pair for a population of parameter vectors of
one car-following law (OVM or IDM, :mod:`gsom_env.micro.laws`).

The follower is simulated from its measured initial state, driven by the measured leader: at each
sample j - 1 its acceleration is the law's (:func:`gsom_env.micro.laws.law_accel`, the function
the ring step calls) at its simulated gap to the measured leader, then the ring simulator's
ballistic update (:func:`gsom_env.micro.ring.ballistic_step`, speed kept >= 0) to sample j at the
pair's interval dt, and

    J = sum_{j=1}^{n-1} (s_hat_j - s_j)^2 + alpha (v_hat_j - v_j)^2,   alpha = (mean s / mean v)^2

(s in m, v in m/s, J in m^2). ``s_hat_j - s_j = x_meas_j - x_hat_j`` where x_meas is the follower
position that reproduces the measured gap. A non-finite J (it cannot happen for finite data and
parameters inside the search box) is returned as +inf so a search never keeps it.

A parameter vector holds the law's *calibrated* fields (``fields[d]``: the index in the law's
field order of parameter d); the law's other fields keep their value in ``base`` (the full field
vector, e.g. IDM's delta = 4). Each vector becomes the law's kernel slots by
:func:`gsom_env.micro.laws.set_kernel_slots`, one population member per slot column, so the
population is the inner loop over contiguous slots (independent lanes, vectorised by the
compiler); one call costs n x P vehicle updates.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..micro.laws import IDM, KERNEL_SLOTS, OVM, law_accel, set_kernel_slots
from ..micro.ring import _FASTMATH, ballistic_step

__all__ = ["pair_cost", "population_costs", "population_slots"]


@njit(cache=True)
def population_slots(law, fields, base, params, kpk):  # pragma: no cover - compiled
    """Kernel slots ``kpk`` (KERNEL_SLOTS, P) of the P parameter vectors ``params`` (P, D): member p's
    full field vector is ``base`` with ``base[fields[d]] = params[p, d]``."""
    vals = base.copy()
    for p in range(params.shape[0]):
        for d in range(fields.size):
            vals[fields[d]] = params[p, d]
        set_kernel_slots(law, vals, kpk, p)


@njit(inline="always", fastmath=_FASTMATH, error_model="numpy")
def _rollout_cost(law, kpk, x, v, J, m, xl, vl, ll, s_meas, v_meas, n, dt, alpha):  # pragma: no cover - compiled
    P = x.size
    lm = ll[m]
    am = alpha[m]
    dtm = dt[m]
    for j in range(1, n[m]):
        xlj = xl[m, j - 1]
        vlj = vl[m, j - 1]
        x_next = xl[m, j] - lm - s_meas[m, j]
        vm = v_meas[m, j]
        for p in range(P):
            a = law_accel(law, xlj - x[p] - lm, v[p], vlj, kpk, p)
            xn, vn, an = ballistic_step(x[p], v[p], a, dtm)
            x[p] = xn
            v[p] = vn
            ds = x_next - xn
            dv = vn - vm
            J[p] += ds * ds + am * dv * dv


@njit(cache=True, fastmath=_FASTMATH, error_model="numpy")
def pair_cost(law, fields, base, m, params, out, x0, v0, xl, vl, ll, s_meas, v_meas, n, dt, alpha):
    # pragma: no cover - compiled
    """``out[p]`` = J of pair m for ``params[p]`` (P, D), the calibrated fields of ``law`` (module doc).

    Pair arrays: ``x0, v0, ll, n, dt, alpha`` (M,); ``xl, vl, s_meas, v_meas`` (M, K) padded."""
    P = params.shape[0]
    kpk = np.empty((KERNEL_SLOTS, P))
    population_slots(law, fields, base, params, kpk)
    x = np.full(P, x0[m])
    v = np.full(P, v0[m])
    J = np.zeros(P)
    # one loop per law, each with its code a constant: the law's branch folds away
    if law == OVM:
        _rollout_cost(OVM, kpk, x, v, J, m, xl, vl, ll, s_meas, v_meas, n, dt, alpha)
    else:
        _rollout_cost(IDM, kpk, x, v, J, m, xl, vl, ll, s_meas, v_meas, n, dt, alpha)
    for p in range(P):
        out[p] = J[p] if np.isfinite(J[p]) else np.inf


@njit(cache=True)
def population_costs(law, fields, base, params, x0, v0, xl, vl, ll, s_meas, v_meas, n, dt, alpha, out):
    # pragma: no cover - compiled
    """``out[m, p]`` = J of pair m for ``params[m, p]`` (M, P, D)."""
    for m in range(params.shape[0]):
        pair_cost(law, fields, base, m, params[m], out[m], x0, v0, xl, vl, ll, s_meas, v_meas, n, dt, alpha)
