"""Native batched ``gymnasium.vector.VectorEnv`` of the ring env (one :class:`RingCore` for all
sub-envs). Autoreset: same step (``metadata["autoreset_mode"] = AutoresetMode.SAME_STEP``): an
env that ends is reset inside ``step``; the returned observation is the new episode's first, and
``infos["final_obs"]`` / ``infos["final_info"]`` (with masks ``_final_obs`` / ``_final_info``)
hold the last observation and summary of the ended episode. Per-step infos are arrays over the
envs (Gymnasium's dict-of-arrays convention): ``mean_speed_mps``, ``speed_std_mps``,
``min_gap_m``, ``collision``, ``recon_error``, ``recon_error_1d``, ``recon_error_valid`` and
``rewards`` (one array per term); the cell rows and FD scatter per env are available from
``self.core``. Seeding: ``reset(seed=s)`` gives env i the stream of :mod:`gsom_env.envs.seeding`
(env 0 equals a single env reset with seed s); a list of seeds gives env i seed s_i (as a single
env reset with s_i).
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .config import make_env_config
from .core import RingCore

__all__ = ["RingMixedVectorEnv"]


class RingMixedVectorEnv(VectorEnv):
    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": ["rgb_array"]}

    def __init__(
        self,
        num_envs: int = 1,
        config: dict | None = None,
        task: str | None = None,
        render_mode: str | None = None,
        **kwargs,
    ):
        self.config = make_env_config(config, task, **kwargs)
        self.core = RingCore(num_envs, self.config)
        self.num_envs = self.core.E
        self.render_mode = render_mode
        self.single_observation_space = spaces.Box(self.core.obs_low, self.core.obs_high, dtype=np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (self.core.slots,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if isinstance(seed, (list, tuple, np.ndarray)):
            self.core.seed_each(seed)
        elif seed is not None:
            self.core.seed(seed)
        elif self.core._rngs[0] is None:
            self.core.seed(int(self.np_random.integers(2**31 - 1)))
        self.core.reset(None, options)
        return self.core.obs.copy(), {}

    def step(self, actions):
        c = self.core
        c.step(actions)
        infos = c.step_infos()
        obs = c.obs.copy()
        reward, term, trunc = c.reward.copy(), c.terminated.copy(), c.truncated.copy()
        done = np.flatnonzero(term | trunc)
        if done.size:
            final_obs = np.full(self.num_envs, None, dtype=object)
            final_info = np.full(self.num_envs, None, dtype=object)
            for e in done:
                final_obs[e] = obs[e].copy()
                final_info[e] = c.episode_summary(e)
            mask = np.zeros(self.num_envs, dtype=bool)
            mask[done] = True
            infos.update({"final_obs": final_obs, "_final_obs": mask, "final_info": final_info, "_final_info": mask})
            c.reset(done)
            obs[done] = c.obs[done]
        return obs, reward, term, trunc, infos

    def render(self):
        from .render import render_frame

        return render_frame(self.core, 0)
