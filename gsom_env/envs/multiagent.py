"""Multi-AV decentralised control on one ring: a PettingZoo ``ParallelEnv``, and a shared-policy
SB3 VecEnv that puts every AV of every ring in one batch.

Agents ``av_0 .. av_{A-1}`` are the AVs of the ring (``num_avs``, any count; they are evenly
spaced, or placed at ``options["av_positions"]`` on reset). Each sees its own slot of the ring
observation (``local+macro`` by default: its speed, relative speed and gap, and the cells around
it) and acts with one value in [-1, 1] (its acceleration, as in the single-agent env).
``reset(options=...)`` uses ``ring_length_m``, ``num_avs`` and ``av_positions`` and ignores
other keys (PettingZoo's API test passes arbitrary ones).

Per-agent reward (documented split, computed once in the kernel: :mod:`gsom_env.envs.reward`):
every term of the env's reward but the ones that are means over the AVs (the same for every AV of
the ring), plus the agent's own values of those (accel, failsafe, action, time_gap) x their
weights, summed over the decision's ``action_repeat`` steps. With one AV it is exactly the env's
reward; with every slot filled the agents' mean is the env's reward.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from ..errors import GsomError
from .config import ConfigError, make_env_config
from .core import RingCore
from .sb3 import CoreEnvView, CoreVecEnvMixin, empty_infos

__all__ = ["RingMultiAgentEnv", "SharedPolicyVecEnv", "agent_rewards"]


def _config(config, task, kwargs, *, variable_avs: bool = False):
    cfg = make_env_config(config, task, **kwargs)
    if cfg.av_share is not None and not variable_avs:
        raise ConfigError("the multi-agent env needs a fixed number of AVs: set num_avs (and av_share=None)")
    if cfg.max_avs < 1 or cfg.av_policy != "external":
        raise ConfigError("the multi-agent env needs num_avs >= 1 and av_policy='external'")
    return cfg


def agent_rewards(core: RingCore) -> np.ndarray:
    """(E, A) per-agent rewards: the system terms + the AV's own accel / failsafe / action / time_gap terms."""
    return core.agent_rewards()


class RingMultiAgentEnv(ParallelEnv):
    metadata = {"name": "gsom_ring_multiagent_v0", "render_modes": ["rgb_array"]}

    def __init__(self, config: dict | None = None, task: str | None = None, render_mode: str | None = None, **kwargs):
        self.config = _config(config, task, kwargs)
        self.core = RingCore(1, self.config)
        self.render_mode = render_mode
        self.possible_agents = [f"av_{i}" for i in range(self.core.slots)]
        self.agents: list[str] = []
        d = self.core.slot_dim
        self._obs_space = spaces.Box(self.core.obs_low[:d], self.core.obs_high[:d], dtype=np.float32)
        self._act_space = spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
        self._seeded = False

    def observation_space(self, agent):
        return self._obs_space

    def action_space(self, agent):
        return self._act_space

    def _obs(self):
        o = self.core.obs[0].reshape(self.core.slots, self.core.slot_dim)
        return {a: o[i].astype(np.float32) for i, a in enumerate(self.agents)}

    def reset(self, seed=None, options=None):
        if seed is not None or not self._seeded:
            self.core.seed(0 if seed is None else seed)
            self._seeded = True
        options = dict(options or {})
        positions = options.pop("av_positions", None)
        # PettingZoo's API test passes arbitrary options: only the known keys are used here
        self.core.reset([0], {k: v for k, v in options.items() if k in ("ring_length_m", "num_avs")})
        if positions is not None:
            self._place(positions)
        self.agents = list(self.possible_agents)
        return self._obs(), {a: {} for a in self.agents}

    def _place(self, positions):
        self.core.place_avs(0, positions)

    def step(self, actions):
        c = self.core
        if not isinstance(actions, dict):
            raise GsomError(
                f"actions must be a dict {{agent: action}} for the agents {self.agents}, got {type(actions).__name__}"
            )
        if not self.agents:
            raise GsomError("the episode has ended (no live agents): call reset() before step()")
        missing = [a for a in self.agents if a not in actions]
        extra = [a for a in actions if a not in self.agents]
        if missing or extra:
            raise GsomError(
                f"actions must have exactly one entry per live agent {self.agents}; missing {missing}, unknown {extra}"
            )
        act = np.zeros((1, c.slots))
        for i, a in enumerate(self.possible_agents):
            v = np.asarray(actions[a])
            if v.size != 1:
                raise GsomError(f"action of {a} has shape {v.shape}; expected one value in [-1, 1] (shape (1,))")
            act[0, i] = v.reshape(()).item() if v.dtype.kind in "fiub" else np.nan
        c.step(act)
        r = agent_rewards(c)[0]
        term, trunc = bool(c.terminated[0]), bool(c.truncated[0])
        obs = self._obs()
        rewards = {a: float(r[i]) for i, a in enumerate(self.agents)}
        info = c.info(0)
        infos = {a: {"rewards": dict(info["rewards"]), "collision": info["collision"]} for a in self.agents}
        terminations = {a: term for a in self.agents}
        truncations = {a: trunc for a in self.agents}
        if term or trunc:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def render(self):
        from .render import render_frame

        return render_frame(self.core, 0)

    def close(self):
        pass


