"""Residual policies on PI with saturation: the learned action shifts the controller's speed
command, v_cmd + a x residual_mps (a in [-1, 1]), and the controller tracks the shifted command
with its own failsafe; the env's safety layer still applies on top.

PI with saturation brings the structure that carries over to any ring length (its target is the
AV's own 38 s mean speed plus a gap-dependent catch-up); the residual learns what PI, tuned for
the 260 m ring of Stern et al. 2018, leaves on the table for the reward at hand.
``ResidualVecEnv`` wraps an SB3 VecEnv for training; :class:`ResidualPolicy` runs a
trained residual model in the evaluation. Single-AV and multi-AV rings alike: one offset per AV
slot.
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper

from .controllers import PISaturation, make_controller

__all__ = ["RESIDUAL_BASES", "ResidualVecEnv", "ResidualPolicy", "make_base"]

RESIDUAL_BASES = ("pi_saturation",)


def make_base(name: str, config: dict, obs_dim: int, slots: int) -> PISaturation:
    if name not in RESIDUAL_BASES:
        raise ValueError(f"residual_on={name!r}: residual policies are built on {', '.join(RESIDUAL_BASES)}")
    return make_controller(name, config, obs_dim=obs_dim, slots=slots)


def residual_action(base: PISaturation, obs: np.ndarray, residual: np.ndarray, residual_mps: float) -> np.ndarray:
    """The env action of ``base`` with its speed command shifted by ``residual`` x residual_mps."""
    o = np.atleast_2d(obs)
    base.offset_mps = np.clip(np.asarray(residual, dtype=np.float64).reshape(o.shape[0], -1), -1.0, 1.0) * residual_mps
    return base(o)


class ResidualVecEnv(VecEnvWrapper):
    """The learned action of every env is a residual on ``base``'s speed command (see module doc).
    The base controller sees the raw observation (wrap VecNormalize outside this)."""

    def __init__(self, venv, config: dict, *, base: str = "pi_saturation", residual_mps: float = 2.0):
        super().__init__(venv)
        if not residual_mps > 0:
            raise ValueError(f"residual_mps must be > 0, got {residual_mps}")
        self.base = make_base(base, config, venv.observation_space.shape[0], venv.action_space.shape[0])
        self.residual_mps = float(residual_mps)
        self._obs = None

    def reset(self):
        self._obs = self.venv.reset()
        self.base.reset()
        return self._obs

    def step_async(self, actions):
        self.venv.step_async(residual_action(self.base, self._obs, actions, self.residual_mps))

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        if dones.any():
            self.base.reset(np.flatnonzero(dones))  # auto-reset envs: the controller starts afresh
        self._obs = obs
        return obs, rewards, dones, infos


class ResidualPolicy:
    """A trained residual model (a ``_Trained`` from :func:`agents.evaluate.load_policy`) on ``base``."""

    stateful = True

    def __init__(self, model, base: PISaturation, residual_mps: float):
        self.model, self.base, self.residual_mps = model, base, float(residual_mps)

    def reset(self, mask=None):
        self.base.reset(mask)

    def __call__(self, obs):
        single = np.ndim(obs) == 1
        act = residual_action(self.base, obs, self.model(np.atleast_2d(obs)), self.residual_mps)
        return act[0] if single else act
