"""Obviously-correct, slow references for the micro kernels: one Python loop per vehicle."""

import math


def ballistic_reference(pos, speed, acc, dt):
    """Every vehicle moved one step at its constant acceleration, the speed kept >= 0 (a vehicle
    that stops inside the step covers v^2 / (2|a|)). Returns (new_pos, new_speed, new_accel)."""
    new_pos, new_speed, new_acc = list(pos), list(speed), list(acc)
    for k in range(len(pos)):
        v, a = speed[k], acc[k]
        if v + a * dt < 0:
            new_pos[k] = pos[k] + (v * v / (-2.0 * a) if a < 0 else 0.0)
            new_speed[k] = 0.0
            new_acc[k] = -v / dt
        else:
            new_speed[k] = v + a * dt
            new_pos[k] = pos[k] + 0.5 * (v + new_speed[k]) * dt
    return new_pos, new_speed, new_acc


def ring_step_reference(
    pos, speed, accel, params, ring_length, dt, controlled=None, ext=None, noise=None, amin=-math.inf, amax=math.inf
):
    """Step one env (lists of floats) exactly as DESIGN 2.1 and gsom_env.micro.ring document.

    Returns (new_pos, new_speed, new_accel, gaps_after, collided)."""
    n = len(pos)
    tau, beta, s0, T, vf, length = params
    acc = [0.0] * n
    for k in range(n):
        leader = (k + 1) % n
        dx = pos[leader] - pos[k] + (ring_length if leader == 0 else 0.0)
        gap = dx - length[leader]
        if controlled is not None and controlled[k]:
            a = ext[k]
        else:
            v_opt = max(0.0, min(vf[k], (gap - s0[k]) / T[k]))
            a = (v_opt - speed[k]) / tau[k] + beta[k] * (speed[leader] - speed[k])
            if noise is not None:
                a += noise[k]
        acc[k] = min(max(a, amin), amax)
    new_pos, new_speed, new_acc = ballistic_reference(pos, speed, acc, dt)
    gaps = []
    for k in range(n):
        leader = (k + 1) % n
        gaps.append(new_pos[leader] - new_pos[k] + (ring_length if leader == 0 else 0.0) - length[leader])
    return new_pos, new_speed, new_acc, gaps, min(gaps) < 0


def brake_step_reference(pos, speed, params, ring_length, dt, amin, amax, min_gap, controlled, ext, noise):
    """One env's step with the humans' emergency brake (gsom_env.micro.ring, step_ring_block):
    a human's acceleration is clip(a, amin, min(amax, max((u_safe - v) / dt, amin))), u_safe the
    safe-velocity law of gsom_env.micro.safety written out here; ``capped`` where that lowered it.

    Returns (new_pos, new_speed, new_accel, capped)."""
    n = len(pos)
    tau, beta, s0, T, vf, length = params
    b = -amin
    acc, capped = [0.0] * n, [False] * n
    for k in range(n):
        leader = (k + 1) % n
        gap = pos[leader] - pos[k] + (ring_length if leader == 0 else 0.0) - length[leader]
        v, vl = speed[k], speed[leader]
        v_opt = max(0.0, min(vf[k], (gap - s0[k]) / T[k]))
        a = (v_opt - v) / tau[k] + beta[k] * (vl - v) + noise[k]
        room = gap + vl * vl / (2.0 * b) - min_gap - 0.5 * v * dt
        disc = 0.25 * dt * dt + 2.0 * room / b
        u_safe = max(b * (math.sqrt(disc) - 0.5 * dt), 0.0) if disc > 0 else 0.0
        top = max(min(amax, (u_safe - v) / dt), amin)
        plain = min(max(a, amin), amax)
        capped[k] = top < plain
        acc[k] = min(max(ext[k], amin), amax) if controlled[k] else min(plain, top)
    new_pos, new_speed, new_acc = ballistic_reference(pos, speed, acc, dt)
    return new_pos, new_speed, new_acc, capped
