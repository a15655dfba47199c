"""``gsom_env/RingMixed-v0``: one ring road of OVM human drivers and learned AVs, observed and
rewarded through the reconstruction core.

## Description
N vehicles on a single-lane ring; the AVs (evenly spaced) are driven by the actions, the others
are optimal-velocity-model drivers (DESIGN 2.1). The traffic is reconstructed online into Edie
cells (``cell_dx_m`` x ``cell_dt_s``), with the cell attribute omega (DESIGN 2.5, or the
data-driven mapping of DESIGN 2.7), and the observation, reward and info are built from it.
Physics, reconstruction and observation are the batched kernels of
:class:`~gsom_env.envs.core.RingCore` (E = 1 here; the vector envs use the same core).

## Action Space
``Box(-1, 1, (slots,), float32)``: one value per AV slot (see :mod:`gsom_env.envs.actions`):
an acceleration (``action_mode="accel"``, default), a target speed (``"speed"``) or an offset
to the AV's own mean speed over ``obs_mean_speed_s`` (``"speed_offset"``), behind the
safe-velocity failsafe (``av_failsafe="safe_velocity"``, default: whatever the action, the AV
can stop behind its leader's stopping point, and its speed stays below the speed scale).
Non-finite actions raise (``nan_action="raise"``) or are replaced by 0 and counted in
``info["nan_actions"]`` (``nan_action="zero"``). The action must have shape ``(slots,)``.

## Observation Space
``Box`` of ``slots x slot_size`` float32 values with finite bounds; ``obs`` = ``local`` |
``macro`` | ``local+macro`` (default) | ``global`` (see :mod:`gsom_env.envs.observe`).

## Rewards
A dict of named terms (speed, wave, heterogeneity, accel, collision, uniformity, failsafe,
recon, fd_spread) weighted by ``reward_weights``; the reward is their sum and
``info["rewards"]`` holds the weighted terms (see :mod:`gsom_env.envs.reward`).

## Starting State
Ring length drawn uniformly from ``ring_length_m`` (or fixed); uniform equilibrium spacing of
the drivers plus Gaussian offsets (``initial_perturbation_m``); then ``warmup_s`` of driving in
which the AVs drive as humans (not visible to the agent). The last ``cell_dt_s`` of the warm-up
is streamed, so the first observation already sees a completed cell row. A start that cannot
work (a ring too short for its drivers, a collision in the warm-up) raises with the fix.

``reset(seed=..., options=...)``: ``options`` may fix ``ring_length_m`` (a number, e.g. 300 for
an out-of-range generalisation test) and ``num_avs`` for that episode. Seeding: reset with
seed s runs env 0 of a vector env seeded with s (:mod:`gsom_env.envs.seeding`).

## Episode End
Terminated when vehicles collide (``info["collision"] = True``); truncated after
``control_steps`` steps. Stepping after the end (or before the first reset) raises
:class:`~gsom_env.envs.core.ResetNeeded`.

## Info
``omega``, ``density_vpm``, ``flow_vps``, ``speed_mps`` (latest completed cell row, SI units,
``n_cells`` values then zeros up to the longest ring's cell count; ``cell_valid`` marks the
cells vehicles visited), ``fd_scatter`` (rho, q, v, omega of the episode's completed cells: its
first ``fd_scatter_count`` rows of a fixed (capacity, 4) array padded with zeros so that vector
wrappers can batch it), ``recon_error`` (E_FD % of V(rho, omega)) and ``recon_error_1d`` (of
V(rho)) over the ``recon_cells`` cells scored so far (the sentinel 0.0 with
``recon_error_valid = False`` until one is), ``rewards``, ``collision``, ``min_gap_m``,
``mean_speed_mps``, ``speed_std_mps``, ``ring_length_m``, ``num_avs``, ``nan_actions``; at the
episode's end ``episode_metrics`` (the protocol's metrics). No value is NaN.

## Arguments
``gymnasium.make("gsom_env/RingMixed-v0", config={...}, task="sugiyama22" | "paper600" |
"hetero", render_mode="rgb_array")``; every config key with its default is in
:func:`gsom_env.envs.config.default_config`; unknown keys are rejected.

## Version History
- v0: initial release.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .config import make_env_config
from .core import RingCore

__all__ = ["RingMixedEnv"]


class RingMixedEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, config: dict | None = None, task: str | None = None, render_mode: str | None = None, **kwargs):
        self.config = make_env_config(config, task, **kwargs)  # the typed EnvConfig, handed to the core as is
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not supported; use 'rgb_array' or None")
        self.render_mode = render_mode or self.config.render_mode
        self.core = RingCore(1, self.config)
        self.observation_space = spaces.Box(self.core.obs_low, self.core.obs_high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (self.core.slots,), dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.core.seed(seed)
        elif self.core._rngs[0] is None:
            self.core.seed(int(self.np_random.integers(2**31 - 1)))
        self.core.reset(None, options)
        return self.core.obs[0].copy(), self.core.info(0)

    def step(self, action):
        a = np.asarray(action)
        slots = self.core.slots
        if a.shape != (slots,) and not (slots == 1 and a.shape in ((), (1, 1))):
            raise ValueError(f"action has shape {a.shape}, expected ({slots},) (one value in [-1, 1] per AV slot)")
        c = self.core
        c.step(a.reshape(1, slots))
        info = c.info(0)
        if c.terminated[0] or c.truncated[0]:
            info["episode_metrics"] = c.episode_summary(0)
        return c.obs[0].copy(), float(c.reward[0]), bool(c.terminated[0]), bool(c.truncated[0]), info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from .render import render_frame

        return render_frame(self.core, 0)
