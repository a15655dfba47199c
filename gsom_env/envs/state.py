"""Explicit state of the batched ring core: the arrays the compiled step reads and writes.

The core (:class:`gsom_env.envs.core.RingCore`) owns one instance of each, allocated once and
written in place; kernels receive them as named tuples (numba passes those without copying):

- ``ring`` (:class:`gsom_env.micro.ring.RingArrays`): positions, speeds, accelerations, gaps;
- ``drivers`` (:class:`gsom_env.micro.ring.DriverArrays`): per-vehicle OVM parameters, noise;
- ``recon`` (:class:`gsom_env.recon.streaming.ReconArrays`): cells, omega, history, E_FD sums;
- :class:`AVArrays`: which vehicles the actions drive, their commands and speed memory;
- :class:`EpisodeArrays`: per-env episode statistics (the protocol's metrics come from here);
- :class:`StepOutputs`: observation, reward, its named terms, terminated / truncated;
- :class:`StepSpec`: the config's scalars in kernel form (no arrays but the reward weights).

:class:`KernelState` bundles them (the same array objects, nothing copied) into one numba
structref, built once per core: handing the kernel one object costs about a microsecond, where
the named tuples themselves would cost about 0.2 us per array at every call (the single env is
dispatch-bound).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import types
from numba.experimental import structref

from .config import REWARD_TERMS, EnvConfig

__all__ = [
    "AVArrays",
    "EpisodeArrays",
    "StepOutputs",
    "StepSpec",
    "EP_FIELDS",
    "new_av_arrays",
    "new_episode_arrays",
    "new_outputs",
    "make_spec",
    "ACTION_MODES",
    "KernelState",
    "KERNEL_FIELDS",
]

ACTION_MODES = {"accel": 0, "speed": 1, "speed_offset": 2, "pi_residual": 3}


class AVArrays(NamedTuple):
    av_idx: np.ndarray  # (E, slots) int64 vehicle index of each AV slot, -1 where empty
    n_avs: np.ndarray  # (E,) int64
    controlled: np.ndarray  # (E, N) bool: driven by the actions (after the warm-up)
    ext_accel: np.ndarray  # (E, N) the AVs' applied accelerations (m/s^2)
    actions: np.ndarray  # (E, slots) the step's actions, float64, in [-1, 1]
    commanded: np.ndarray  # (E, slots) acceleration asked for before the failsafe (m/s^2)
    mem: np.ndarray  # (E, slots, W) the AVs' own speed history (obs_mean_speed_s)
    mem_sum: np.ndarray  # (E, slots)
    mem_mean: np.ndarray  # (E, slots)
    mem_head: np.ndarray  # (E,) int64
    braking: np.ndarray  # (E, slots) bool: decelerating harder than 1 m/s^2 in the last step
    pi_cmd: np.ndarray  # (E, slots) PI with saturation's speed command (action_mode "pi_residual", m/s)
    mem_count: np.ndarray  # (E,) int64: speeds in the mean-speed window so far (grows to mem_steps)


class EpisodeArrays(NamedTuple):
    stats: np.ndarray  # (E, len(EP_FIELDS)) running sums, see EP_FIELDS
    control_step: np.ndarray  # (E,) int64 steps since the warm-up
    clock: np.ndarray  # (E,) int64 steps since the episode began (noise counter)
    episode: np.ndarray  # (E,) int64 episodes this env has started (noise counter)
    v_eq: np.ndarray  # (E,) uniform-flow speed of the ring (m/s)
    warmup_collided: np.ndarray  # (E,) bool


class StepOutputs(NamedTuple):
    obs: np.ndarray  # (E, obs_dim) float32
    reward: np.ndarray  # (E,)
    terms: np.ndarray  # (E, len(REWARD_TERMS)) weighted terms
    terminated: np.ndarray  # (E,) bool
    truncated: np.ndarray  # (E,) bool


# Running episode sums (per env), in this column order.
EP_FIELDS = (
    "steps",
    "speed_sum",
    "speed_std_sum",
    "min_gap",
    "av_abs_accel_sum",
    "av_abs_jerk_sum",
    "nan_actions",
    "fuel_ml",
    "av_braking_events",
    "failsafe_sum",
    "wave_sum",
)


class StepSpec(NamedTuple):
    dt: float
    amin: float
    amax: float
    max_accel: float
    max_decel: float
    human_decel: float
    min_gap: float
    v_scale: float
    tau_track: float
    offset_mps: float
    action_mode: int
    failsafe: bool
    external: bool
    steps_per_row: int
    obs_mode: int
    macro_cells: int
    gap_scale: float
    rho_jam: float
    om_scale: float
    present_flag: bool
    use_mean_speed: bool
    mem_steps: int
    control_steps: int
    analytic_err: bool
    human_min_gap: float
    norm_by_equilibrium: bool
    weights: np.ndarray  # (len(REWARD_TERMS),)


def new_av_arrays(E: int, N: int, slots: int, mem_steps: int) -> AVArrays:
    z = np.zeros
    w = max(mem_steps, 1)
    return AVArrays(
        np.full((E, slots), -1, dtype=np.int64),
        z(E, dtype=np.int64),
        z((E, N), dtype=np.bool_, order="F"),
        z((E, N), order="F"),
        z((E, slots)),
        z((E, slots)),
        z((E, slots, w)),
        z((E, slots)),
        z((E, slots)),
        z(E, dtype=np.int64),
        z((E, slots), dtype=np.bool_),
        z((E, slots)),
        z(E, dtype=np.int64),
    )


def new_episode_arrays(E: int) -> EpisodeArrays:
    return EpisodeArrays(
        np.zeros((E, len(EP_FIELDS))),
        np.zeros(E, dtype=np.int64),
        np.zeros(E, dtype=np.int64),
        np.zeros(E, dtype=np.int64),
        np.zeros(E),
        np.zeros(E, dtype=np.bool_),
    )


def new_outputs(E: int, obs_dim: int) -> StepOutputs:
    return StepOutputs(
        np.zeros((E, obs_dim), dtype=np.float32),
        np.zeros(E),
        np.zeros((E, len(REWARD_TERMS))),
        np.zeros(E, dtype=np.bool_),
        np.zeros(E, dtype=np.bool_),
    )


def make_spec(cfg: EnvConfig, obs_mode: int, analytic_err: bool, data_driven: bool) -> StepSpec:
    v = cfg.speed_scale
    return StepSpec(
        dt=float(cfg.dt_s),
        amin=float(cfg.accel_bounds_mps2[0]),
        amax=float(cfg.accel_bounds_mps2[1]),
        max_accel=float(cfg.max_accel_mps2),
        max_decel=float(cfg.max_decel_mps2),
        human_decel=cfg.human_decel_mps2,
        min_gap=float(cfg.failsafe_min_gap_m),
        v_scale=float(v),
        tau_track=float(cfg.speed_tracking_s),
        offset_mps=float(cfg.speed_offset_mps),
        action_mode=ACTION_MODES[cfg.action_mode],
        failsafe=cfg.av_failsafe == "safe_velocity",
        external=cfg.av_policy == "external",
        steps_per_row=cfg.steps_per_row,
        obs_mode=obs_mode,
        macro_cells=int(cfg.macro_cells),
        gap_scale=cfg.gap_scale,
        rho_jam=1.0 / float(cfg.vehicle_length_m),
        om_scale=2.0 if data_driven else 2.0 * v,
        present_flag=cfg.variable_avs,
        use_mean_speed=cfg.mem_steps > 0,
        mem_steps=cfg.mem_steps,
        control_steps=int(cfg.control_steps),
        analytic_err=analytic_err,
        human_min_gap=-1.0 if cfg.human_failsafe_min_gap_m is None else float(cfg.human_failsafe_min_gap_m),
        norm_by_equilibrium=cfg.reward_speed_norm == "equilibrium",
        weights=np.array(cfg.weights, dtype=np.float64),
    )


KERNEL_FIELDS = (
    "ring",
    "drivers",
    "av",
    "recon",
    "episode",
    "out",
    "pending",
    "pos_prev",
    "accel_prev",
    "spec",
    "rspec",
    "live",
    "zeros",
)


@structref.register
class KernelStateType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class KernelState(structref.StructRefProxy):
    """One handle on everything the kernel reads and writes (fields :data:`KERNEL_FIELDS`)."""

    def __new__(cls, ring, drivers, av, recon, episode, out, pending, pos_prev, accel_prev, spec, rspec, live, zeros):
        return structref.StructRefProxy.__new__(
            cls, ring, drivers, av, recon, episode, out, pending, pos_prev, accel_prev, spec, rspec, live, zeros
        )


structref.define_proxy(KernelState, KernelStateType, list(KERNEL_FIELDS))
assert len(REWARD_TERMS) == 11
