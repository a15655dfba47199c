"""Benchmark protocol v1: what every leaderboard number means (see docs/protocol.md).

- **Version**: :data:`PROTOCOL_VERSION`, stored in every result; any change to seeds, lengths,
  metrics, the score or the env dynamics a result depends on bumps it.
- **Seeds**: public development seeds :data:`DEV_SEEDS` (100-199) for tuning and model selection;
  the leaderboard evaluates on the test seeds :data:`TEST_SEEDS` (1000-1009), one episode per seed
  and ring length. Rule: never tune, select or train on a test seed (training seeds are
  ``SeedSequence(train_seed, spawn_key=(i,))`` streams, disjoint from the test streams for any
  train_seed outside 1000-1009). Episode with seed s = a single env reset with seed s
  (:mod:`gsom_env.envs.seeding`).
- **Ring lengths** (:data:`LENGTHS`): inside each task's training range and outside it
  (generalisation). The env keeps the training observation scaling at every length.
- **Safety**: the env's failsafe is always on (``av_failsafe="safe_velocity"``, whatever the
  policy was trained with). Any collision in any protocol episode marks the entry **unsafe**;
  unsafe entries rank below every safe one.
- **Primary score** (higher is better), per episode e with uniform-flow speed v*_e (the ring's
  equilibrium speed, the reference ceiling of damping):

      score_e = (mean speed_e - speed std_e) / v*_e

  i.e. throughput relative to uniform flow, minus the stop-and-go amplitude in the same unit;
  perfect uniform flow scores 1. ``primary_score`` is its mean over the in-range episodes,
  ``generalization_score`` over the out-of-range ones.
- **Budget**: every trained entry declares its training budget (env steps, wall time, training
  seeds), taken from its ``config.json`` / ``train_summary.json``.

Metrics per episode (system = all vehicles; AV = the controlled ones), over the control period:
``mean_speed_mps`` (Edie space-mean speed of the ring: distance driven / (N x time)),
``speed_std_mps`` (std of vehicle speeds, averaged over time), ``throughput_vph`` (ring flow,
mean speed x N / L), ``collision`` (0/1), ``min_gap_m``, ``av_mean_abs_accel_mps2``,
``av_mean_abs_jerk_mps3``, ``av_braking_events`` (times an AV's deceleration crosses 1 m/s^2),
``fuel_l_per_100km`` (power-based model, :func:`gsom_env.envs.metrics.fuel_rate_mlps`),
``wave_std_mps`` (spatial std of the cell speeds, averaged), ``omega_spread`` (mean over cell rows
of the std of omega), ``fd_spread_vph`` (spread of the episode's FD scatter, 2 veh/km bins),
``recon_error`` / ``recon_error_1d`` (E_FD of V(rho, omega) and V(rho) on the episode's cells),
``equilibrium_speed_mps`` (v*), ``failsafe_mean_mps2`` (mean |commanded - applied| AV
acceleration), ``score``. Aggregates: mean and half-width of the 95 % interval,
t_{0.975, n-1} s / sqrt(n), over episodes (all lengths; ``by_length``; ``in_range`` /
``out_of_range``).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "PROTOCOL_VERSION",
    "DEV_SEEDS",
    "TEST_SEEDS",
    "LENGTHS",
    "METRICS",
    "episode_score",
    "aggregate",
    "rank_key",
    "FORCED_CONFIG",
]

PROTOCOL_VERSION = "gsom_env-protocol-v1"
DEV_SEEDS = tuple(range(100, 200))
TEST_SEEDS = tuple(range(1000, 1010))
LENGTHS = {
    "sugiyama22": {"in_range": (220.0, 245.0, 270.0), "out_of_range": (200.0, 300.0)},
    "paper600": {"in_range": (600.0,), "out_of_range": (540.0, 660.0)},
    "hetero": {"in_range": (400.0, 440.0, 480.0), "out_of_range": (360.0, 520.0)},
}
FORCED_CONFIG = {"av_failsafe": "safe_velocity"}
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
    "equilibrium_speed_mps",
    "failsafe_mean_mps2",
)


def episode_score(mean_speed_mps: float, speed_std_mps: float, equilibrium_speed_mps: float) -> float:
    """(mean speed - speed std) / uniform-flow speed (module doc)."""
    return float((mean_speed_mps - speed_std_mps) / max(equilibrium_speed_mps, 1e-6))


def aggregate(episodes: list[dict]) -> dict:
    """{metric: {"mean", "ci95"}} with ci95 = t_{0.975, n-1} s / sqrt(n) (0 for one episode)."""
    from scipy.stats import t as student_t

    out: dict[str, dict[str, float | None]] = {}
    for m in METRICS:
        vals = np.array([e[m] for e in episodes if e.get(m) is not None and np.isfinite(e[m])], float)
        if vals.size == 0:
            out[m] = {"mean": None, "ci95": None}
            continue
        half = (
            float(student_t.ppf(0.975, vals.size - 1) * vals.std(ddof=1) / np.sqrt(vals.size)) if vals.size > 1 else 0.0
        )
        out[m] = {"mean": float(vals.mean()), "ci95": half}
    return out


def rank_key(entry: dict) -> tuple:
    """Sort key of a leaderboard entry: safe before unsafe, then the primary score (descending)."""
    score = entry.get("primary_score")
    return (0 if entry.get("safe") else 1, -(score if score is not None else -np.inf))
