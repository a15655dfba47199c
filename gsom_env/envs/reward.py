"""The reward: named terms, each one compiled function, weighted by ``reward_weights``, summed.

``info["rewards"]`` holds the weighted terms; the reward is their sum. v_s is the speed scale
(``EnvConfig.speed_scale``), or the ring's uniform-flow speed v* with ``reward_speed_norm =
"equilibrium"`` (then speed - speed_std is the protocol's score unit, comparable across ring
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
| ``recon`` | - the predictive E_FD (%) of the latest row / 100 (``recon_error``'s, see the streaming module) | traffic the macroscopic model predicts |
| ``fd_spread`` | - RMS over the latest row's cells of (v - V_pop(rho)) / v_s, V_pop the population FD | an FD scatter close to one curve |
| ``speed_std`` | - std of the vehicles' speeds now / v_s | the protocol's stop-and-go measure, microscopic: it also sees oscillations shorter than a cell row |
| ``action`` | - mean over AVs of abs(a), a the policy's action clipped to [-1, 1] | a residual policy (``pi_residual``) that leaves its base controller alone unless changing it pays: the absolute value (not a^2) pulls a small offset all the way to 0 |
| ``time_gap`` | - mean over AVs of max(0, 0.8 s - gap / v) / 0.8 s, counted where v > 1 m/s (0 below) | following no closer than ISO 15622's smallest ACC time gap, the protocol's ``below_iso_share`` (docs/protocol.md): 0 at or above 0.8 s, 1 at a zero gap |

Every term is one compiled function of the step's :class:`TermInputs`, registered with
:func:`reward_term`; :data:`REWARD_TERMS` (their names, in kernel order) and the config's
:class:`~gsom_env.envs.config.RewardWeights` (one field per term: its default weight and help)
must agree (``tests/envs/test_reward_terms.py``). Adding a term: its weight field in
``RewardWeights``, its function here, its test.

With ``action_repeat`` k > 1 an action holds for k steps and its reward (and every term) is the
sum over them. The per-AV reward of the multi-agent env (``StepOutputs.agent_reward``) is, per
step, the reward with the terms that are means over the AVs (``accel``, ``failsafe``,
``action``, ``time_gap``) replaced by that AV's own value x their weight, summed over the same k
steps: with one AV it equals the reward, and with every slot filled the mean of the per-AV
rewards is the reward (each AV is paid for its own tailgating and failsafe use, not a share of
the fleet's). The episode statistics of
the evaluation protocol (speed, speed std, min gap, AV |accel| and |jerk|, fuel, braking events,
failsafe use and interventions, AV time gaps and time-to-collision, wave amplitude) are
accumulated in the same pass (:data:`gsom_env.envs.state.EP_FIELDS`).
"""

from __future__ import annotations

import collections
import warnings
from typing import NamedTuple

import numpy as np
from numba import literal_unroll, njit

from ..jitopts import NO_REFCOUNT
from ..recon.streaming import ROW
from .metrics import BRAKE_THRESHOLD_MPS2, fuel_rate_scalar
from .state import EP, TIME_GAP_BIN_S, TIME_GAP_BINS, TIME_GAP_PENDING

__all__ = [
    "reward_block",
    "reward_term",
    "REWARD_TERMS",
    "TERM_DOCS",
    "TermInputs",
    "T",
    "INTERVENTION_MPS2",
    "TIME_GAP_MIN_SPEED_MPS",
    "TIME_GAP_ISO_S",
]

# a tuple of compiled functions iterated with literal_unroll is "first-class function" typing,
# which numba flags as experimental; the loop is unrolled at compile time (direct calls)
warnings.filterwarnings("ignore", message="First-class function type feature is experimental")

INTERVENTION_MPS2 = 0.1  # a failsafe intervention: the applied acceleration differs from the command by more
TIME_GAP_MIN_SPEED_MPS = 1.0  # time gaps gap / v count above this speed
TIME_GAP_ISO_S = 0.8  # ISO 15622's smallest steady-state ACC time gap


