"""Benchmark protocol v2: what every leaderboard number means (see docs/protocol.md).

- **Version**: :data:`PROTOCOL_VERSION`, stored in every result; any change to seeds, lengths,
  metrics, the score, the safety rules or the env dynamics a result depends on bumps it.
- **Tasks own the physics** (:mod:`gsom_env.envs.tasks`): ring lengths (the protocol's
  :data:`LENGTHS` derive from the task registry), vehicle and AV counts, the human population,
  failsafe and actuation limits, warm-up, horizon. A policy declares only its interface
  (:data:`gsom_env.envs.tasks.INTERFACE_KEYS`); a physical key that differs from the task's is
  refused (:func:`gsom_env.envs.tasks.check_physics`). Multi-AV tasks are driven per AV: a policy
  acts on each AV's slot (a shared per-AV policy), or declares exactly the task's AV count.
- **Seeds**: public development seeds :data:`DEV_SEEDS` (100-199) for tuning and model selection
  (``evaluate``'s default); the leaderboard evaluates on the test seeds :data:`TEST_SEEDS`
  (1000-1009), one episode per seed and ring length; ``--fresh-seeds K`` re-evaluates on K seeds
  drawn from OS entropy. Episode with seed s = a single env reset with seed s
  (:mod:`gsom_env.envs.seeding`).
- **Safety** (:func:`safety_class`): the env's failsafe is always on. Per entry, over all its
  episodes: collisions, the failsafe intervention share (AV control steps where a safety layer
  changed the commanded acceleration by more than 0.1 m/s^2: the AV failsafe for controlled AVs,
  the humans' emergency brake for ``human``), the AVs' time gaps gap / v at v > 1 m/s (minimum, 5th
  percentile, share below ISO 15622's 0.8 s) and the minimum time-to-collision. Classes:
  ``unsafe`` (any collision), ``relies_on_failsafe`` (no collision, but the failsafe intervened in
  more than :data:`MAX_INTERVENTION_SHARE` (1 %) of the AV control steps, or the AVs drove more than
  :data:`MAX_BELOW_ISO_SHARE` (half) of their time below ISO 15622's smallest steady-state time gap
  0.8 s: a median time gap no real ACC may hold, safe only because the safety layer reacts),
  ``safe`` (neither; transient gaps below 0.8 s, which ISO allows, count in the reported metrics only). Ranking is by class (safe, relies_on_failsafe, unsafe), then by
  the primary score.
- **Primary score** (higher is better), per episode e with uniform-flow speed v*_e (the ring's
  equilibrium speed, the reference ceiling of damping):

      score_e = (mean speed_e - speed std_e) / v*_e

  i.e. throughput relative to uniform flow, minus the stop-and-go amplitude in the same unit;
  perfect uniform flow scores 1. ``primary_score`` is its mean over the in-range episodes,
  ``generalization_score`` over the out-of-range ones.
- **Budget**: every trained entry declares its training budget (simulator steps and decisions,
  wall time, training seeds), taken from its ``config.json`` / ``train_summary.json``.

Metrics per episode (system = all vehicles; AV = the controlled ones), over the control period:
``mean_speed_mps`` (Edie space-mean speed of the ring: distance driven / (N x time)),
``speed_std_mps`` (std of vehicle speeds, averaged over time), ``throughput_vph`` (ring flow,
mean speed x N / L), ``collision`` (0/1), ``min_gap_m``, ``av_mean_abs_accel_mps2``,
``av_mean_abs_jerk_mps3``, ``av_braking_events`` (times an AV's deceleration crosses 1 m/s^2),
``fuel_l_per_100km`` (power-based model, :func:`gsom_env.envs.metrics.fuel_rate_mlps`),
``wave_std_mps`` (spatial std of the cell speeds, averaged), ``omega_spread`` (mean over cell rows
of the spatial std of omega: a traffic-state measure, it contains speed deviations),
``driver_heterogeneity_mps`` (spread of the drivers' own uniform-flow speeds at the ring's mean gap:
zero for identical drivers), ``fd_spread_vph`` (spread of the episode's FD scatter, 2 veh/km
bins), ``recon_error`` (predictive E_FD of V(rho, omega_pred)), ``recon_error_1d`` (E_FD of the
population FD V(rho)), ``recon_error_oracle`` (the DESIGN 2.5 consistency check),
``equilibrium_speed_mps`` (v*), ``failsafe_mean_mps2`` (mean |commanded - applied| AV
acceleration), the safety metrics of :data:`SAFETY_METRICS`, ``score``. Aggregates: mean and
half-width of the 95 % interval, t_{0.975, n-1} s / sqrt(n), over episodes (all lengths;
``by_length``; ``in_range`` / ``out_of_range``).
"""

from __future__ import annotations

import numpy as np

from gsom_env.envs.tasks import TASK_REGISTRY

__all__ = [
    "PROTOCOL_VERSION",
    "SAFETY_METRICS",
    "SAFETY_CLASSES",
    "MAX_INTERVENTION_SHARE",
    "ISO_TIME_GAP_S",
    "MAX_BELOW_ISO_SHARE",
    "safety_class",
    "entry_safety",
    "aggregate_values",
    "DEV_SEEDS",
    "TEST_SEEDS",
    "LENGTHS",
    "METRICS",
    "episode_score",
    "aggregate",
    "rank_key",
    "FORCED_CONFIG",
]

