"""The evaluation protocol: fixed seeds, ring lengths inside and outside the training range,
per-episode metrics and their means with 95 % confidence intervals.

Protocol (per task, :data:`PROTOCOL`): every ring length is run with the same fixed seed list
(``EVAL_SEEDS``; env i of a batch draws from seed + i), one full episode each, all envs of a
length in one batch. Lengths: for ``sugiyama22`` 220, 245, 270 m (inside its [220, 270] range)
and 200, 300 m (outside: generalisation); ``paper600`` 600 m and 540, 660 m; ``hetero`` 400,
440, 480 m and 360, 520 m. The env keeps the training observation scaling at every length
(``gap_scale_m``), so a trained policy sees the same units.

Metrics per episode (system = all vehicles; AV = the controlled ones), measured over the
control period:

- ``mean_speed_mps``: Edie space-mean speed of the ring (distance driven / (N x time));
- ``speed_std_mps``: std of vehicle speeds, averaged over time (stop-and-go amplitude);
- ``throughput_vph``: Edie flow of the whole ring, mean speed x N / L, in veh/h;
- ``collision`` (0/1), ``min_gap_m``;
- ``av_mean_abs_accel_mps2``, ``av_mean_abs_jerk_mps3``, ``av_braking_events`` (times the AV's
  deceleration crosses 1 m/s^2);
- ``fuel_l_per_100km`` of the system: a power-based model (documented in :func:`fuel_rate_mlps`);
- ``omega_spread``: mean over cell rows of the std of the cell attribute omega;
- ``fd_spread_vph``: spread of the episode's FD scatter (``gsom_env.recon.scatter.fd_spread``,
  2 veh/km bins);
- ``recon_error``, ``recon_error_1d``: E_FD of V(rho, omega) and V(rho) on the episode's cells;
- ``equilibrium_speed_mps``: uniform-flow speed of the ring's drivers, the reference ceiling.

Aggregate: mean and half-width of the 95 % interval, t_{0.975, n-1} s / sqrt(n), over episodes
(all lengths; ``by_length`` per length; ``in_range`` / ``out_of_range`` split too).
"""

from __future__ import annotations

import json
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gsom_env.envs.config import make_config
from gsom_env.envs.core import RingCore
from gsom_env.micro.ovm import ring_equilibrium
from gsom_env.recon.scatter import fd_spread

from .controllers import CONTROLLERS, make_controller

__all__ = ["PROTOCOL", "EVAL_SEEDS", "INTERFACE_KEYS", "evaluate", "load_policy", "policy_interface", "aggregate",
           "fuel_rate_mlps", "code_version"]

EVAL_SEEDS = tuple(range(1000, 1010))
PROTOCOL = {
    "sugiyama22": {"in_range": (220.0, 245.0, 270.0), "out_of_range": (200.0, 300.0)},
    "paper600": {"in_range": (600.0,), "out_of_range": (540.0, 660.0)},
    "hetero": {"in_range": (400.0, 440.0, 480.0), "out_of_range": (360.0, 520.0)},
}
METRICS = ("mean_speed_mps", "speed_std_mps", "throughput_vph", "collision", "min_gap_m", "av_mean_abs_accel_mps2",
           "av_mean_abs_jerk_mps3", "av_braking_events", "fuel_l_per_100km", "omega_spread", "fd_spread_vph",
           "recon_error", "recon_error_1d", "equilibrium_speed_mps")

# fuel model constants: a 1500 kg passenger car
MASS_KG, ROLLING, CDA_M2, AIR_KGPM3, G = 1500.0, 0.015, 0.7, 1.2, 9.81
IDLE_MLPS, ML_PER_KJ = 0.35, 0.11