class _RingEntryView(CoreEnvView):
    """Entry ``index`` (ring index // A, AV index % A) of the shared-policy VecEnv: per-env methods act on its ring."""

    def core_envs(self) -> list[int]:
        return [self.index // self._vec.A]


class SharedPolicyVecEnv(CoreVecEnvMixin, VecEnv):
    """SB3 VecEnv with one entry per AV slot of every ring: ``num_rings x slots`` entries, each with
    the AV's slot observation and its own reward (``agent_rewards``). A ring that ends resets in
    the same step; all its AVs' entries are done, with ``terminal_observation`` and
    ``TimeLimit.truncated`` in their infos. One policy drives all AVs of all rings. With an AV
    share drawn per episode (``av_share``, the ``hetero`` task) a ring has up to ``slots`` AVs: an
    empty slot's entry observes zeros with its "present" value 0, gets reward 0 and its action is
    ignored, so the shared policy trains on the task's own AV counts."""

    def __init__(
        self, num_rings: int = 1, config: dict | None = None, task: str | None = None, seed: int | None = 0, **kwargs
    ):
        self.config = _config(config, task, kwargs, variable_avs=True)
        self.core = RingCore(num_rings, self.config)
        self.A = self.core.slots
        d = self.core.slot_dim
        obs_space = spaces.Box(self.core.obs_low[:d], self.core.obs_high[:d], dtype=np.float32)
        self.render_mode = None
        super().__init__(int(num_rings) * self.A, obs_space, spaces.Box(-1.0, 1.0, (1,), dtype=np.float32))
        self._base_seed, self._seeded, self._actions = seed, False, None

    def _flat_obs(self):
        return self.core.obs.reshape(-1, self.core.slot_dim).copy()

    def _env_obs(self, index: int):
        return self._flat_obs()[index]

    def _view(self, i: int) -> CoreEnvView:
        return _RingEntryView(self, i)

    def reset(self):
        seed = self._seeds[0] if any(s is not None for s in self._seeds) else None
        if seed is not None or not self._seeded:
            self.core.seed(seed if seed is not None else self._base_seed)
            self._seeded = True
        self._reset_seeds()
        self.core.reset()
        return self._flat_obs()

    def step_async(self, actions):
        a = np.asarray(actions)
        if a.shape not in ((self.num_envs, 1), (self.num_envs,)):
            raise GsomError(f"actions have shape {a.shape}; expected ({self.num_envs}, 1): one per AV of every ring")
        self._actions = a.reshape(self.core.E, self.A)

    def step_wait(self):
        c = self.core
        c.step(self._actions)
        obs = self._flat_obs()
        rewards = agent_rewards(c).reshape(-1).astype(np.float32)
        term, trunc = c.terminated.copy(), c.truncated.copy()
        ring_done = term | trunc
        dones = np.repeat(ring_done, self.A)
        infos = empty_infos(self.num_envs)
        done_rings = np.flatnonzero(ring_done)
        if done_rings.size:
            for r in done_rings:
                for a in range(self.A):
                    i = r * self.A + a
                    infos[i] = {
                        "terminal_observation": obs[i].copy(),
                        "TimeLimit.truncated": bool(trunc[r] and not term[r]),
                    }
            c.reset(done_rings)
            obs = self._flat_obs()
        return obs, rewards, dones, infos