class TermInputs(NamedTuple):
    """What the terms read, per env and step (computed once; units in the names)."""

    mean_speed_mps: float  # Edie speed of the step: distance driven / (N dt)
    speed_std_mps: float  # std of the vehicles' speeds now
    v_norm_mps: float  # v_s (module doc)
    uniformity: float  # max(|v*| - |v - v*|, 0) / |v*|
    wave_std_mps: float  # the latest row's spatial std of cell speeds
    omega_std: float  # its spatial std of omega
    omega_scale: float
    recon_pct: float  # the latest row's predictive E_FD (%)
    fd_dev_mps: float  # its RMS deviation from V_pop
    av_accel_sq: float  # mean over AVs of (a / max_decel)^2
    failsafe: float  # mean over AVs of |a_cmd - a| / max_decel
    action_abs: float  # mean over AVs of |clip(action, -1, 1)|
    time_gap_short: float  # mean over AVs of max(0, 0.8 s - gap / v) / 0.8 s (v > 1 m/s)
    collided: float  # 1.0 in the step the env collides


_NAMES: list[str] = []
_FUNCS: list = []
TERM_DOCS: dict[str, str] = {}


def reward_term(name: str, doc: str):
    """Register a reward term: a function ``TermInputs -> float`` (before its weight), compiled."""

    def register(fn):
        if name in _NAMES:
            raise ValueError(f"reward term {name!r} registered twice")
        compiled = njit(cache=True, inline="always")(fn)
        _NAMES.append(name)
        _FUNCS.append(compiled)
        TERM_DOCS[name] = doc
        return compiled

    return register


@reward_term("speed", "+ system mean speed / v_s")
def term_speed(c):  # pragma: no cover - compiled
    return c.mean_speed_mps / c.v_norm_mps


@reward_term("wave", "- spatial std of the latest row's cell speeds / v_s")
def term_wave(c):  # pragma: no cover - compiled
    return -c.wave_std_mps / c.v_norm_mps


@reward_term("heterogeneity", "- std of the latest row's omega / omega scale")
def term_heterogeneity(c):  # pragma: no cover - compiled
    return -c.omega_std / c.omega_scale


@reward_term("accel", "- mean over AVs of (a / max_decel)^2")
def term_accel(c):  # pragma: no cover - compiled
    return -c.av_accel_sq


@reward_term("collision", "- 1 in the step an env collides")
def term_collision(c):  # pragma: no cover - compiled
    return -c.collided


@reward_term("uniformity", "max(|v*| - |v - v*|, 0) / |v*| over all vehicles")
def term_uniformity(c):  # pragma: no cover - compiled
    return c.uniformity


@reward_term("failsafe", "- mean over AVs of |a_cmd - a| / max_decel")
def term_failsafe(c):  # pragma: no cover - compiled
    return -c.failsafe


@reward_term("recon", "- predictive E_FD (%) of the latest row / 100")
def term_recon(c):  # pragma: no cover - compiled
    return -c.recon_pct / 100.0


@reward_term("fd_spread", "- RMS of (v - V_pop(rho)) / v_s over the latest row's cells")
def term_fd_spread(c):  # pragma: no cover - compiled
    return -c.fd_dev_mps / c.v_norm_mps


@reward_term("speed_std", "- std of the vehicles' speeds now / v_s")
def term_speed_std(c):  # pragma: no cover - compiled
    return -c.speed_std_mps / c.v_norm_mps


@reward_term("action", "- mean over AVs of |action|")
def term_action(c):  # pragma: no cover - compiled
    return -c.action_abs


@reward_term("time_gap", "- mean over AVs of max(0, 0.8 s - gap / v) / 0.8 s (v > 1 m/s)")
def term_time_gap(c):  # pragma: no cover - compiled
    return -c.time_gap_short


REWARD_TERMS: tuple[str, ...] = tuple(_NAMES)
TERM_FUNCS = tuple(_FUNCS)
T = collections.namedtuple("TermIndex", REWARD_TERMS)(*range(len(REWARD_TERMS)))


