"""Training recipes: the exact settings behind every committed policy, in one place.

:data:`SUGIYAMA22` is the recipe of ``models/ppo_sugiyama22`` (PPO, one AV, the sugiyama22
task). :func:`command` writes it as the one ``gsom-env train`` command that reproduces it, and
:func:`train_config` as a :class:`agents.train.TrainConfig`. The ablation variants of
``scripts/rl_study.py`` are small changes of it (:data:`ABLATIONS`).

The recipe, and why:

- **action**: ``speed_offset`` (target speed = the AV's own 38 s mean speed + a x 3 m/s,
  tracked with a 1 s time constant): the structure of PI with saturation, which adapts to any
  ring length by itself, so the policy learns only the offset;
- **decisions once a second** (``action_repeat`` 10 at dt 0.1 s): exploration noise at 10 Hz
  excites the humans' waves and buries the credit of a damping decision; at 1 Hz PPO learns
  damping within minutes;
- **reward** in the protocol's unit (``reward_speed_norm="equilibrium"``): ``speed`` (the Edie
  mean speed / v*) minus a weighted ``wave`` (the spatial std of the streaming Edie cell speeds /
  v*: the stop-and-go amplitude, seen by the reconstruction core), small ``accel`` and
  ``failsafe`` penalties (smooth driving that does not lean on the safety layer);
- **observation** ``local+macro`` with the AV's own mean speed: its speed, relative speed and gap,
  the density, speed and omega of 3 cells downstream and 3 upstream (the waves coming at it);
- PPO: 64 rings, 64 decisions per rollout, minibatch 2048, 10 epochs, gamma 0.99, GAE 0.95,
  learning rate 3e-4 decaying linearly, initial log std -1, a (64, 64) tanh network.
"""

from __future__ import annotations

import copy
import json
import shlex

__all__ = ["SUGIYAMA22", "ABLATIONS", "command", "train_config"]

SUGIYAMA22 = {
    "task": "sugiyama22",
    "timesteps": 2_000_000,  # decisions; x action_repeat 10 = 20 M env steps of 0.1 s
    "num_envs": 64,
    "env_config": {
        "obs": "local+macro", "obs_mean_speed_s": 38.0, "action_mode": "speed_offset", "action_repeat": 10,
        "reward_speed_norm": "equilibrium",
        "reward_weights": {"speed": 1.0, "wave": 4.0, "accel": 0.2, "failsafe": 0.2},
    },
    "train_config": {
        "log_std_init": -1.0, "learning_rate": 3e-4, "lr_schedule": "linear", "n_steps": 64, "batch_size": 2048,
        "n_epochs": 10, "gamma": 0.99, "gae_lambda": 0.95, "eval_freq_steps": 200_000,
    },
}


def _variant(**changes) -> dict:
    r = copy.deepcopy(SUGIYAMA22)
    for path, value in changes.items():
        where = r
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
    "uniformity instead of wave": _variant(env_config__reward_weights__wave=0.0,
                                           env_config__reward_weights__uniformity=4.0),
    "+ recon and fd_spread terms": _variant(env_config__reward_weights__recon=1.0,
                                            env_config__reward_weights__fd_spread=1.0),
    "no failsafe penalty": _variant(env_config__reward_weights__failsafe=0.0),
    "decisions every 0.1 s": _variant(env_config__action_repeat=1, timesteps=2_000_000,
                                      train_config__n_steps=512, train_config__gamma=0.999,
                                      train_config__gae_lambda=0.97),
}


def command(recipe: dict, *, seed: int, out: str) -> str:
    """The ``gsom-env train`` command line of a recipe."""
    return (f"gsom-env train --task {recipe['task']} --timesteps {recipe['timesteps']} --seed {seed} "
            f"--num-envs {recipe['num_envs']} --config {shlex.quote(json.dumps(recipe['env_config']))} "
            f"--train-config {shlex.quote(json.dumps(recipe['train_config']))} --out {out} --no-progress")


def train_config(recipe: dict, *, seed: int):
    """The :class:`agents.train.TrainConfig` of a recipe."""
    from .train import TrainConfig

    return TrainConfig(task=recipe["task"], timesteps=recipe["timesteps"], seed=seed, num_envs=recipe["num_envs"],
                       env_config=copy.deepcopy(recipe["env_config"]), **recipe["train_config"])