def fuel_rate_mlps(speed_mps, accel_mps2):
    """Fuel rate (mL/s) = idle + ML_PER_KJ x max(P, 0) / 1000, with tractive power
    P = m (a + g C_r) v + rho_air C_d A v^3 / 2 (W). Constants: m = 1500 kg, C_r = 0.015,
    C_d A = 0.7 m^2, rho_air = 1.2 kg/m^3, idle 0.35 mL/s, 0.11 mL per kJ at the wheels (about
    30 % engine efficiency on 32 MJ/L gasoline). Braking recovers nothing (P clipped at 0)."""
    v = np.asarray(speed_mps, float)
    a = np.asarray(accel_mps2, float)
    power = MASS_KG * (a + G * ROLLING) * v + 0.5 * AIR_KGPM3 * CDA_M2 * v**3
    return IDLE_MLPS + ML_PER_KJ * np.maximum(power, 0.0) / 1000.0


def code_version() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).resolve().parent, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


@dataclass
class _Trained:
    """An SB3 model (+ VecNormalize statistics) acting deterministically on raw observations.
    ``per_slot``: a shared multi-agent policy, applied to every AV slot's observation."""

    model: object
    norm: object | None
    per_slot: int = 0

    stateful = False

    def reset(self, mask=None):
        pass

    def __call__(self, obs):
        o = np.asarray(obs, dtype=np.float32)
        single = o.ndim == 1
        o = np.atleast_2d(o)
        n = o.shape[0]
        if self.per_slot:
            o = o.reshape(n * self.per_slot, -1)
        if self.norm is not None:
            o = self.norm.normalize_obs(o)
        act, _ = self.model.predict(o, deterministic=True)
        act = np.asarray(act).reshape(n, -1)
        return act[0] if single else act


def load_policy(name_or_path: str, env_config: dict, obs_dim: int, slots: int, *, task: str | None = None,
                allow_task_mismatch: bool = False):
    """A controller by registry name, or a trained policy: a folder from ``gsom-env train`` (or
    its ``model.zip``). Clear errors for unknown names, other observation spaces and tasks."""
    if name_or_path in CONTROLLERS:
        return make_controller(name_or_path, env_config, obs_dim=obs_dim, slots=slots)
    path = Path(name_or_path)
    if not path.exists():
        raise ValueError(f"unknown policy {name_or_path!r}: not a controller ({', '.join(CONTROLLERS)}) and no such "
                         "file or folder")
    folder = path if path.is_dir() else path.parent
    model_path = path / "model.zip" if path.is_dir() else path
    meta_path = folder / "config.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    trained_task = meta.get("task")
    if task is not None and trained_task is not None and trained_task != task and not allow_task_mismatch:
        raise ValueError(f"{name_or_path} was trained on task {trained_task!r}, not {task!r}; evaluate it on "
                         f"{trained_task!r} or pass allow_task_mismatch=True (--allow-task-mismatch)")
    algo = meta.get("algo", "ppo").upper()
    import stable_baselines3 as sb3

    cls = getattr(sb3, algo)
    model = cls.load(model_path, device="cpu")
    shape = tuple(model.observation_space.shape)
    per_slot = slots if meta.get("train_config", {}).get("multi_agent") else 0
    if per_slot and shape[0] * slots == obs_dim and tuple(model.action_space.shape) == (1,):
        shape, slots_model = (obs_dim,), slots  # a shared per-AV policy: one slot in, one action out
    else:
        slots_model = model.action_space.shape[0] if model.action_space.shape else 1
        per_slot = 0
    if shape != (obs_dim,):
        raise ValueError(f"{name_or_path} expects observations of shape {shape} but the env gives ({obs_dim},): it was "
                         f"trained with another observation config (obs mode, macro_cells or AV count); evaluate it with "
                         f"the config it was trained with ({meta_path})")
    if slots_model != slots:
        raise ValueError(f"{name_or_path} outputs {model.action_space.shape} actions; the env has {slots} AV slots")
    norm = None
    vn = folder / "vecnormalize.pkl"
    if vn.exists():
        import pickle

        with open(vn, "rb") as fh:
            norm = pickle.load(fh)
        norm.training = False
    trained = _Trained(model, norm, per_slot)
    tc = meta.get("train_config", {})
    if tc.get("residual_on"):
        from .residual import ResidualPolicy, make_base

        return ResidualPolicy(trained, make_base(tc["residual_on"], env_config, obs_dim, slots), tc["residual_mps"])
    return trained