@njit(cache=True, error_model="numpy", **NO_REFCOUNT)
def reward_block(ids, lo, hi, live, r, av, rec, ep, out, sp, acc):  # pragma: no cover - compiled
    """Reward terms, per-AV rewards and running episode statistics of the envs ``ids[lo:hi]``
    (ascending) with ``live[e]`` after their step. ``acc`` is (4, E) scratch."""
    speed, accel, gap = r.speed_mps, r.accel_mps2, r.gap_m
    min_gap_now, step_distance = r.min_gap_m, r.step_distance_m
    av_idx, commanded, ext_accel, braking_state, actions, a_prev = (
        av.av_idx,
        av.commanded,
        av.ext_accel,
        av.braking,
        av.actions,
        av.accel_prev,
    )
    row_stats = rec.row_stats
    v_eq, stats, tg_hist, tg_pend, tg_pend_n = (
        ep.v_eq,
        ep.stats,
        ep.time_gap_hist,
        ep.time_gap_pending,
        ep.time_gap_pending_n,
    )
    t_out, reward, agent, terminated = out.terms, out.reward, out.agent_reward, out.terminated
    w = sp.weights
    n_veh = speed.shape[1]
    dt = sp.dt
    # per-vehicle sums column by column over the env range ids[lo] .. ids[hi - 1] (contiguous 1-D
    # views: vectorised; envs of the range not in ids are summed too and never read)
    # (the views start at the range's first env and are indexed from 0: numba then needs no
    # wrap-around select and the loop vectorises)
    start, stop = ids[lo], ids[hi - 1] + 1
    m = stop - start
    S, S2, D2, FU, VEQ = (
        acc[0, start:stop],
        acc[1, start:stop],
        acc[2, start:stop],
        acc[3, start:stop],
        v_eq[start:stop],
    )
    for i in range(m):
        S[i] = 0.0
        S2[i] = 0.0
        D2[i] = 0.0
        FU[i] = 0.0
    for k in range(n_veh):
        V, AC = speed[start:stop, k], accel[start:stop, k]
        for i in range(m):
            v = V[i]
            dv = v - VEQ[i]
            S[i] += v
            S2[i] += v * v
            D2[i] += dv * dv
            FU[i] += fuel_rate_scalar(v, AC[i])
    S, S2, D2, FU = acc[0], acc[1], acc[2], acc[3]
    n_slot = av_idx.shape[1]
    for t in range(lo, hi):
        e = ids[t]
        if not live[e]:
            continue
        mean_v = S[e] / n_veh
        std = np.sqrt(max(S2[e] / n_veh - mean_v * mean_v, 0.0))
        ve = v_eq[e]
        na = 0
        pen = 0.0
        aa = 0.0
        jj = 0.0
        fs = 0.0
        act = 0.0
        short = 0.0
        brakes = 0.0
        for q in range(n_slot):
            j = av_idx[e, q]
            if j < 0:
                continue
            a = accel[e, j]
            na += 1
            pen += (a / sp.max_decel) ** 2
            aa += abs(a)
            jj += abs(a - a_prev[e, q]) / dt
            a_prev[e, q] = a
            diff = abs(commanded[e, q] - ext_accel[e, j]) if sp.external else 0.0
            fs += diff / sp.max_decel
            act += abs(min(max(actions[e, q], -1.0), 1.0))
            braking = a < -BRAKE_THRESHOLD_MPS2
            if braking and not braking_state[e, q]:
                brakes += 1.0
            braking_state[e, q] = braking
            # safety of this AV step (docs/protocol.md): interventions, time gap, time-to-collision
            stats[e, EP.av_steps] += 1.0
            if diff > INTERVENTION_MPS2 or (not sp.external and r.capped[e, j]):
                stats[e, EP.failsafe_interventions] += 1.0
            v = speed[e, j]
            g = gap[e, j]
            if v > TIME_GAP_MIN_SPEED_MPS:
                tg = g / v
                stats[e, EP.time_gap_n] += 1.0
                if tg < TIME_GAP_ISO_S:
                    stats[e, EP.time_gap_below] += 1.0
                    short += (TIME_GAP_ISO_S - max(tg, 0.0)) / TIME_GAP_ISO_S
                if tg < stats[e, EP.time_gap_min]:
                    stats[e, EP.time_gap_min] = tg
                b = int(tg / TIME_GAP_BIN_S) if tg > 0.0 else 0
                n_pend = tg_pend_n[e]
                tg_pend[e, n_pend] = min(b, TIME_GAP_BINS - 1)
                n_pend += 1
                if n_pend == TIME_GAP_PENDING:  # count the batch (state.TIME_GAP_PENDING)
                    for u in range(TIME_GAP_PENDING):
                        tg_hist[e, tg_pend[e, u]] += 1.0
                    n_pend = 0
                tg_pend_n[e] = n_pend
            vl = speed[e, j + 1] if j + 1 < n_veh else speed[e, 0]
            if v > vl:
                ttc = g / (v - vl)
                if ttc < stats[e, EP.ttc_min]:
                    stats[e, EP.ttc_min] = ttc
        if na > 0:
            pen /= na
            aa /= na
            jj /= na
            fs /= na
            act /= na
            short /= na
        vn = ve if sp.norm_by_equilibrium and ve > 0.0 else sp.v_scale
        norm = np.sqrt(n_veh) * ve
        uni = max(norm - np.sqrt(D2[e]), 0.0) / norm if norm > 0 else 0.0
        c = TermInputs(
            step_distance[e] / (n_veh * dt),
            std,
            vn,
            uni,
            row_stats[e, ROW.wave_std_mps],
            row_stats[e, ROW.omega_std],
            sp.om_scale,
            row_stats[e, ROW.recon_pct],
            row_stats[e, ROW.fd_dev_mps],
            pen,
            fs,
            act,
            short,
            1.0 if terminated[e] else 0.0,
        )
        # added, not assigned: with action_repeat > 1 a decision's reward sums its steps (zeroed by the core)
        total = 0.0
        i = 0
        for fn in literal_unroll(TERM_FUNCS):
            val = w[i] * fn(c)
            t_out[e, i] += val
            total += val
            i += 1
        reward[e] += total
        # the per-AV reward: the terms that are means over the AVs replaced by the AV's own value
        shared = total + w[T.accel] * pen + w[T.failsafe] * fs + w[T.action] * act + w[T.time_gap] * short
        for q in range(n_slot):
            j = av_idx[e, q]
            if j < 0:
                continue
            own_fs = abs(commanded[e, q] - ext_accel[e, j]) / sp.max_decel if sp.external else 0.0
            own_short = 0.0
            v = speed[e, j]
            if v > TIME_GAP_MIN_SPEED_MPS:
                own_short = max(TIME_GAP_ISO_S - max(gap[e, j] / v, 0.0), 0.0) / TIME_GAP_ISO_S
            agent[e, q] += (
                shared
                - w[T.accel] * (accel[e, j] / sp.max_decel) ** 2
                - w[T.failsafe] * own_fs
                - w[T.action] * abs(min(max(actions[e, q], -1.0), 1.0))
                - w[T.time_gap] * own_short
            )
        stats[e, EP.steps] += 1.0
        stats[e, EP.speed_sum] += c.mean_speed_mps
        stats[e, EP.speed_std_sum] += std
        if min_gap_now[e] < stats[e, EP.min_gap]:
            stats[e, EP.min_gap] = min_gap_now[e]
        stats[e, EP.av_abs_accel_sum] += aa
        stats[e, EP.av_abs_jerk_sum] += jj
        stats[e, EP.fuel_ml] += FU[e] * dt
        stats[e, EP.av_braking_events] += brakes
        stats[e, EP.failsafe_sum] += fs
        stats[e, EP.wave_sum] += c.wave_std_mps
