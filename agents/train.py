"""Train AV policies with Stable-Baselines3 on the native batched VecEnv.

    gsom-env train --task sugiyama22 --algo ppo --timesteps 2000000 --seed 0 --out models/ppo_sugiyama22

What it sets up: ``RingMixedSB3VecEnv`` (``--num-envs`` rings in one batched core), VecMonitor,
VecNormalize (observations and rewards), tensorboard logs (``OUT/tb``: SB3's losses plus the
traffic of finished training episodes under ``traffic/``: mean speed, speed std, collisions,
omega spread, wave amplitude), checkpoints (``OUT/checkpoints/step_N``, each a policy folder with
its normalisation, plus the optimizer state for ``--resume``), an eval callback on a separate env
seeded from the development range (``OUT/eval``; its best model in ``OUT/best``, a policy folder),
a progress bar, the learning curve (``OUT/learning_curve.png``) and the full config in
``OUT/config.json`` (arguments, env config, package versions, the command line). Every policy
folder is the safe format of :mod:`agents.policy_io` (no pickles). ``--resume`` continues from
the latest checkpoint (weights, optimizer, normalisation, step count) up to ``--timesteps``; the
checkpoint is loaded and checked (finite weights, optimizer state and normalisation, the run's
architecture) before anything is written, so a failed resume leaves the run folder as it was,
and the run's own files (``config.json``, the policy) are rewritten only by the final save.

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
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from stable_baselines3.common.vec_env import VecEnv

__all__ = ["TrainConfig", "train", "ALGOS", "latest_checkpoint"]

ALGOS = ("ppo", "sac")


def _h(text):
    return {"help": text}


@dataclass
class TrainConfig:
    """Training settings; every field is a ``gsom-env train`` flag (``--field-name``)."""

    task: str = field(default="sugiyama22", metadata=_h("task preset"))
    algo: str = field(default="ppo", metadata=_h("ppo or sac"))
    timesteps: int = field(default=2_000_000, metadata=_h("total environment steps"))
    seed: int = field(default=0, metadata=_h("training seed (envs, network, sampling)"))
    num_envs: int = field(default=32, metadata=_h("rings in the batched training env"))
    eval_envs: int = field(default=8, metadata=_h("rings of the eval env (development seeds)"))
    eval_freq_steps: int = field(default=200_000, metadata=_h("env steps between evaluations"))
    checkpoint_freq_steps: int = field(default=500_000, metadata=_h("env steps between checkpoints"))
    learning_rate: float = field(default=3e-4, metadata=_h("Adam learning rate"))
    lr_schedule: str = field(default="constant", metadata=_h("'constant', or 'linear' decay to 0 over the run"))
    n_steps: int = field(default=512, metadata=_h("PPO rollout length per env"))
    batch_size: int = field(default=2048, metadata=_h("PPO minibatch size"))
    n_epochs: int = field(default=10, metadata=_h("PPO epochs per rollout"))
    gamma: float = field(default=0.999, metadata=_h("discount factor"))
    gae_lambda: float = field(default=0.97, metadata=_h("GAE lambda"))
    ent_coef: float = field(default=0.0, metadata=_h("PPO entropy coefficient"))
    clip_range: float = field(default=0.2, metadata=_h("PPO clip range"))
    net_arch: tuple[int, ...] = field(default=(64, 64), metadata=_h("hidden layer widths"))
    log_std_init: float = field(default=0.0, metadata=_h("initial log std of the Gaussian policy"))
    multi_agent: bool = field(default=False, metadata=_h("shared policy over every AV of every ring"))
    residual_on: str | None = field(default=None, metadata=_h("'pi_saturation': learn a residual on its speed command"))
    residual_mps: float = field(default=2.0, metadata=_h("residual range (m/s)"))
    env_config: dict = field(default_factory=dict, metadata=_h("env config overrides"))

    def __post_init__(self):
        from gsom_env.errors import GsomError
        from gsom_env.validate import integer, number

        if self.algo not in ALGOS:
            raise GsomError(f"unknown algo {self.algo!r}; use one of {ALGOS}")
        for k, lo in (
            ("timesteps", 1),
            ("num_envs", 1),
            ("eval_envs", 1),
            ("eval_freq_steps", 1),
            ("checkpoint_freq_steps", 1),
            ("n_steps", 2),
            ("batch_size", 2),
            ("n_epochs", 1),
        ):
            setattr(self, k, integer(getattr(self, k), f"train config {k}", lo=lo))
        for k, lo, hi in (
            ("learning_rate", 0.0, 1.0),
            ("gamma", 0.0, 1.0),
            ("gae_lambda", 0.0, 1.0),
            ("ent_coef", 0.0, 1.0),
            ("clip_range", 0.0, 10.0),
            ("log_std_init", -20.0, 5.0),
            ("residual_mps", 0.0, 50.0),
        ):
            setattr(self, k, number(getattr(self, k), f"train config {k}", lo=lo, hi=hi))
        self.net_arch = tuple(integer(w, "train config net_arch", lo=1, hi=8192) for w in self.net_arch)
        if self.lr_schedule not in ("constant", "linear"):
            raise GsomError(f"lr_schedule must be 'constant' or 'linear', got {self.lr_schedule!r}")
        if self.residual_on is not None and self.residual_on != "pi_saturation":
            raise GsomError(f"residual_on={self.residual_on!r}: residual policies are built on 'pi_saturation'")


def _versions() -> dict:
    import gymnasium
    import stable_baselines3
    import torch

    import gsom_env

    from .evaluate import code_version

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "gsom_env": gsom_env.__version__,
        "code_version": code_version(),
    }


def make_vec_env(cfg: TrainConfig, num_envs: int, seed: int):
    venv: VecEnv
    if cfg.multi_agent:
        from gsom_env.envs.multiagent import SharedPolicyVecEnv

        venv = SharedPolicyVecEnv(num_envs, config=cfg.env_config, task=cfg.task, seed=seed)
    else:
        from gsom_env.envs.sb3 import RingMixedSB3VecEnv

        venv = RingMixedSB3VecEnv(num_envs, config=cfg.env_config, task=cfg.task, seed=seed)
    if cfg.residual_on:
        from gsom_env.envs.config import make_config

        from .residual import ResidualVecEnv

        venv = ResidualVecEnv(
            venv, make_config(cfg.env_config, cfg.task), base=cfg.residual_on, residual_mps=cfg.residual_mps
        )
    return venv


def latest_checkpoint(folder: Path):
    """The ``checkpoints/step_N`` folder with the largest N, or None."""
    steps = sorted(
        (int(p.name.split("_")[1]), p)
        for p in Path(folder).glob("step_*")
        if p.is_dir() and p.name.split("_")[1].isdigit() and (p / "optimizer.safetensors").exists()
    )
    return steps[-1][1] if steps else None


def _callbacks(cfg, out, meta, venv_norm):
    from stable_baselines3.common.callbacks import BaseCallback

    from .policy_io import Normalization, save_optimizer, save_policy_folder

    def save(model, folder, with_optimizer):
        save_policy_folder(
            folder,
            model,
            Normalization.from_vecnormalize(venv_norm),
            meta,
            algo=cfg.algo,
            net_arch=cfg.net_arch,
            log_std_init=cfg.log_std_init,
        )
        if with_optimizer:
            save_optimizer(
                Path(folder) / "optimizer.safetensors",
                model.policy.optimizer,
                {"num_timesteps": int(model.num_timesteps), "n_updates": int(getattr(model, "_n_updates", 0))},
            )

    class Checkpoints(BaseCallback):
        def __init__(self, every):
            super().__init__()
            self.every, self.next = int(every), None

        def _on_step(self) -> bool:
            if self.next is None:
                self.next = (self.num_timesteps // self.every + 1) * self.every
            if self.num_timesteps >= self.next:
                save(self.model, out / "checkpoints" / f"step_{self.num_timesteps}", True)
                self.next += self.every
            return True

    class Best(BaseCallback):
        def _on_step(self) -> bool:
            save(self.model, out / "best", False)
            return True

    class Traffic(BaseCallback):
        """Traffic metrics of finished training episodes to tensorboard (``traffic/...``)."""

        keys = ("mean_speed_mps", "speed_std_mps", "collision", "omega_spread", "wave_std_mps", "failsafe_mean_mps2")

        def __init__(self):
            super().__init__()
            self.buf = {k: [] for k in self.keys}

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", []):
                m = info.get("episode_metrics")
                if m:
                    for k in self.keys:
                        self.buf[k].append(float(m[k]))
            if self.buf["mean_speed_mps"]:
                for k, v in self.buf.items():
                    self.logger.record_mean(f"traffic/{k}", float(np.mean(v)))
                self.buf = {k: [] for k in self.keys}
            return True

    return save, Checkpoints, Best, Traffic


def train(
    cfg: TrainConfig, out_dir, *, resume: bool = False, progress: bool = True, command: str | None = None
) -> dict:
    """Train, save (safe format), return a summary (timesteps, seconds, final eval)."""
    import gsom_env  # noqa: F401  (before torch: it sets OpenMP's wait, gsom_env/openmp.py)

    # isort: split
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CallbackList, EvalCallback
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from gsom_env.envs.config import make_config
    from gsom_env.errors import GsomError
    from gsom_env.fileio import write_json_atomic

    from .policy_io import load_optimizer, load_policy_folder
    from .protocol import DEV_SEEDS

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    env_cfg = make_config(cfg.env_config, cfg.task)
    venv = VecNormalize(
        VecMonitor(make_vec_env(cfg, cfg.num_envs, cfg.seed)), norm_obs=True, norm_reward=True, gamma=cfg.gamma
    )
    eval_env = VecNormalize(
        VecMonitor(make_vec_env(cfg, cfg.eval_envs, DEV_SEEDS[0])), norm_obs=True, norm_reward=False, training=False
    )
    latest = latest_checkpoint(out / "checkpoints") if resume else None
    if resume and latest is None:
        print(f"no checkpoint in {out / 'checkpoints'}: starting from scratch", file=sys.stderr)
    policy_kwargs = {"net_arch": list(cfg.net_arch), "log_std_init": cfg.log_std_init}
    lr = cfg.learning_rate if cfg.lr_schedule == "constant" else (lambda progress: cfg.learning_rate * progress)
    model: PPO | SAC
    if cfg.algo == "ppo":
        model = PPO(
            "MlpPolicy",
            venv,
            learning_rate=lr,
            n_steps=cfg.n_steps,
            batch_size=cfg.batch_size,
            n_epochs=cfg.n_epochs,
            gamma=cfg.gamma,
            gae_lambda=cfg.gae_lambda,
            ent_coef=cfg.ent_coef,
            clip_range=cfg.clip_range,
            policy_kwargs=policy_kwargs,
            tensorboard_log=str(out / "tb"),
            seed=cfg.seed,
            device="cpu",
            verbose=0,
        )
    else:
        policy_kwargs.pop("log_std_init")
        model = SAC(
            "MlpPolicy",
            venv,
            learning_rate=lr,
            gamma=cfg.gamma,
            policy_kwargs=policy_kwargs,
            tensorboard_log=str(out / "tb"),
            seed=cfg.seed,
            device="cpu",
            train_freq=1,
            gradient_steps=max(1, cfg.num_envs // 8),
            verbose=0,
        )
    remaining = cfg.timesteps
    if latest is not None:  # load and check everything before any file of the run is written
        loaded = load_policy_folder(latest)  # refuses non-finite weights
        try:
            model.policy.load_state_dict(loaded.policy.state_dict())
        except (RuntimeError, ValueError) as err:
            raise GsomError(
                f"checkpoint {latest} does not fit this run's network ({str(err).splitlines()[0]}); resume with the "
                "settings the run was started with"
            ) from None
        extra = load_optimizer(latest / "optimizer.safetensors", model.policy.optimizer)  # refuses non-finite state
        steps = extra.get("num_timesteps")
        if not isinstance(steps, int) or steps < 0:
            raise GsomError(f"checkpoint {latest}: optimizer.safetensors has no valid num_timesteps ({steps!r})")
        model.num_timesteps = steps
        model._n_updates = int(extra.get("n_updates", 0))
        if loaded.norm is not None:
            loaded.norm.to_vecnormalize(venv)
        remaining = max(cfg.timesteps - model.num_timesteps, 0)
    meta = {
        "task": cfg.task,
        "algo": cfg.algo,
        "train_config": asdict(cfg),
        "versions": _versions(),
        "command": command or " ".join(shlex.quote(a) for a in sys.argv),
        "resumed_from": str(latest or ""),
        "env_config": env_cfg,
    }
    save, Checkpoints, Best, Traffic = _callbacks(cfg, out, meta, venv)
    n = venv.num_envs
    callbacks = CallbackList(
        [
            Checkpoints(cfg.checkpoint_freq_steps),
            Traffic(),
            EvalCallback(
                eval_env,
                eval_freq=max(cfg.eval_freq_steps // n, 1),
                n_eval_episodes=cfg.eval_envs,
                best_model_save_path=None,
                callback_on_new_best=Best(),
                log_path=str(out / "eval"),
                deterministic=True,
                verbose=0,
            ),
        ]
    )
    if latest is None and not (out / "policy.safetensors").exists():
        # a new run shows its config at once; a resumed run (or a folder holding a policy) keeps its files
        # until the final save below rewrites them together, so a failed resume leaves the run as it was
        write_json_atomic(out / "config.json", json.loads(json.dumps(meta, default=str)))
    t0 = time.perf_counter()
    model.learn(
        total_timesteps=remaining,
        callback=callbacks,
        progress_bar=progress,
        reset_num_timesteps=latest is None,
        tb_log_name=cfg.algo,
    )
    seconds = time.perf_counter() - t0
    save(model, out, False)
    summary = {
        "timesteps": int(model.num_timesteps),
        "seconds": seconds,
        "steps_per_s": remaining / max(seconds, 1e-9),
        "out": str(out),
    }
    ev = out / "eval" / "evaluations.npz"
    if ev.exists():
        data = np.load(ev, allow_pickle=False)
        summary["eval_mean_return_last"] = float(data["results"][-1].mean())
        _learning_curve(data, out / "learning_curve.png", f"{cfg.algo.upper()} on {cfg.task} (seed {cfg.seed})")
    write_json_atomic(out / "train_summary.json", summary)
    return summary


def _learning_curve(data, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gsom_env.fileio import atomic_path

    steps, res = data["timesteps"], data["results"]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(steps, res.mean(axis=1), "o-", ms=3)
    ax.fill_between(steps, res.min(axis=1), res.max(axis=1), alpha=0.25)
    ax.set_xlabel("env steps")
    ax.set_ylabel("eval return (development seeds)")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
