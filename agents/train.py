"""Train AV policies with Stable-Baselines3 on the native batched VecEnv.

    gsom-env train --task sugiyama22 --algo ppo --timesteps 2000000 --seed 0 --out models/ppo_sugiyama22

What it sets up: ``RingMixedSB3VecEnv`` (``--num-envs`` rings in one batched core), VecMonitor,
VecNormalize (observations and rewards; statistics saved with the model), tensorboard logs
(``OUT/tb``), checkpoints (``OUT/checkpoints``, with VecNormalize statistics), an eval callback
on a separate env (``OUT/eval``, best model in ``OUT/best``), a progress bar, and the full config
in ``OUT/config.json`` (arguments, env config, package versions, the command line). The final
model is ``OUT/model.zip`` + ``OUT/vecnormalize.pkl``. ``--resume`` continues from the latest
checkpoint (model and normalisation) up to ``--timesteps`` in total.

``--multi-agent``: shared-policy training for rings with several AVs: every AV of every ring is
one entry of the batch (``gsom_env.envs.multiagent.SharedPolicyVecEnv``): one policy, all AVs.

``--train-config '{"residual_on": "pi_saturation", "residual_mps": 2.0}'``: the policy learns a
residual on PI with saturation's speed command (:mod:`agents.residual`); the evaluation runs it
the same way.
"""

from __future__ import annotations

import json
import platform
import shlex
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

__all__ = ["TrainConfig", "train", "ALGOS"]

ALGOS = ("ppo", "sac")


@dataclass
class TrainConfig:
    task: str = "sugiyama22"
    algo: str = "ppo"
    timesteps: int = 2_000_000
    seed: int = 0
    num_envs: int = 32
    eval_envs: int = 8
    eval_freq_steps: int = 200_000
    checkpoint_freq_steps: int = 500_000
    learning_rate: float = 3e-4
    n_steps: int = 512
    batch_size: int = 2048
    n_epochs: int = 10
    gamma: float = 0.999
    gae_lambda: float = 0.97
    net_arch: tuple[int, ...] = (64, 64)
    log_std_init: float = 0.0
    multi_agent: bool = False
    residual_on: str | None = None  # "pi_saturation": learn a residual on its speed command (agents.residual)
    residual_mps: float = 2.0
    env_config: dict = field(default_factory=dict)


def _versions() -> dict:
    import gymnasium
    import numpy
    import stable_baselines3
    import torch

    import gsom_env

    from .evaluate import code_version

    return {"python": platform.python_version(), "numpy": numpy.__version__, "torch": torch.__version__,
            "gymnasium": gymnasium.__version__, "stable_baselines3": stable_baselines3.__version__,
            "gsom_env": gsom_env.__version__, "code_version": code_version()}


def make_vec_env(cfg: TrainConfig, num_envs: int, seed: int):
    if cfg.multi_agent:
        from gsom_env.envs.multiagent import SharedPolicyVecEnv

        venv = SharedPolicyVecEnv(num_envs, config=cfg.env_config, task=cfg.task, seed=seed)
    else:
        from gsom_env.envs.sb3 import RingMixedSB3VecEnv

        venv = RingMixedSB3VecEnv(num_envs, config=cfg.env_config, task=cfg.task, seed=seed)
    if cfg.residual_on:
        from gsom_env.envs.config import make_config

        from .residual import ResidualVecEnv

        venv = ResidualVecEnv(venv, make_config(cfg.env_config, cfg.task), base=cfg.residual_on,
                              residual_mps=cfg.residual_mps)
    return venv


def _latest_checkpoint(folder: Path):
    zips = sorted(folder.glob("rl_model_*_steps.zip"), key=lambda p: int(p.stem.split("_")[2]))
    return zips[-1] if zips else None


