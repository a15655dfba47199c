"""AV actions -> accelerations: the action modes and the failsafe (pure functions).

Per AV slot, an action a in [-1, 1] (clipped) becomes a commanded acceleration:

- ``accel`` (default): a x max_accel_mps2 for a > 0, a x max_decel_mps2 for a < 0;
- ``speed``: target speed v_t = (a + 1) / 2 x speed_scale, tracked as (v_t - v) / speed_tracking_s;
- ``speed_offset``: v_t = the AV's own mean speed over obs_mean_speed_s + a x speed_offset_mps,
  clipped to [0, speed_scale], tracked the same way (the structure of PI with saturation);
- ``pi_residual``: PI with saturation (Stern et al. 2018) computed inside the env at every step,
  its speed command shifted by a x speed_offset_mps: with U the AV's own mean speed over
  obs_mean_speed_s (38 s), v_target = U + 1 m/s x clip((gap - 7) / 23, 0, 1),
  alpha = clip((gap - max(2 (v_l - v), 4)) / 2, 0, 1), beta = 1 - alpha / 2,
  v_cmd <- beta (alpha v_target + (1 - alpha) v_l) + (1 - beta) v_cmd (starting at the AV's speed),
  and the acceleration (max(v_cmd + a x speed_offset_mps, 0) - v) / dt, as the controller tracks it.
  Action 0 is PI with saturation itself; with ``action_repeat`` the policy adjusts it at a lower
  rate while PI keeps running at every step;

the tracked modes bounded to [-max_decel_mps2, max_accel_mps2]. With ``av_failsafe =
"safe_velocity"`` (default) the command is then capped, in every mode, so that the next speed is
at most the safe speed of :mod:`gsom_env.micro.safety` (the AV can stop behind its leader's
stopping point whatever the leader does, the step's own travel included, the leader braking at
the humans' limit -accel_bounds_mps2[0]) and at most ``speed_scale``:
a = min(a_cmd, (u_safe - v) / dt). The physics then bounds every vehicle to accel_bounds_mps2.
The commanded acceleration is kept, so the reward can price how much the failsafe overrode.

:func:`check_actions` validates an action batch in Python before any of this runs: exact shape,
finite values (or replaced by 0 and counted with ``nan_action="zero"``).
"""

from __future__ import annotations

import numpy as np
from numba import njit, vectorize

from ..errors import GsomError
from ..jitopts import NO_REFCOUNT
from ..micro.safety import safe_speed_scalar

__all__ = [
    "av_accelerations_block",
    "check_actions",
    "decode_action_scalar",
    "pi_command_scalar",
    "pi_command",
    "PI_G_L",
    "PI_G_U",
    "PI_V_CATCH",
    "PI_GAMMA",
]


@njit(cache=True, inline="always")
def decode_action_scalar(a, v, mean_speed, mode, max_accel, max_decel, v_scale, offset, tau_track):  # pragma: no cover
    """Commanded acceleration (m/s^2) of one AV for action ``a`` (module doc); scalars only."""
    a = min(max(a, -1.0), 1.0)
    if mode == 0:
        return a * max_accel if a > 0.0 else a * max_decel
    if mode == 1:
        v_t = 0.5 * (a + 1.0) * v_scale
    else:
        v_t = min(max(mean_speed + a * offset, 0.0), v_scale)
    return min(max((v_t - v) / tau_track, -max_decel), max_accel)


PI_G_L, PI_G_U, PI_V_CATCH, PI_GAMMA = 7.0, 30.0, 1.0, 2.0  # PI with saturation (Stern et al. 2018)


def _pi_command(v, v_lead, gap, mean_speed, previous):
    """PI with saturation's next speed command (m/s) from its previous one (module doc)."""
    v_target = mean_speed + PI_V_CATCH * min(max((gap - PI_G_L) / (PI_G_U - PI_G_L), 0.0), 1.0)
    alpha = min(max((gap - max(2.0 * (v_lead - v), 4.0)) / PI_GAMMA, 0.0), 1.0)
    beta = 1.0 - 0.5 * alpha
    return beta * (alpha * v_target + (1.0 - alpha) * v_lead) + (1.0 - beta) * previous


