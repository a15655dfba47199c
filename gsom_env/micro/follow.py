"""OVM followers driven by given (measured) leader trajectories, batched over pairs.

Each pair m: the follower starts at (x0[m], v0[m]) and is advanced with the ring simulator's
own vehicle update (:func:`gsom_env.micro.ring.advance_vehicle`) from sample j - 1 to j using
the leader's position and speed at j - 1, for ``n[m]`` samples at interval ``dt[m]``. This is
the rollout of the Appendix B calibration and the generator of synthetic car-following data.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .ring import _FASTMATH, advance_vehicle

__all__ = ["follow_leader"]


@njit(cache=True, fastmath=_FASTMATH, error_model="numpy")
def _follow_kernel(params, x0, v0, xl, vl, ll, n, dt, x_out, v_out):  # pragma: no cover - compiled
    for m in range(params.shape[0]):
        x = x0[m]
        v = v0[m]
        x_out[m, 0] = x
        v_out[m, 0] = v
        for j in range(1, x_out.shape[1]):
            if j < n[m]:
                x, v, a = advance_vehicle(
                    x,
                    v,
                    xl[m, j - 1],
                    vl[m, j - 1],
                    ll[m],
                    params[m, 2],
                    1.0 / params[m, 3],
                    params[m, 4],
                    1.0 / params[m, 0],
                    params[m, 1],
                    0.0,
                    0.0,
                    False,
                    -np.inf,
                    np.inf,
                    dt[m],
                    False,
                    False,
                )
            x_out[m, j] = x
            v_out[m, j] = v


def follow_leader(params, x0_m, v0_mps, leader_x_m, leader_v_mps, leader_length_m, n=None, dt_s=0.1):
    """Follower trajectories (x, v), each (M, K).

    Args:
        params: (M, 5) rows of (tau_s, beta_per_s, s0_m, time_gap_s, v_free_mps).
        x0_m, v0_mps: (M,) initial follower state.
        leader_x_m, leader_v_mps: (M, K) leader samples.
        leader_length_m: (M,) or scalar.
        n: (M,) valid samples per pair (default K); beyond it the last state is held.
        dt_s: (M,) or scalar sampling interval.
    """
    xl = np.ascontiguousarray(np.atleast_2d(leader_x_m), dtype=np.float64)
    vl = np.ascontiguousarray(np.atleast_2d(leader_v_mps), dtype=np.float64)
    M, K = xl.shape
    params = np.ascontiguousarray(np.atleast_2d(params), dtype=np.float64)
    if params.shape != (M, 5):
        raise ValueError(f"params must be (num_pairs={M}, 5), got {params.shape}")
    bc = lambda a, dtype=np.float64: np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype), (M,)))  # noqa: E731
    n = bc(K if n is None else n, np.int64)
    x = np.empty((M, K))
    v = np.empty((M, K))
    _follow_kernel(params, bc(x0_m), bc(v0_mps), xl, vl, bc(leader_length_m), n, bc(dt_s), x, v)
    return x, v
