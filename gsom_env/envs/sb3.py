"""Stable-Baselines3 ``VecEnv`` over the batched ring core (no per-env Python objects).

SB3 contract: ``step_wait`` resets finished envs in the same step and returns the new episode's
first observation; for those envs ``infos[i]`` holds ``terminal_observation`` (the last
observation of the ended episode), ``TimeLimit.truncated`` (True when it ended by the time
limit, not by a collision, so SB3 bootstraps its value) and ``episode_metrics``. Every env gets
its own info dict. ``get_attr`` / ``set_attr`` / ``env_method`` act on the one core: attributes
of the VecEnv itself, once per requested index (``set_attr`` with ``indices`` other than all
envs is refused: the envs share one core). Seeding follows :mod:`gsom_env.envs.seeding`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from ..errors import GsomError
from .config import make_config
from .core import RingCore

if TYPE_CHECKING:
    from collections.abc import Iterable

    from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices

__all__ = ["RingMixedSB3VecEnv", "CoreVecEnvMixin"]


class CoreVecEnvMixin:
    """VecEnv plumbing for envs that are one batched core, not a list of sub-env objects."""

    if TYPE_CHECKING:  # provided by VecEnv, which the classes using this mixin also derive from
        num_envs: int

        def _get_indices(self, indices: VecEnvIndices) -> Iterable[int]: ...

    def close(self) -> None:
        pass

    def get_attr(self, attr_name, indices=None):
        value = getattr(self, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name, value, indices=None) -> None:
        idx = list(self._get_indices(indices))
        if sorted(idx) != list(range(self.num_envs)):
            raise GsomError(
                f"set_attr({attr_name!r}) on envs {idx}: these envs share one batched core, so an "
                "attribute can only be set for all of them (indices=None)"
            )
        setattr(self, attr_name, value)

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        method = getattr(self, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._get_indices(indices)]


class RingMixedSB3VecEnv(CoreVecEnvMixin, VecEnv):
    def __init__(
        self, num_envs: int = 1, config: dict | None = None, task: str | None = None, seed: int | None = 0, **kwargs
    ):
        self.config = make_config(config, task, **kwargs)
        self.core = RingCore(num_envs, self.config)
        obs_space = spaces.Box(self.core.obs_low, self.core.obs_high, dtype=np.float32)
        act_space = spaces.Box(-1.0, 1.0, (self.core.slots,), dtype=np.float32)
        self.render_mode = "rgb_array"
        super().__init__(self.core.E, obs_space, act_space)
        self._actions = None
        self._base_seed = seed
        self._seeded = False

    def reset(self):
        seed = self._seeds[0] if any(s is not None for s in self._seeds) else None
        if seed is not None or not self._seeded:
            self.core.seed(seed if seed is not None else self._base_seed)
            self._seeded = True
        self._reset_seeds()
        opts = self._options[0] if self._options and self._options[0] else None
        self.core.reset(None, opts)
        self._reset_options()
        return self.core.obs.copy()

    def step_async(self, actions) -> None:
        self._actions = actions

    def step_wait(self):
        c = self.core
        c.step(self._actions)
        obs = c.obs.copy()
        rewards = c.reward.astype(np.float32)
        term, trunc = c.terminated.copy(), c.truncated.copy()
        dones = term | trunc
        infos = [{} for _ in range(self.num_envs)]
        done = np.flatnonzero(dones)
        if done.size:
            for e in done:
                infos[e] = {
                    "terminal_observation": obs[e].copy(),
                    "TimeLimit.truncated": bool(trunc[e] and not term[e]),
                    "episode_metrics": c.episode_summary(e),
                }
            c.reset(done)
            obs[done] = c.obs[done]
        return obs, rewards, dones, infos

    def get_images(self):
        from .render import render_frame

        return [render_frame(self.core, e) for e in range(self.num_envs)]