# the one formula, compiled for the kernel and as a numpy ufunc for the controller (agents.controllers)
pi_command_scalar = njit(cache=True, inline="always")(_pi_command)
pi_command = vectorize(["float64(float64, float64, float64, float64, float64)"], cache=True)(_pi_command)


@njit(cache=True, error_model="numpy", **NO_REFCOUNT)
def av_accelerations_block(ids, lo, hi, live, r, av, sp):  # pragma: no cover - compiled
    """Write the applied acceleration of every AV of the envs ``ids[lo:hi]`` with ``live[e]`` into
    ``av.ext_accel`` (the commanded one into ``av.commanded``)."""
    speed, gap = r.speed_mps, r.gap_m
    av_idx, actions, mem_mean, commanded, ext = av.av_idx, av.actions, av.mem_mean, av.commanded, av.ext_accel
    pi_cmd = av.pi_cmd
    n = speed.shape[1]
    for t in range(lo, hi):
        e = ids[t]
        if not live[e]:
            continue
        for q in range(av_idx.shape[1]):
            j = av_idx[e, q]
            if j < 0:
                continue
            v = speed[e, j]
            if sp.action_mode == 3:
                ld = j + 1 if j + 1 < n else 0
                c = pi_command_scalar(v, speed[e, ld], gap[e, j], mem_mean[e, q], pi_cmd[e, q])
                pi_cmd[e, q] = c
                act = min(max(actions[e, q], -1.0), 1.0)
                a = min(max((max(c + act * sp.offset_mps, 0.0) - v) / sp.dt, -sp.max_decel), sp.max_accel)
            else:
                a = decode_action_scalar(
                    actions[e, q],
                    v,
                    mem_mean[e, q],
                    sp.action_mode,
                    sp.max_accel,
                    sp.max_decel,
                    sp.v_scale,
                    sp.offset_mps,
                    sp.tau_track,
                )
            commanded[e, q] = a
            if sp.failsafe:
                ld = j + 1 if j + 1 < n else 0
                u = safe_speed_scalar(
                    gap[e, j], v, speed[e, ld], sp.max_decel, sp.human_decel, sp.min_gap, sp.dt, sp.v_scale
                )
                a = min(a, (u - v) / sp.dt)
            ext[e, j] = a


def check_actions(actions, num_envs: int, slots: int, nan_mode: str) -> tuple[np.ndarray, np.ndarray | None]:
    """(E, slots) float64 actions and the count of non-finite values per env (None when all are finite).

    Accepted shapes: exactly (E, slots), or (E,) when there is one slot. Anything else (e.g. a
    transposed array) raises instead of scrambling commands."""
    a = np.asarray(actions)
    if a.dtype.kind not in "biuf":  # bool, int, unsigned, float (dtype.kind is cheap; issubdtype is not)
        raise GsomError(f"actions must be numbers, got dtype {a.dtype}")
    if a.shape == (num_envs, slots):
        pass
    elif slots == 1 and a.shape == (num_envs,):
        a = a.reshape(num_envs, 1)
    else:
        raise GsomError(
            f"actions have shape {a.shape}; expected ({num_envs}, {slots}): one row per env, one value in "
            "[-1, 1] per AV slot"
        )
    if a.dtype.kind != "f" or np.isfinite(a).all():  # the common case: no copy beyond the dtype's
        return a.astype(np.float64, copy=False), None
    a = a.astype(np.float64)
    finite = np.isfinite(a)
    if nan_mode == "raise":
        e, q = np.argwhere(~finite)[0]
        raise GsomError(
            f"action [{e}, {q}] is {a[e, q]}: actions must be finite numbers in [-1, 1] (or set config "
            "nan_action='zero' to replace and count them)"
        )
    return np.where(finite, a, 0.0), (~finite).sum(axis=1)
