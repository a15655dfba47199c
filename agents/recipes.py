"""Training recipes: the exact settings behind every committed policy, in one place.

:data:`SUGIYAMA22` is the recipe of ``models/ppo_sugiyama22`` (PPO, one AV, the sugiyama22
task). :func:`command` writes it as the one ``gsom-env train`` command that reproduces it, and
:func:`train_config` as a :class:`agents.train.TrainConfig`. The ablation variants of
``scripts/rl_study.py`` are small changes of it (:data:`ABLATIONS`).

The recipe, and why:

- **action** ``pi_residual`` (PI with saturation, Stern et al. 2018, run inside the env at every
  step; the action shifts its speed command by a x 2 m/s): action 0 is PI itself, which keeps its
  own gaps (its saturation slows it when the gap closes), so the policy learns only where a
  deviation from PI pays. Under protocol v2 this is what keeps a trained policy ``safe``: the
  v1 recipe's ``speed_offset`` action (the AV's own 38 s mean speed + a x 3 m/s, no gap in the
  command) learned to accelerate into the jam it started in, capped by the failsafe in 6.1-9.2 %
  of its steps (21-28 % at 200 m), with failsafe weights 0.2, 1, 10 and 50 alike (dev seeds
  100-102); with ``pi_residual`` 0.25 % and a score of 0.815 against PI's 0.774 (same seeds);
- **decisions once a second** (``action_repeat`` 10 at dt 0.1 s): exploration noise at 10 Hz
  excites the humans' waves and buries the credit of a damping decision;
- **reward** in the protocol's unit (``reward_speed_norm="equilibrium"``): 2 x ``speed`` (the Edie
  mean speed / v*) minus ``speed_std`` (the vehicles' speed std / v*: with speed, the protocol's
  score step by step), ``wave`` (the spatial std of the streaming Edie cell speeds / v*: the
  stop-and-go amplitude the reconstruction core sees), 5 x ``accel`` (the AV's squared
  acceleration / max braking), 10 x ``failsafe`` (driving that leans on the safety layer),
  0.5 x ``action`` (the absolute offset: deviations must pay for themselves, and an L1 penalty
  pulls a small steady offset all the way to 0; with the squared offset the trained policies
  kept a 0.04-0.1 m/s oscillation of their speed command after the waves were gone, measured on
  the development seeds at 245 m) and 2 x ``time_gap`` (the shortfall below ISO 15622's 0.8 s:
  without it the v1 policy followed at 0.36 s, 43 % of its time below 0.8 s; with it 1.5 %);
- **observation** ``local+macro`` with the AV's own 38 s mean speed: its speed, relative speed and
  gap, the density, speed and omega of 3 cells downstream and 3 upstream (the waves coming at it);
- PPO: 64 rings, 64 decisions per rollout, minibatch 2048, 10 epochs, gamma 0.99, GAE 0.95,
  learning rate 3e-4 decaying linearly, initial log std -1.5 (small offsets first), a (64, 64)
  tanh network; 2 M decisions = 20 M env steps, the issue's budget.
"""

from __future__ import annotations

import copy
import json
import shlex
from typing import Any

__all__ = ["SUGIYAMA22", "RECIPES", "ABLATIONS", "command", "train_config"]

SUGIYAMA22 = {
    "task": "sugiyama22",
    "timesteps": 2_000_000,  # decisions; x action_repeat 10 = 20 M env steps of 0.1 s
    "num_envs": 64,
    "env_config": {
        "obs": "local+macro",
        "obs_mean_speed_s": 38.0,
        "action_mode": "pi_residual",
        "speed_offset_mps": 2.0,
        "action_repeat": 10,
        "reward_speed_norm": "equilibrium",
        "reward_weights": {
            "speed": 2.0,
            "speed_std": 1.0,
            "wave": 1.0,
            "accel": 5.0,
            "failsafe": 10.0,
            "action": 0.5,
            "time_gap": 2.0,
        },
    },
    "train_config": {
        "log_std_init": -1.5,
        "learning_rate": 3e-4,
        "lr_schedule": "linear",
        "n_steps": 64,
        "batch_size": 2048,
        "n_epochs": 10,
        "gamma": 0.99,
        "gae_lambda": 0.95,
        "eval_freq_steps": 200_000,
    },
}


RECIPES = {"sugiyama22": SUGIYAMA22}  # `gsom-env train --recipe NAME`: its env and training settings


def _variant(**changes) -> dict:
    r = copy.deepcopy(SUGIYAMA22)
    for path, value in changes.items():
        where: Any = r
        keys = path.split("__")
        for k in keys[:-1]:
            where = where[k]
        if value is None:
            where.pop(keys[-1], None)
        else:
            where[keys[-1]] = value
    return r


ABLATIONS = {
    "recipe": SUGIYAMA22,
    "obs local (no macroscopic cells)": _variant(env_config__obs="local"),
    "no wave term": _variant(env_config__reward_weights__wave=0.0),
    "no speed_std term": _variant(env_config__reward_weights__speed_std=0.0),
    "no action term": _variant(env_config__reward_weights__action=0.0),
    "+ recon and fd_spread terms": _variant(
        env_config__reward_weights__recon=1.0, env_config__reward_weights__fd_spread=1.0
    ),
    "speed_offset action (own mean speed +-3 m/s, no PI inside)": _variant(
        env_config__action_mode="speed_offset", env_config__speed_offset_mps=3.0
    ),
    "no time_gap term": _variant(env_config__reward_weights__time_gap=0.0),
    "decisions every 0.1 s": _variant(
        env_config__action_repeat=1, train_config__n_steps=512, train_config__gamma=0.999, train_config__gae_lambda=0.97
    ),
}


def command(recipe: dict, *, seed: int, out: str) -> str:
    """The ``gsom-env train`` command line of a recipe."""
    return (
        f"gsom-env train --task {recipe['task']} --timesteps {recipe['timesteps']} --seed {seed} "
        f"--num-envs {recipe['num_envs']} --config {shlex.quote(json.dumps(recipe['env_config']))} "
        f"--train-config {shlex.quote(json.dumps(recipe['train_config']))} --out {out} --no-progress"
    )


def train_config(recipe: dict, *, seed: int):
    """The :class:`agents.train.TrainConfig` of a recipe."""
    from .train import TrainConfig

    return TrainConfig(
        task=recipe["task"],
        timesteps=recipe["timesteps"],
        seed=seed,
        num_envs=recipe["num_envs"],
        env_config=copy.deepcopy(recipe["env_config"]),
        **recipe["train_config"],
    )
