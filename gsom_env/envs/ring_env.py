"""``gsom_env/RingMixed-v0``: one ring road of OVM human drivers and learned AVs, observed and
rewarded through the reconstruction core.

## Description
N vehicles on a single-lane ring; the AVs (evenly spaced) are driven by the actions, the others
are optimal-velocity-model drivers (DESIGN 2.1). The traffic is reconstructed online into Edie
cells (``cell_dx_m`` x ``cell_dt_s``), with the cell attribute omega (DESIGN 2.5, or the
data-driven mapping of DESIGN 2.7), and the observation, reward and info are built from it.
Physics, reconstruction and observation are the batched kernels of :class:`RingCore` (E = 1
here; the vector envs use the same core).

## Action Space
``Box(-1, 1, (slots,), float32)``: one value per AV slot, scaled to an acceleration of
``a * max_accel_mps2`` (a > 0) or ``a * max_decel_mps2`` (a < 0) (``action_mode="accel"``,
default; with ``action_mode="speed"`` the value is a target speed (a + 1) / 2 x max_speed_mps
tracked as (v_target - v) / speed_tracking_s, bounded the same way; with ``"speed_offset"`` the
target is the AV's own mean speed over ``obs_mean_speed_s`` plus a x ``speed_offset_mps``, in
[0, max_speed_mps], the structure of PI with saturation, which carries over to any ring); with ``av_failsafe =
"safe_velocity"`` (default) capped so the AV can always stop behind its leader's stopping point
(v_next <= sqrt(2 b (gap - s_min) + v_lead^2), b = max_decel_mps2, s_min =
``failsafe_min_gap_m``), as SUMO's safe speed did for Flow's RL vehicles; then bounded by
``accel_bounds_mps2``. Non-finite actions raise ``ValueError`` (``nan_action="raise"``) or are
replaced by 0 and counted in ``info["nan_actions"]`` (``nan_action="zero"``).

## Observation Space
``Box`` of ``slots x slot_size`` float32 values with finite bounds; ``obs`` = ``local`` |
``macro`` | ``local+macro`` (default) | ``global`` (see :mod:`gsom_env.envs.observe`).

## Rewards
A dict of named terms (speed, wave, heterogeneity, accel, collision) weighted by
``reward_weights``; the reward is their sum and ``info["rewards"]`` holds the weighted terms
(see :mod:`gsom_env.envs.core`).

## Starting State
Ring length drawn uniformly from ``ring_length_m`` (or fixed); uniform equilibrium spacing of
the drivers plus Gaussian offsets (``initial_perturbation_m``); then ``warmup_s`` of driving in
which the AVs drive as humans (not visible to the agent). The last ``cell_dt_s`` of the warm-up
is streamed, so the first observation already sees a completed cell row.

``reset(seed=..., options=...)``: ``options`` may fix ``ring_length_m`` (a number, e.g. 300 for
an out-of-range generalisation test) and ``num_avs`` for that episode.

## Episode End
Terminated when vehicles collide (``info["collision"] = True``); truncated after
``control_steps`` steps.

## Info
``omega``, ``density_vpm``, ``flow_vps``, ``speed_mps`` (latest completed cell row, SI units,
``n_cells`` values then zeros up to the longest ring's cell count; ``cell_valid`` marks the
cells vehicles visited), ``fd_scatter`` (rho, q, v, omega of the episode's completed cells: its
first ``fd_scatter_count`` rows; a fixed (capacity, 4) array padded with zeros so that vector
wrappers can batch it), ``recon_error`` (E_FD % of V(rho, omega)) and ``recon_error_1d`` (of
V(rho)) over the ``recon_cells`` cells scored so far (0 until one is), ``rewards``,
``collision``, ``min_gap_m``, ``mean_speed_mps``, ``speed_std_mps``, ``ring_length_m``,
``num_avs``, ``nan_actions``. No value is NaN, so Gymnasium's determinism check holds.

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

from .config import make_config
from .core import RingCore

__all__ = ["RingMixedEnv"]


class RingMixedEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, config: dict | None = None, task: str | None = None, render_mode: str | None = None,
                 **kwargs):
        self.config = make_config(config, task, **kwargs)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not supported; use 'rgb_array' or None")
        self.render_mode = render_mode or self.config["render_mode"]
        self.core = RingCore(1, self.config)
        self.observation_space = spaces.Box(self.core.obs_low, self.core.obs_high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (self.core.slots,), dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None or not getattr(self, "_seeded", False):
            self.core.seed(int(self.np_random.integers(2**31 - 1)), [0])
            self._seeded = True
        self.core.reset([0], options)
        return self.core.obs[0].copy(), self.core.info(0)

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action has shape {action.shape}, expected {self.action_space.shape} (one value in "
                             "[-1, 1] per AV slot)")
        self.core.step(action[None, :])
        c = self.core
        info = c.info(0)
        if c.terminated[0] or c.truncated[0]:
            info["episode_metrics"] = c.episode_summary(0)
        return c.obs[0].copy(), float(c.reward[0]), bool(c.terminated[0]), bool(c.truncated[0]), info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from .render import render_frame

        return render_frame(self.core, 0)