def _run_length(task, cfg_over, policy_name, length, seeds, allow_task_mismatch):
    base = make_config(cfg_over, task)
    hi = float(max(np.atleast_1d(base["ring_length_m"])))
    # cells sized for this length, observation scaled exactly as in training
    cfg = make_config({**cfg_over, "max_ring_length_m": max(length, hi, base["max_ring_length_m"] or 0.0),
                       "gap_scale_m": base["gap_scale_m"] or hi}, task)
    E = len(seeds)
    core = RingCore(E, cfg)
    policy = load_policy(policy_name, cfg, core.obs_dim, core.slots, task=task, allow_task_mismatch=allow_task_mismatch)
    core.seed(seeds[0], np.arange(E))
    core.reset(options={"ring_length_m": float(length)})
    policy.reset()
    p = core.buf.params
    v_eq = [ring_equilibrium(length, p.take(e))[0] for e in range(E)]
    done = np.zeros(E, dtype=bool)
    summary = [None] * E
    fuel_ml = np.zeros(E)
    brakes = np.zeros(E)
    valid = core.av_idx >= 0
    idx = np.where(valid, core.av_idx, 0)
    prev_brake = np.zeros(valid.shape, dtype=bool)
    for _ in range(cfg["control_steps"]):
        core.step(policy(core.obs))
        live = ~done
        fuel_ml[live] += fuel_rate_mlps(core.speed, core.accel).sum(axis=1)[live] * core.dt
        braking = (np.take_along_axis(core.accel, idx, axis=1) < -1.0) & valid
        brakes[live] += (braking & ~prev_brake).sum(axis=1)[live]
        prev_brake = braking
        ended = (core.terminated | core.truncated) & ~done
        for e in np.flatnonzero(ended):
            summary[e] = core.episode_summary(e)
            pts = core.fd_scatter(e)
            hist = core.hist[e, : core.hist_rows[e]]
            ok = core.hist_ok[e, : core.hist_rows[e]]
            om_spread = [float(np.std(r[o, 3])) for r, o in zip(hist, ok) if o.any()]
            summary[e]["omega_spread"] = float(np.mean(om_spread)) if om_spread else 0.0
            summary[e]["fd_spread_vph"] = fd_spread(pts[:, 0] * 1000, pts[:, 1] * 3600, 2.0) if len(pts) > 2 else 0.0
        done |= ended
        if done.all():
            break
    episodes = []
    for e in range(E):
        s = summary[e] if summary[e] is not None else core.episode_summary(e)
        dist_km = s["mean_speed_mps"] * s["steps"] * core.dt * core.N / 1000.0
        episodes.append({
            "seed": int(seeds[0] + e), "ring_length_m": float(length), "steps": s["steps"],
            "mean_speed_mps": s["mean_speed_mps"], "speed_std_mps": s["speed_std_mps"],
            "throughput_vph": s["mean_speed_mps"] * core.N / length * 3600.0, "collision": float(s["collision"]),
            "min_gap_m": s["min_gap_m"], "av_mean_abs_accel_mps2": s["mean_abs_accel_mps2"],
            "av_mean_abs_jerk_mps3": s["mean_abs_jerk_mps3"], "av_braking_events": float(brakes[e]),
            "fuel_l_per_100km": float(fuel_ml[e] / 1000.0 / max(dist_km, 1e-9) * 100.0),
            "omega_spread": s.get("omega_spread", 0.0), "fd_spread_vph": s.get("fd_spread_vph", 0.0),
            "recon_error": s["recon_error"], "recon_error_1d": s["recon_error_1d"], "equilibrium_speed_mps": v_eq[e],
        })
    return episodes