PROTOCOL_VERSION = "gsom_env-protocol-v2"
DEV_SEEDS = tuple(range(100, 200))
TEST_SEEDS = tuple(range(1000, 1010))
LENGTHS = {name: task.lengths for name, task in TASK_REGISTRY.items()}  # from the task registry
FORCED_CONFIG = {"av_failsafe": "safe_velocity"}
SAFETY_METRICS = (
    "failsafe_intervention_share",
    "time_gap_min_s",
    "time_gap_p5_s",
    "time_gap_below_0_8s_share",
    "min_ttc_s",
)
SAFETY_CLASSES = ("safe", "relies_on_failsafe", "unsafe")  # in ranking order
MAX_INTERVENTION_SHARE = 0.01  # the failsafe may change at most 1 % of the AV control steps
ISO_TIME_GAP_S = 0.8  # ISO 15622's smallest steady-state ACC time gap
MAX_BELOW_ISO_SHARE = 0.5  # at most half of the AV time (its median time gap) below it
METRICS = (
    "score",
    "mean_speed_mps",
    "speed_std_mps",
    "throughput_vph",
    "collision",
    "min_gap_m",
    "av_mean_abs_accel_mps2",
    "av_mean_abs_jerk_mps3",
    "av_braking_events",
    "fuel_l_per_100km",
    "wave_std_mps",
    "omega_spread",
    "fd_spread_vph",
    "recon_error",
    "recon_error_1d",
    "recon_error_oracle",
    "driver_heterogeneity_mps",
    "equilibrium_speed_mps",
    "failsafe_mean_mps2",
) + SAFETY_METRICS


def episode_score(mean_speed_mps: float, speed_std_mps: float, equilibrium_speed_mps: float) -> float:
    """(mean speed - speed std) / uniform-flow speed (module doc)."""
    return float((mean_speed_mps - speed_std_mps) / max(equilibrium_speed_mps, 1e-6))


def aggregate_values(values) -> dict[str, float | None]:
    """{"mean", "ci95", "n"} of the finite ``values``: ci95 = t_{0.975, n-1} s / sqrt(n) (0 for one value)."""
    from scipy.stats import t as student_t

    vals = np.array([v for v in values if v is not None and np.isfinite(v)], float)
    if vals.size == 0:
        return {"mean": None, "ci95": None, "n": 0}
    half = float(student_t.ppf(0.975, vals.size - 1) * vals.std(ddof=1) / np.sqrt(vals.size)) if vals.size > 1 else 0.0
    return {"mean": float(vals.mean()), "ci95": half, "n": int(vals.size)}


def aggregate(episodes: list[dict]) -> dict:
    """{metric: {"mean", "ci95"}} with ci95 = t_{0.975, n-1} s / sqrt(n) (0 for one episode)."""
    out: dict[str, dict[str, float | None]] = {}
    for m in METRICS:
        a = aggregate_values([e.get(m) for e in episodes])
        out[m] = {"mean": a["mean"], "ci95": a["ci95"]}
    return out


def entry_safety(episodes: list[dict], time_gap_hist=None) -> dict:
    """The entry's safety over all its episodes (module doc): intervention share pooled over AV
    steps, the smallest time gap, the 5th percentile of the pooled time-gap histogram
    (``time_gap_hist``: counts in bins of :data:`gsom_env.envs.state.TIME_GAP_BIN_S`; without it,
    the median of the episodes' 5th percentiles), the pooled share below 0.8 s, the smallest TTC."""
    from gsom_env.envs.state import TIME_GAP_BIN_S

    av_steps = sum(e.get("av_steps", 0) for e in episodes)
    inter = sum(e.get("failsafe_intervention_share", 0.0) * e.get("av_steps", 0) for e in episodes)
    tg_n = sum(e.get("time_gap_steps", 0) for e in episodes)
    below = sum(e.get("time_gap_below_0_8s_share", 0.0) * e.get("time_gap_steps", 0) for e in episodes)
    mins = [e["time_gap_min_s"] for e in episodes if e.get("time_gap_min_s") is not None]
    ttcs = [e["min_ttc_s"] for e in episodes if e.get("min_ttc_s") is not None]
    p5: float | None
    if time_gap_hist is not None and np.sum(time_gap_hist) > 0:
        c = np.cumsum(time_gap_hist)
        p5 = float((int(np.searchsorted(c, 0.05 * c[-1])) + 0.5) * TIME_GAP_BIN_S)
    else:
        p5s = [e["time_gap_p5_s"] for e in episodes if e.get("time_gap_p5_s") is not None]
        p5 = float(np.median(p5s)) if p5s else None
    return {
        "failsafe_intervention_share": float(inter / av_steps) if av_steps else 0.0,
        "time_gap_min_s": float(min(mins)) if mins else None,
        "time_gap_p5_s": p5,
        "time_gap_below_0_8s_share": float(below / tg_n) if tg_n else 0.0,
        "min_ttc_s": float(min(ttcs)) if ttcs else None,
    }


def safety_class(collision_episodes: int, safety: dict) -> str:
    """``unsafe``, ``relies_on_failsafe`` or ``safe`` (module doc)."""
    if collision_episodes > 0:
        return "unsafe"
    if (
        safety.get("failsafe_intervention_share", 0.0) > MAX_INTERVENTION_SHARE
        or safety.get("time_gap_below_0_8s_share", 0.0) > MAX_BELOW_ISO_SHARE
    ):
        return "relies_on_failsafe"
    return "safe"


def rank_key(entry: dict) -> tuple:
    """Sort key of a leaderboard entry: its safety class (safe, relies_on_failsafe, unsafe), then the
    primary score (descending). Entries without a class (v1) count as safe when ``safe``, else unsafe."""
    cls = entry.get("safety_class") or ("safe" if entry.get("safe") else "unsafe")
    score = entry.get("primary_score")
    return (
        SAFETY_CLASSES.index(cls) if cls in SAFETY_CLASSES else len(SAFETY_CLASSES),
        -(score if score is not None else -np.inf),
    )
