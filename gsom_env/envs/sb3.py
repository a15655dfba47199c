"""Stable-Baselines3 ``VecEnv`` over the batched ring core (no per-env Python objects).

SB3 contract: ``step_wait`` resets finished envs in the same step and returns the new episode's
first observation; for those envs ``infos[i]`` holds ``terminal_observation`` (the last
observation of the ended episode), ``TimeLimit.truncated`` (True when it ended by the time
limit, not by a collision, so SB3 bootstraps its value) and ``episode_metrics``. Every env gets
its own info dict. ``get_attr`` / ``set_attr`` / ``env_method`` act on exactly the indexed envs,
as ``DummyVecEnv`` does: each env of the core is seen through a view (:class:`CoreEnvView`) whose
per-env methods (``reset``, ``seed``, ``render``, ``episode_metrics``, ``info``) touch only that
env; other attributes are the VecEnv's own (one shared core), read once per index, and set only
for all envs at once (a subset is refused). Seeding follows :mod:`gsom_env.envs.seeding`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from ..errors import GsomError
from .config import make_env_config
from .core import RingCore

if TYPE_CHECKING:
    from collections.abc import Iterable

    from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices

__all__ = ["RingMixedSB3VecEnv", "CoreVecEnvMixin", "CoreEnvView", "empty_infos"]

_NO_INFO: dict = {}  # never handed out, only copied


def empty_infos(n: int) -> list[dict]:
    """``n`` distinct empty dicts, SB3's per-env ``infos`` of a step (each env's own dict: a caller
    may fill or keep one). ``dict.copy`` mapped in C over one empty dict takes half the time of a
    ``[{} for _ in range(n)]`` comprehension (31 against 58 microseconds at 1024 envs, measured)."""
    return list(map(dict.copy, [_NO_INFO] * n))


class CoreEnvView:
    """Env ``index`` of a batched core seen as a sub-env (what ``env_method`` calls on)."""

    def __init__(self, vec, index: int):
        self._vec, self.index = vec, int(index)

    @property
    def _core(self):
        return self._vec.core

    def core_envs(self) -> list[int]:
        """The core's env ids this view covers (one env; a ring of several AV entries in the multi-agent VecEnv)."""
        return [self.index]

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start a new episode of this env only (seeded with ``seed`` when given); returns its observation."""
        ids = self.core_envs()
        if seed is not None:
            self._core.seed_each([seed] * len(ids), ids)
        self._core.reset(ids, options)
        return self._vec._env_obs(self.index)

    def seed(self, seed: int | None = None):
        ids = self.core_envs()
        self._core.seed_each([seed] * len(ids), ids)
        return [seed]

    def render(self):
        from .render import render_frame

        return render_frame(self._core, self.core_envs()[0])

    def episode_metrics(self) -> dict:
        return self._core.episode_summary(self.core_envs()[0])

    def info(self) -> dict:
        return self._core.info(self.core_envs()[0])


class CoreVecEnvMixin:
    """VecEnv plumbing for envs that are one batched core, not a list of sub-env objects."""

    if TYPE_CHECKING:  # provided by VecEnv, which the classes using this mixin also derive from
        num_envs: int
        core: RingCore

        def _get_indices(self, indices: VecEnvIndices) -> Iterable[int]: ...

    def close(self) -> None:
        pass

    def _env_obs(self, index: int):
        return self.core.obs[index].copy()

    def _view(self, i: int) -> CoreEnvView:
        return CoreEnvView(self, i)

    def get_attr(self, attr_name, indices=None):
        out = []
        for i in self._get_indices(indices):
            view = self._view(i)
            out.append(getattr(view, attr_name) if hasattr(CoreEnvView, attr_name) else getattr(self, attr_name))
        return out

    def set_attr(self, attr_name, value, indices=None) -> None:
        idx = list(self._get_indices(indices))
        if sorted(idx) != list(range(self.num_envs)):
            raise GsomError(
                f"set_attr({attr_name!r}) on envs {idx}: these envs share one batched core, so an "
                "attribute can only be set for all of them (indices=None)"
            )
        setattr(self, attr_name, value)

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        """Call ``method_name`` on exactly the indexed envs: a per-env method of :class:`CoreEnvView`
        (``reset``, ``seed``, ``render``, ``episode_metrics``, ``info``) on each env's view; any other
        is the VecEnv's own method, called once per index."""
        out = []
        for i in self._get_indices(indices):
            target = self._view(i) if hasattr(CoreEnvView, method_name) else self
            out.append(getattr(target, method_name)(*method_args, **method_kwargs))
        return out

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._get_indices(indices)]


class RingMixedSB3VecEnv(CoreVecEnvMixin, VecEnv):
    def __init__(
        self, num_envs: int = 1, config: dict | None = None, task: str | None = None, seed: int | None = 0, **kwargs
    ):
        self.config = make_env_config(config, task, **kwargs)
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
        infos = empty_infos(self.num_envs)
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
