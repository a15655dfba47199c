"""Followers of one car-following law driven by given (measured) leader trajectories, batched over pairs.

Each pair m: the follower starts at (x0[m], v0[m]) and is advanced from sample j - 1 to j with the
law's acceleration (:func:`gsom_env.micro.laws.law_accel`, the function the ring step calls) at
its gap to the leader's position and speed at j - 1, then the ring simulator's ballistic update
(:func:`gsom_env.micro.ring.ballistic_step`), for ``n[m]`` samples at interval ``dt[m]``. This is
the rollout of the Appendix B calibration (the objective's kernel, :mod:`gsom_env.recon.law_cost`,
does the same per population member) and the generator of synthetic car-following data.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .laws import KERNEL_SLOTS, law_accel, law_by_name, set_kernel_slots
from .ring import _FASTMATH, ballistic_step

__all__ = ["follow_leader"]


@njit(cache=True, fastmath=_FASTMATH, error_model="numpy")
def _follow_kernel(law, params, x0, v0, xl, vl, ll, n, dt, x_out, v_out):  # pragma: no cover - compiled
    kpk = np.empty((KERNEL_SLOTS, 1))
    for m in range(params.shape[0]):
        set_kernel_slots(law, params[m], kpk, 0)
        x = x0[m]
        v = v0[m]
        x_out[m, 0] = x
        v_out[m, 0] = v
        for j in range(1, x_out.shape[1]):
            if j < n[m]:
                a = law_accel(law, xl[m, j - 1] - x - ll[m], v, vl[m, j - 1], kpk, 0)
                x, v, _ = ballistic_step(x, v, a, dt[m])
            x_out[m, j] = x
            v_out[m, j] = v


def follow_leader(params, x0_m, v0_mps, leader_x_m, leader_v_mps, leader_length_m, n=None, dt_s=0.1, *, law="ovm"):
    """Follower trajectories (x, v), each (M, K).

    Args:
        params: (M, F) rows of the law's fields in its order (``LAWS[law].fields``; OVM: tau_s,
            beta_per_s, s0_m, time_gap_s, v_free_mps; IDM: v_free_mps, time_gap_s, s0_m, a_mps2,
            b_mps2, delta).
        x0_m, v0_mps: (M,) initial follower state.
        leader_x_m, leader_v_mps: (M, K) leader samples.
        leader_length_m: (M,) or scalar.
        n: (M,) valid samples per pair (default K); beyond it the last state is held.
        dt_s: (M,) or scalar sampling interval.
        law: the car-following law's name (``"ovm"``, ``"idm"``).
    """
    spec = law_by_name(law)
    xl = np.ascontiguousarray(np.atleast_2d(leader_x_m), dtype=np.float64)
    vl = np.ascontiguousarray(np.atleast_2d(leader_v_mps), dtype=np.float64)
    M, K = xl.shape
    params = np.ascontiguousarray(np.atleast_2d(params), dtype=np.float64)
    F = len(spec.fields)
    if params.shape != (M, F):
        raise ValueError(f"params must be (num_pairs={M}, {F}: {', '.join(spec.fields)}), got {params.shape}")
    bc = lambda a, dtype=np.float64: np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype), (M,)))  # noqa: E731
    n = bc(K if n is None else n, np.int64)
    x = np.empty((M, K))
    v = np.empty((M, K))
    _follow_kernel(spec.code, params, bc(x0_m), bc(v0_mps), xl, vl, bc(leader_length_m), n, bc(dt_s), x, v)
    return x, v
