"""Streaming Edie: cell totals accumulated online, one simulation step at a time.

Between two steps each vehicle moves forward (speed >= 0) from x to x + d, taken as linear in
time over the step, exactly as offline Edie interpolates between samples. With cell durations
a whole number of steps, a step never crosses a time boundary, so only space boundaries split
it: the piece of the step inside cell i adds its distance and its time (dt x distance / d) to
the cell totals T_i, X_i and to the vehicle's own T_ki, X_ki (needed for the cell attribute).
A stopped vehicle adds dt to its cell. Cost: O(vehicles) per step; nothing of the history is
re-reconstructed. Ring cells are [i dx, (i + 1) dx) with the last one [ (n - 1) dx, L ).

Optionally it also accumulates, per vehicle and cell, the sample sums of the data-driven
features (DESIGN 2.7): count, speed, speed^2, accel, accel^2, jerk, |jerk|, jerk^2, where each
step's new state is one sample and jerk is the backward difference of acceleration.

``tests/recon/test_streaming.py`` shows it equals offline Edie of the recorded trajectory.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["stream_step", "N_FEATURE_SUMS"]

N_FEATURE_SUMS = 8


@njit(cache=True, error_model="numpy")
def stream_step(pos_prev, pos, speed, accel, accel_prev, ring, n_cells, dx, dt, tot_t, tot_x, veh_t, veh_x,
                feat, use_feat, step_distance):  # pragma: no cover - compiled
    """Add one step of every vehicle of every env to the current cell row (see module doc).

    Shapes: pos_prev, pos, speed, accel, accel_prev (E, N); ring, n_cells (E,); tot_t, tot_x
    (E, n_x); veh_t, veh_x (E, N, n_x); feat (E, N, n_x, 8) when ``use_feat``; step_distance (E,)
    receives the total distance driven in the step. Envs outer, vehicles inner: an env's
    per-vehicle accumulators (row-major) stay in cache while its vehicles are streamed.
    """
    n_env, n_veh = pos.shape
    inv_dx = 1.0 / dx
    for e in range(n_env):
        L = ring[e]
        inv_L = 1.0 / L
        nc = n_cells[e]
        dist = 0.0
        for k in range(n_veh):
            x0 = pos_prev[e, k]
            d = pos[e, k] - x0
            if d < 0.0:
                d = 0.0
            dist += d
            xr = x0 - np.floor(x0 * inv_L) * L
            i = int(xr * inv_dx)
            if i >= nc:
                i = nc - 1
            if d == 0.0:
                tot_t[e, i] += dt
                veh_t[e, k, i] += dt
            else:
                rem = d
                p = xr
                rate = dt / d
                while True:
                    edge = (i + 1) * dx if i < nc - 1 else L
                    room = edge - p
                    if rem <= room:
                        tp = rate * rem
                        tot_t[e, i] += tp
                        tot_x[e, i] += rem
                        veh_t[e, k, i] += tp
                        veh_x[e, k, i] += rem
                        break
                    tp = rate * room
                    tot_t[e, i] += tp
                    tot_x[e, i] += room
                    veh_t[e, k, i] += tp
                    veh_x[e, k, i] += room
                    rem -= room
                    p = edge
                    i += 1
                    if i == nc:
                        i = 0
                        p = 0.0
            if use_feat:
                xn = pos[e, k] - np.floor(pos[e, k] * inv_L) * L
                c = int(xn / dx)
                if c >= nc:
                    c = nc - 1
                v = speed[e, k]
                a = accel[e, k]
                j = (a - accel_prev[e, k]) / dt
                feat[e, k, c, 0] += 1.0
                feat[e, k, c, 1] += v
                feat[e, k, c, 2] += v * v
                feat[e, k, c, 3] += a
                feat[e, k, c, 4] += a * a
                feat[e, k, c, 5] += j
                feat[e, k, c, 6] += abs(j)
                feat[e, k, c, 7] += j * j
        step_distance[e] = dist