def train(cfg: TrainConfig, out_dir, *, resume: bool = False, progress: bool = True, command: str | None = None) -> dict:
    """Train, save, return a summary (timesteps, seconds, final eval)."""
    import time

    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback, EvalCallback
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    if cfg.algo not in ALGOS:
        raise ValueError(f"unknown algo {cfg.algo!r}; use one of {ALGOS}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    venv = VecMonitor(make_vec_env(cfg, cfg.num_envs, cfg.seed))
    eval_env = VecMonitor(make_vec_env(cfg, cfg.eval_envs, cfg.seed + 10_000))
    ckpt_dir = out / "checkpoints"
    latest = _latest_checkpoint(ckpt_dir) if resume else None
    algo_cls = {"ppo": PPO, "sac": SAC}[cfg.algo]
    if latest is not None:
        steps = int(latest.stem.split("_")[2])
        venv = VecNormalize.load(str(ckpt_dir / f"rl_model_vecnormalize_{steps}_steps.pkl"), venv)
        model = algo_cls.load(latest, env=venv, device="cpu")
        remaining = max(cfg.timesteps - model.num_timesteps, 0)
    else:
        if resume:
            print(f"no checkpoint in {ckpt_dir}: starting from scratch", file=sys.stderr)
        venv = VecNormalize(venv, norm_obs=True, norm_reward=True, gamma=cfg.gamma)
        policy_kwargs = {"net_arch": list(cfg.net_arch), "log_std_init": cfg.log_std_init}
        if cfg.algo == "ppo":
            model = PPO("MlpPolicy", venv, learning_rate=cfg.learning_rate, n_steps=cfg.n_steps,
                        batch_size=cfg.batch_size, n_epochs=cfg.n_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda,
                        policy_kwargs=policy_kwargs, tensorboard_log=str(out / "tb"), seed=cfg.seed, device="cpu",
                        verbose=0)
        else:
            model = SAC("MlpPolicy", venv, learning_rate=cfg.learning_rate, gamma=cfg.gamma,
                        policy_kwargs=policy_kwargs, tensorboard_log=str(out / "tb"), seed=cfg.seed, device="cpu",
                        train_freq=1, gradient_steps=max(1, cfg.num_envs // 8), verbose=0)
        remaining = cfg.timesteps
    eval_env = VecNormalize(eval_env, norm_obs=True, norm_reward=False, training=False)
    n = venv.num_envs
    callbacks = CallbackList([
        CheckpointCallback(save_freq=max(cfg.checkpoint_freq_steps // n, 1), save_path=str(ckpt_dir),
                           save_vecnormalize=True),
        EvalCallback(eval_env, eval_freq=max(cfg.eval_freq_steps // n, 1), n_eval_episodes=cfg.eval_envs,
                     best_model_save_path=str(out / "best"), log_path=str(out / "eval"), deterministic=True,
                     verbose=0),
    ])
    meta = {"task": cfg.task, "algo": cfg.algo, "train_config": asdict(cfg), "versions": _versions(),
            "command": command or " ".join(shlex.quote(a) for a in sys.argv), "resumed_from": str(latest or "")}
    from gsom_env.envs.config import make_config

    meta["env_config"] = make_config(cfg.env_config, cfg.task)
    (out / "config.json").write_text(json.dumps(meta, indent=2, default=str))
    t0 = time.perf_counter()
    model.learn(total_timesteps=remaining, callback=callbacks, progress_bar=progress,
                reset_num_timesteps=latest is None, tb_log_name=cfg.algo)
    seconds = time.perf_counter() - t0
    model.save(out / "model.zip")
    venv.save(str(out / "vecnormalize.pkl"))
    summary = {"timesteps": int(model.num_timesteps), "seconds": seconds, "steps_per_s": remaining / max(seconds, 1e-9),
               "out": str(out)}
    ev = out / "eval" / "evaluations.npz"
    if ev.exists():
        import numpy as np

        data = np.load(ev)
        summary["eval_mean_return_last"] = float(data["results"][-1].mean())
    (out / "train_summary.json").write_text(json.dumps(summary, indent=2))
    return summary