def aggregate(episodes: list[dict]) -> dict:
    """{metric: {"mean", "ci95"}} with ci95 = t_{0.975, n-1} s / sqrt(n) (0 for one episode)."""
    from scipy.stats import t as student_t

    out = {}
    for m in METRICS:
        vals = np.array([e[m] for e in episodes if e.get(m) is not None and np.isfinite(e[m])], float)
        if vals.size == 0:
            out[m] = {"mean": None, "ci95": None}
            continue
        half = float(student_t.ppf(0.975, vals.size - 1) * vals.std(ddof=1) / np.sqrt(vals.size)) if vals.size > 1 else 0.0
        out[m] = {"mean": float(vals.mean()), "ci95": half}
    return out


# env keys that define a trained policy's interface (what it observes, what its action means, how
# many AVs it drives): taken from its config.json so it is evaluated as it was trained. The
# physics and the protocol (ring lengths, seeds, humans) stay the task's.
INTERFACE_KEYS = ("obs", "macro_cells", "obs_mean_speed_s", "max_speed_mps", "gap_scale_m", "action_mode",
                  "speed_tracking_s", "speed_offset_mps", "max_accel_mps2", "max_decel_mps2", "av_failsafe",
                  "failsafe_min_gap_m", "num_avs", "av_share")


def policy_interface(policy: str, task: str | None = None) -> dict:
    """The :data:`INTERFACE_KEYS` a trained policy folder (or its model.zip) was trained with; {} for
    a controller name or a folder without config.json. On a ``task`` other than its own, the AV
    count stays the task's (``num_avs`` and ``av_share`` are dropped)."""
    path = Path(policy)
    if policy in CONTROLLERS or not path.exists():
        return {}
    meta_path = (path if path.is_dir() else path.parent) / "config.json"
    if not meta_path.exists():
        return {}
    meta = json.loads(meta_path.read_text())
    env_cfg = meta.get("env_config", {})
    keys = INTERFACE_KEYS if task in (None, meta.get("task")) else tuple(k for k in INTERFACE_KEYS
                                                                        if k not in ("num_avs", "av_share"))
    out = {k: env_cfg[k] for k in keys if k in env_cfg}
    if out.get("gap_scale_m") is None and "ring_length_m" in env_cfg:
        out["gap_scale_m"] = float(max(np.atleast_1d(env_cfg["ring_length_m"])))  # the training scaling
    return out


def evaluate(task: str, policy: str, *, episodes: int = len(EVAL_SEEDS), config: dict | None = None,
             lengths: dict | None = None, allow_task_mismatch: bool = False, progress: bool = True,
             trust_pickle: bool = False) -> dict:
    """Run the protocol; return the JSON-ready result (``episodes``, ``aggregate``, ...).

    A trained policy runs with its own interface keys (:func:`policy_interface`); ``config``
    overrides anything, those keys included."""
    from tqdm.auto import tqdm

    if task not in PROTOCOL:
        raise ValueError(f"unknown task {task!r}; valid tasks: {', '.join(PROTOCOL)}")
    if not 1 <= episodes <= len(EVAL_SEEDS):
        raise ValueError(f"episodes must be in [1, {len(EVAL_SEEDS)}] (the fixed seed list)")
    seeds = EVAL_SEEDS[:episodes]
    plan = lengths or PROTOCOL[task]
    all_eps, by_length, split = [], {}, {"in_range": [], "out_of_range": []}
    jobs = [(kind, L) for kind, ls in plan.items() for L in ls]
    cfg_over = {**policy_interface(policy, task), **(config or {})}
    for kind, L in tqdm(jobs, desc=f"evaluate {policy} on {task}", disable=not progress):
        eps = _run_length(task, dict(cfg_over), policy, L, seeds, allow_task_mismatch)
        for e in eps:
            e["range"] = kind
        all_eps += eps
        split[kind] += eps
        by_length[str(L)] = aggregate(eps)
    return {"task": task, "policy": policy, "config": cfg_over, "seeds": list(seeds),
            "ring_lengths": {k: list(v) for k, v in plan.items()}, "code_version": code_version(),
            "episodes": all_eps, "aggregate": aggregate(all_eps),
            "by_length": by_length, "in_range": aggregate(split["in_range"]) if split["in_range"] else {},
            "out_of_range": aggregate(split["out_of_range"]) if split["out_of_range"] else {}}
