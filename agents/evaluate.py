"""Run the evaluation protocol (:mod:`agents.protocol`) for one policy on one task.

All episodes of a task (every ring length x every seed) run in one batched core: env j is seeded
with its own protocol seed (the episode a single env reset with that seed runs) and reset to its
ring length; the policy is called once per step on the whole batch. A Python controller runs in
its own process that sees only the observations (:mod:`agents.isolation`), and its episodes run
in a batch order drawn from OS entropy for each evaluation. ``evaluate`` takes the development
seeds unless asked for the test seeds. A policy's own interface keys
come from its folder (:func:`agents.policies.policy_interface`); ``config`` overrides anything,
those keys included; the protocol's forced keys (the failsafe) override everything.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np

from gsom_env.envs.config import make_env_config
from gsom_env.envs.core import RingCore
from gsom_env.envs.metrics import fuel_rate_mlps
from gsom_env.envs.state import time_gap_counts
from gsom_env.errors import GsomError

from .policies import load_policy, policy_budget, policy_interface
from .protocol import (
    DEV_SEEDS,
    FORCED_CONFIG,
    LENGTHS,
    METRICS,
    PROTOCOL_VERSION,
    TEST_SEEDS,
    aggregate,
    entry_safety,
    episode_score,
    safety_class,
)

__all__ = [
    "evaluate",
    "aggregate",
    "fuel_rate_mlps",
    "code_version",
    "run_episodes",
    "PROTOCOL",
    "EVAL_SEEDS",
    "load_policy",
    "policy_interface",
    "METRICS",
]

PROTOCOL = LENGTHS  # kept name: per-task ring lengths
TIME_GAP_HIST_KEY = "_time_gap_hist"
EVAL_SEEDS = TEST_SEEDS


def code_version() -> str:
    """``git`` short hash of the checkout (``+dirty`` when it has uncommitted changes), or "unknown"."""
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=here, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", "gsom_env", "agents"],
            capture_output=True,
            text=True,
            cwd=here,
            check=True,
        ).stdout.strip()
        return head + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _episode_record(s: dict, seed: int, kind: str) -> dict:
    rec = {
        "seed": int(seed),
        "range": kind,
        "ring_length_m": s["ring_length_m"],
        "steps": s["steps"],
        "collision": float(s["collision"]),
        "av_mean_abs_accel_mps2": s["mean_abs_accel_mps2"],
        "av_mean_abs_jerk_mps3": s["mean_abs_jerk_mps3"],
    }
    for k in (
        "mean_speed_mps",
        "speed_std_mps",
        "throughput_vph",
        "min_gap_m",
        "av_braking_events",
        "fuel_l_per_100km",
        "wave_std_mps",
        "omega_spread",
        "driver_heterogeneity_mps",
        "fd_spread_vph",
        "recon_error",
        "recon_error_1d",
        "recon_error_oracle",
        "equilibrium_speed_mps",
        "failsafe_mean_mps2",
        "num_avs",
    ):
        rec[k] = s[k]
    rec.update(s["safety"])  # failsafe intervention share, time gaps, TTC, and their step counts
    rec["score"] = episode_score(s["mean_speed_mps"], s["speed_std_mps"], s["equilibrium_speed_mps"])
    return rec


def run_episodes(
    task: str,
    policy: str,
    jobs: list[tuple[str, float, int]],
    cfg_over: dict,
    *,
    allow_task_mismatch: bool = False,
    trust_pickle: bool = False,
    policy_obj=None,
    isolate: bool = True,
    limits=None,
    order=None,
    with_hists: bool = False,
) -> list[dict]:
    """One episode per (range kind, ring length, seed) job, all in one batched core.

    A Python controller runs in its own process (``isolate``, :mod:`agents.isolation`, with
    ``limits``) and its episodes in a batch order drawn from OS entropy; ``order`` (env row j
    runs ``jobs[order[j]]``) fixes it. The records come back in the order of ``jobs``; with
    ``with_hists`` each keeps its AV time-gap histogram under ``TIME_GAP_HIST_KEY``."""
    from .isolation import batch_order

    lengths = [L for _, L, _ in jobs]
    base = make_env_config(cfg_over, task)
    hi = base.ring_range[1]
    cfg = make_env_config(
        {**cfg_over, "max_ring_length_m": max(max(lengths), hi, base.max_ring_length), "gap_scale_m": base.gap_scale},
        task,
    )
    probe = policy_obj
    if probe is None:
        probe_core = RingCore(1, cfg)
        probe = load_policy(
            policy,
            cfg.as_dict(),
            probe_core.obs_dim,
            probe_core.slots,
            task=task,
            allow_task_mismatch=allow_task_mismatch,
            trust_pickle=trust_pickle,
            isolate=isolate,
            limits=limits,
        )
    try:
        if order is None:
            order = batch_order(len(jobs)) if getattr(probe, "isolated", False) else range(len(jobs))
        order = [int(i) for i in order]
        if sorted(order) != list(range(len(jobs))):
            raise GsomError(f"order must be a permutation of range({len(jobs)})")
        records = _run_batch(probe, [jobs[i] for i in order], cfg, task)
    finally:
        if policy_obj is None and hasattr(probe, "close"):
            probe.close()
    out: list = [None] * len(jobs)
    for j, i in enumerate(order):
        out[i] = records[j]
    if not with_hists:
        for r in out:
            r.pop(TIME_GAP_HIST_KEY, None)
    return out


def _run_batch(probe, jobs: list[tuple[str, float, int]], cfg, task: str) -> list[dict]:
    lengths = [L for _, L, _ in jobs]
    overrides = getattr(probe, "env_overrides", {}) or {}
    if overrides:
        cfg = make_env_config({**cfg.as_dict(), **overrides, "task": None}, task)
    E = len(jobs)
    core = RingCore(E, cfg)
    core.seed_each([s for _, _, s in jobs])
    for L in sorted(set(lengths)):
        ids = [j for j, (_, L2, _) in enumerate(jobs) if L2 == L]
        core.reset(ids, {"ring_length_m": float(L)})
    probe.reset()
    done = np.zeros(E, dtype=bool)
    summaries: list = [None] * E
    hists: list = [None] * E
    for _ in range(-(-cfg.control_steps // cfg.action_repeat)):
        actions = np.asarray(probe(core.obs), dtype=np.float64).reshape(E, core.slots)
        core.step(np.where(done[:, None], 0.0, actions))
        ended = (core.terminated | core.truncated) & ~done
        for e in np.flatnonzero(ended):
            summaries[e] = core.episode_summary(int(e))
            hists[e] = time_gap_counts(core.episode, int(e))  # the counted bins and the pending ones
        done |= ended
        if done.all():
            break
        if ended.any():  # an env that ended early restarts; its result is taken, its actions are ignored
            gone = np.flatnonzero(ended)
            for L in sorted({jobs[e][1] for e in gone}):
                core.reset([e for e in gone if jobs[e][1] == L], {"ring_length_m": float(L)})
    records = [_episode_record(summaries[e], jobs[e][2], jobs[e][0]) for e in range(E)]
    for rec, h in zip(records, hists):
        rec[TIME_GAP_HIST_KEY] = h  # pooled into the entry's time-gap percentile by evaluate()
    return records


def physics_overrides(task: str, config: dict) -> dict:
    """The physical keys of ``config`` (gsom_env.envs.tasks.PHYSICAL_KEYS) whose values differ from the
    task's: a result with any is not a protocol result (research variants, tests' short episodes)."""
    from gsom_env.envs.tasks import PHYSICAL_KEYS

    want = make_env_config(None, task).as_dict()
    got = make_env_config({k: v for k, v in config.items() if k in PHYSICAL_KEYS}, task).as_dict()
    return {k: got[k] for k in PHYSICAL_KEYS if k in config and got[k] != want[k]}


def evaluate(
    task: str,
    policy: str,
    *,
    episodes: int = len(TEST_SEEDS),
    config: dict | None = None,
    lengths: dict | None = None,
    seeds=None,
    allow_task_mismatch: bool = False,
    progress: bool = True,
    trust_pickle: bool = False,
    test_seeds: bool = False,
    isolate: bool = True,
    limits=None,
) -> dict:
    """Run the protocol; return the JSON-ready result (``episodes``, ``aggregate``, ...).

    The task owns the physics; ``config`` is meant for interface keys. Physical keys in it are
    applied but listed in the result's ``physics_overrides`` (then it is not a protocol result;
    ``gsom-env evaluate`` refuses them, the leaderboard never passes any).

    ``seeds`` defaults to the first ``episodes`` development seeds (for tuning and model
    selection); ``test_seeds=True`` takes the first ``episodes`` test seeds instead (report
    them, never tune on them). ``isolate`` / ``limits``: see :func:`run_episodes`."""
    from gsom_env.validate import integer

    if task not in LENGTHS:
        raise GsomError(f"unknown task {task!r}; valid tasks: {', '.join(LENGTHS)}")
    if seeds is None:
        pool = TEST_SEEDS if test_seeds else DEV_SEEDS
        episodes = integer(episodes, "episodes", lo=1, hi=len(pool))
        seeds = pool[:episodes]
    seeds = [integer(s, "seed", lo=0) for s in seeds]
    seed_set = next(
        (
            n
            for n, pool in (("test", TEST_SEEDS), ("development", DEV_SEEDS))
            if list(seeds) == list(pool[: len(seeds)])
        ),
        "custom",
    )
    plan = lengths or LENGTHS[task]
    own = {**(config or {}), **FORCED_CONFIG}
    cfg_over = {**policy_interface(policy, task, physics=own), **own}
    overrides = physics_overrides(task, cfg_over)
    jobs = [(kind, float(L), s) for kind, ls in plan.items() for L in ls for s in seeds]
    if progress:
        print(
            f"evaluate {policy} on {task}: {len(jobs)} episodes in one batch, {seed_set} seeds "
            f"{seeds[0]}-{seeds[-1]}"
            + (" (test seeds: report them, never tune on them)" if seed_set == "test" else ""),
            flush=True,
        )
    eps = run_episodes(
        task,
        policy,
        jobs,
        cfg_over,
        allow_task_mismatch=allow_task_mismatch,
        trust_pickle=trust_pickle,
        isolate=isolate,
        limits=limits,
        with_hists=True,
    )
    by_length = {
        str(L): aggregate([e for e in eps if e["ring_length_m"] == L])
        for L in dict.fromkeys(float(x) for ls in plan.values() for x in ls)
    }
    split = {k: [e for e in eps if e["range"] == k] for k in ("in_range", "out_of_range")}
    agg_in = aggregate(split["in_range"]) if split["in_range"] else {}
    agg_out = aggregate(split["out_of_range"]) if split["out_of_range"] else {}
    collisions = int(sum(e["collision"] for e in eps))
    hist = np.sum([e.pop(TIME_GAP_HIST_KEY) for e in eps if e.get(TIME_GAP_HIST_KEY) is not None], axis=0)
    safety = entry_safety(eps, hist if np.ndim(hist) else None)
    cls = safety_class(collisions, safety)
    return {
        "protocol_version": PROTOCOL_VERSION,
        "task": task,
        "policy": policy,
        "config": cfg_over,
        "seeds": list(seeds),
        "seed_set": seed_set,
        "ring_lengths": {k: list(v) for k, v in plan.items()},
        "code_version": code_version(),
        "episodes": eps,
        "aggregate": aggregate(eps),
        "by_length": by_length,
        "in_range": agg_in,
        "out_of_range": agg_out,
        "collision_episodes": collisions,
        "safe": cls == "safe",
        "safety_class": cls,
        "safety": safety,
        "physics_overrides": overrides,
        "primary_score": agg_in.get("score", {}).get("mean") if agg_in else aggregate(eps)["score"]["mean"],
        "generalization_score": agg_out.get("score", {}).get("mean") if agg_out else None,
        "budget": policy_budget(policy),
    }
