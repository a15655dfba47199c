"""The safe-velocity law: the largest next speed from which a vehicle can still stop behind the
point where its leader would stop, whatever the leader does (written once; the env's AV failsafe
and the classic controllers use it).

One step of length dt at constant acceleration takes the follower from v to u = v + a dt over
(v + u) dt / 2 (ballistic, as the simulator integrates). Braking at b_f afterwards, it stops
u^2 / (2 b_f) further on. The leader's stopping point x_l + v_l^2 / (2 b_l) never moves back
while its deceleration is at most b_l (d/dt = v_l (1 + a_l / b_l) >= 0), so it bounds every
future leader position. Safe: the follower's stopping point stays s_min behind it,

    (v + u) dt / 2 + u^2 / (2 b) <= g + v_l^2 / (2 b_l) - s_min,       b = min(b_f, b_l),

with g the current net gap. Planning with b <= b_l keeps the closest approach of the two
braking vehicles at one of the two ends (now, or both stopped), so the condition at the step
times is sufficient. Solved for u:

    u_safe = b (-dt / 2 + sqrt(dt^2 / 4 + 2 (g + v_l^2 / (2 b_l) - s_min - v dt / 2) / b))

(0 when the radicand gives less: brake to a stop), then capped at the speed limit ``v_cap``.
If the condition held at the previous step, braking at b keeps it, so the cap is always
reachable with the vehicle's braking; bounded below by 0 and above by ``v_cap``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["safe_speed_scalar", "safe_speed", "safe_accel"]


@njit(cache=True, inline="always")
def safe_speed_scalar(
    gap_m, speed_mps, leader_speed_mps, decel_mps2, leader_decel_mps2, min_gap_m, dt_s, v_cap_mps
):  # pragma: no cover - compiled
    """u_safe (m/s) of the module doc for one vehicle."""
    b = min(decel_mps2, leader_decel_mps2)
    room = gap_m + leader_speed_mps * leader_speed_mps / (2.0 * leader_decel_mps2) - min_gap_m - 0.5 * speed_mps * dt_s
    disc = 0.25 * dt_s * dt_s + 2.0 * room / b
    u = b * (math.sqrt(disc) - 0.5 * dt_s) if disc > 0.0 else 0.0
    return min(max(u, 0.0), v_cap_mps)


def safe_speed(gap_m, speed_mps, leader_speed_mps, decel_mps2, leader_decel_mps2, min_gap_m, dt_s, v_cap_mps=np.inf):
    """Numpy form of :func:`safe_speed_scalar` (broadcasting arrays)."""
    b = np.minimum(decel_mps2, leader_decel_mps2)
    room = (
        np.asarray(gap_m)
        + np.asarray(leader_speed_mps) ** 2 / (2.0 * leader_decel_mps2)
        - min_gap_m
        - 0.5 * np.asarray(speed_mps) * dt_s
    )
    disc = 0.25 * dt_s * dt_s + 2.0 * room / b
    u = np.where(disc > 0, b * (np.sqrt(np.maximum(disc, 0.0)) - 0.5 * dt_s), 0.0)
    return np.clip(u, 0.0, v_cap_mps)


def safe_accel(
    accel_mps2, gap_m, speed_mps, leader_speed_mps, decel_mps2, leader_decel_mps2, min_gap_m, dt_s, v_cap_mps=np.inf
):
    """``accel_mps2`` capped so that the next speed is at most the safe speed: min(a, (u_safe - v) / dt)."""
    u = safe_speed(gap_m, speed_mps, leader_speed_mps, decel_mps2, leader_decel_mps2, min_gap_m, dt_s, v_cap_mps)
    return np.minimum(accel_mps2, (u - np.asarray(speed_mps)) / dt_s)
