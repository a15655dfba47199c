"""The reward: named terms, each normalised, weighted by ``reward_weights``, summed.

``info["rewards"]`` holds the weighted terms; the reward is their sum. v_s is the speed scale
(``EnvConfig.speed_scale``), or the ring's uniform-flow speed v* with ``reward_speed_norm =
"equilibrium"`` (then speed - wave is the protocol's score unit, comparable across ring
lengths); "the latest row" is the last completed row of streaming Edie cells
(:mod:`gsom_env.recon.streaming`, ``cell_dx_m`` x ``cell_dt_s``).

| term | value (before its weight) | what it pays for |
|---|---|---|
| ``speed`` | + system mean speed / v_s: Edie speed of the step's strip, distance driven / (N dt) | throughput (q = rho v on a closed ring) |
| ``wave`` | - spatial std of the latest row's cell speeds / v_s | stop-and-go amplitude (macroscopic) |
| ``heterogeneity`` | - std of the latest row's omega / omega scale | a uniform cell attribute |
| ``accel`` | - mean over AVs of (a / max_decel)^2 | smooth AV driving |
| ``collision`` | - 1 in the step an env collides (the episode then terminates) | safety |
| ``uniformity`` | max(\\|v*\\| - \\|v - v*\\|, 0) / \\|v*\\| over all vehicles, v* the ring's uniform-flow speed (Flow's ``desired_velocity``) | every vehicle at the uniform-flow speed: damping and throughput at once, dense in time |
| ``failsafe`` | - mean over AVs of \\|a_cmd - a\\| / max_decel, how far the failsafe overrode the command | driving that does not lean on the safety layer |
| ``recon`` | - E_FD (%) of V(rho, omega) on the latest row / 100 (population FD) | traffic the macroscopic model describes |
| ``fd_spread`` | - RMS over the latest row's cells of (v - V(rho)) / v_s, V the population FD | an FD scatter close to one curve |
| ``speed_std`` | - std of the vehicles' speeds now / v_s | the protocol's stop-and-go measure, microscopic: it also sees oscillations shorter than a cell row |
| ``action`` | - mean over AVs of abs(a), a the policy's action clipped to [-1, 1] | a residual policy (``pi_residual``) that leaves its base controller alone unless changing it pays: the absolute value (not a^2) pulls a small offset all the way to 0, so the policy's steady state is its base controller's |

``speed`` - ``speed_std`` with ``reward_speed_norm="equilibrium"`` is the protocol's episode
score, step by step.

With ``action_repeat`` k > 1 an action holds for k steps and its reward (and every term) is the
sum over them. Defaults (speed 1, wave 0.5, accel 0.05, collision 10, the rest 0) make a wave-damping controller
score above uncontrolled traffic (``tests/envs/test_ring_env.py``). The episode statistics of the
evaluation protocol (speed, speed std, min gap, AV |accel| and |jerk|, fuel, braking events,
failsafe use, wave amplitude) are accumulated in the same pass.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .metrics import BRAKE_THRESHOLD_MPS2, fuel_rate_scalar

__all__ = ["reward_block"]


@njit(cache=True, error_model="numpy")
def reward_block(ids, lo, hi, live, r, av, rec, ep, out, accel_prev, sp):  # pragma: no cover - compiled
    """Reward terms of the envs ``ids[lo:hi]`` with ``live[e]`` after their step, and their running
    episode statistics."""
    # arrays taken out of the tuples once per block (no reference counting per env)
    speed = r.speed_mps
    accel = r.accel_mps2
    min_gap_now = r.min_gap_m
    av_idx, commanded, ext_accel, braking_state, actions = av.av_idx, av.commanded, av.ext_accel, av.braking, av.actions
    row_stats, step_distance = rec.row_stats, rec.step_distance
    v_eq, stats = ep.v_eq, ep.stats
    t_out, reward, terminated = out.terms, out.reward, out.terminated
    w = sp.weights
    n_veh = speed.shape[1]
    dt = sp.dt
    for tt in range(lo, hi):
        e = ids[tt]
        if not live[e]:
            continue
        s = 0.0
        s2 = 0.0
        dev2 = 0.0
        fuel = 0.0
        ve = v_eq[e]
        for k in range(n_veh):
            v = speed[e, k]
            s += v
            s2 += v * v
            dev2 += (v - ve) * (v - ve)
            fuel += fuel_rate_scalar(v, accel[e, k])
        m = s / n_veh
        std = np.sqrt(max(s2 / n_veh - m * m, 0.0))
        mean_speed = step_distance[e] / (n_veh * dt)
        na = 0
        pen = 0.0
        aa = 0.0
        jj = 0.0
        fs = 0.0
        act2 = 0.0
        brakes = 0.0
        for q in range(av_idx.shape[1]):
            j = av_idx[e, q]
            if j >= 0:
                a = accel[e, j]
                na += 1
                pen += (a / sp.max_decel) ** 2
                aa += abs(a)
                jj += abs(a - accel_prev[e, j]) / dt
                fs += abs(commanded[e, q] - ext_accel[e, j]) / sp.max_decel
                act = min(max(actions[e, q], -1.0), 1.0)
                act2 += abs(act)
                braking = a < -BRAKE_THRESHOLD_MPS2
                if braking and not braking_state[e, q]:
                    brakes += 1.0
                braking_state[e, q] = braking
        if na > 0:
            pen /= na
            aa /= na
            jj /= na
            fs /= na
            act2 /= na
        vn = ve if sp.norm_by_equilibrium and ve > 0.0 else sp.v_scale
        norm = np.sqrt(n_veh) * ve
        # added, not assigned: with action_repeat > 1 a decision's reward sums its steps (zeroed by the core)
        t0 = w[0] * mean_speed / vn
        t1 = -w[1] * row_stats[e, 0] / vn
        t2 = -w[2] * row_stats[e, 1] / sp.om_scale
        t3 = -w[3] * pen
        t4 = -w[4] * (1.0 if terminated[e] else 0.0)
        t5 = w[5] * max(norm - np.sqrt(dev2), 0.0) / norm if norm > 0 else 0.0
        t6 = -w[6] * fs
        t7 = -w[7] * row_stats[e, 2] / 100.0
        t8 = -w[8] * row_stats[e, 3] / vn
        t9 = -w[9] * std / vn
        t10 = -w[10] * act2
        t_out[e, 0] += t0
        t_out[e, 1] += t1
        t_out[e, 2] += t2
        t_out[e, 3] += t3
        t_out[e, 4] += t4
        t_out[e, 5] += t5
        t_out[e, 6] += t6
        t_out[e, 7] += t7
        t_out[e, 8] += t8
        t_out[e, 9] += t9
        t_out[e, 10] += t10
        reward[e] += t0 + t1 + t2 + t3 + t4 + t5 + t6 + t7 + t8 + t9 + t10
        stats[e, 0] += 1.0
        stats[e, 1] += mean_speed
        stats[e, 2] += std
        if min_gap_now[e] < stats[e, 3]:
            stats[e, 3] = min_gap_now[e]
        stats[e, 4] += aa
        stats[e, 5] += jj
        stats[e, 7] += fuel * dt
        stats[e, 8] += brakes
        stats[e, 9] += fs
        stats[e, 10] += row_stats[e, 0]
