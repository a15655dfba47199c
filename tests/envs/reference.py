"""Readable references for the env kernels (numpy, per the definitions in gsom_env.envs.core)."""

import numpy as np


def reward_terms_reference(core):
    """The five weighted reward terms, from the core's state after a step."""
    n = core.N
    mean_speed = core.step_distance / (n * core.dt)
    out = np.zeros((core.E, 6))
    for e in range(core.E):
        avs = [j for j in core.av_idx[e] if j >= 0]
        pen = np.mean([(core.accel[e, j] / core.cfg["max_decel_mps2"]) ** 2 for j in avs]) if avs else 0.0
        target = np.full(n, core.v_eq[e])
        uni = max(np.linalg.norm(target) - np.linalg.norm(core.speed[e] - target), 0) / np.linalg.norm(target)
        out[e] = [mean_speed[e] / core.v_max, -core.wave_std[e] / core.v_max,
                  -core.omega_spread[e] / core.om_scale, -pen, -float(core.terminated[e]), uni]
    return out * core.weights
