"""Explicit state of the batched ring core: the arrays the compiled step reads and writes.

The core (:class:`gsom_env.envs.core.RingCore`) owns one instance of each, allocated once and
written in place; kernels receive them as named tuples (numba passes those without copying):

- ``ring`` (:class:`gsom_env.micro.ring.RingArrays`): positions, speeds, accelerations, gaps;
- ``drivers`` (:class:`gsom_env.micro.ring.DriverArrays`): per-vehicle law parameters, noise;
- ``recon`` (:class:`gsom_env.recon.streaming.ReconArrays`): cells, omega, history, E_FD sums;
- :class:`AVArrays`: which vehicles the actions drive, their commands and speed memory;
- :class:`EpisodeArrays`: per-env episode statistics (the protocol's metrics come from here);
- :class:`StepOutputs`: observation, reward, its named terms, the per-AV rewards, terminated / truncated;
- :class:`StepSpec`: the config's scalars in kernel form (no arrays but the reward weights).

Columns have names: :data:`EP` indexes ``EpisodeArrays.stats`` by :data:`EP_FIELDS` (numba
freezes the global named tuple, so ``stats[e, EP.fuel_ml]`` costs what ``stats[e, 7]`` does).

:class:`KernelState` bundles them (the same array objects, nothing copied) into one numba
structref, built once per core by a cached compiled constructor: handing the kernel one object
costs about a microsecond, where the named tuples themselves would cost about 0.2 us per array at
every call (the single env is dispatch-bound), and the cached constructor costs nothing at start-up
(numba's own structref constructor compiled for 4-12 s in every new process).
"""

from __future__ import annotations

import collections
from typing import NamedTuple

import numpy as np
from numba import njit, types
from numba.experimental import structref

__all__ = [
    "AVArrays",
    "EpisodeArrays",
    "StepOutputs",
    "StepSpec",
    "EP_FIELDS",
    "EP",
    "TIME_GAP_BINS",
    "TIME_GAP_BIN_S",
    "TIME_GAP_PENDING",
    "time_gap_counts",
    "new_av_arrays",
    "new_episode_arrays",
    "new_outputs",
    "ACTION_MODES",
    "KernelState",
    "KERNEL_FIELDS",
    "new_kernel_state",
]

ACTION_MODES = {"accel": 0, "speed": 1, "speed_offset": 2, "pi_residual": 3}


def _index(name: str, names: tuple[str, ...]):
    return collections.namedtuple(name, names)(*range(len(names)))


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
    accel_prev: np.ndarray  # (E, slots) the AVs' accelerations one step earlier (jerk)


# Running episode sums (per env), by name (EP.<field> is the column).
EP_FIELDS = (
    "steps",  # control steps counted
    "speed_sum",  # sum of the step's Edie mean speed (m/s)
    "speed_std_sum",  # sum of the std of vehicle speeds (m/s)
    "min_gap",  # smallest gap of any vehicle (m)
    "av_abs_accel_sum",  # sum over steps of the AVs' mean |a| (m/s^2)
    "av_abs_jerk_sum",  # and of their mean |jerk| (m/s^3)
    "nan_actions",  # non-finite actions replaced (nan_action="zero")
    "fuel_ml",  # fuel of all vehicles (mL)
    "av_braking_events",  # AV decelerations crossing 1 m/s^2
    "failsafe_sum",  # sum of the AVs' mean |commanded - applied| / max_decel
    "wave_sum",  # sum of the latest row's spatial speed std (m/s)
    "av_steps",  # AV control steps (one per AV and step)
    "failsafe_interventions",  # AV steps where a safety layer changed the acceleration by > 0.1 m/s^2
    "time_gap_min",  # smallest AV time gap gap / v at v > 1 m/s (s)
    "time_gap_n",  # AV steps at v > 1 m/s
    "time_gap_below",  # of which with a time gap below 0.8 s
    "ttc_min",  # smallest AV time-to-collision gap / (v - v_leader) while closing (s)
)
EP = _index("EpIndex", EP_FIELDS)
TIME_GAP_BINS = 400  # histogram of the AV time gaps (5th percentile): bins of ...
TIME_GAP_BIN_S = 0.025  # ... 0.025 s over [0, 10) s, the last bin open-ended
# the kernel counts the time-gap bins in batches of this many per env (time_gap_pending): the
# one random write per AV step into an env's 3.2 KB histogram (3.3 MB over 1024 envs, evicted by
# the rest of a step) was the tail's hottest instruction, 23 % of its perf samples; a batch's bins
# lie close together (a time gap changes slowly)
TIME_GAP_PENDING = 32


class EpisodeArrays(NamedTuple):
    stats: np.ndarray  # (E, len(EP_FIELDS)) running sums, see EP_FIELDS
    time_gap_hist: np.ndarray  # (E, TIME_GAP_BINS) counts of AV time gaps (the pending bins not yet in them)
    time_gap_pending: np.ndarray  # (E, TIME_GAP_PENDING) int16: the latest bins, not yet counted
    time_gap_pending_n: np.ndarray  # (E,) int64 how many of them
    control_step: np.ndarray  # (E,) int64 steps since the warm-up
    clock: np.ndarray  # (E,) int64 steps since the episode began (noise counter)
    episode: np.ndarray  # (E,) int64 episodes this env has started (noise counter)
    v_eq: np.ndarray  # (E,) uniform-flow speed of the ring (m/s)
    warmup_collided: np.ndarray  # (E,) bool
    scratch: np.ndarray  # (4, E) per-env sums of the statistics pass (speed, speed^2, deviation^2 from v*, fuel)


class StepOutputs(NamedTuple):
    obs: np.ndarray  # (E, obs_dim) float32
    reward: np.ndarray  # (E,)
    terms: np.ndarray  # (E, len(REWARD_TERMS)) weighted terms
    agent_reward: np.ndarray  # (E, slots) per-AV rewards: system terms + the AV's own accel/failsafe/action/time_gap
    terminated: np.ndarray  # (E,) bool
    truncated: np.ndarray  # (E,) bool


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
        z((E, slots)),
    )


def time_gap_counts(ep: EpisodeArrays, e: int) -> np.ndarray:
    """Env ``e``'s histogram of AV time gaps (TIME_GAP_BINS bins of TIME_GAP_BIN_S): the counted
    bins plus the pending ones."""
    hist = ep.time_gap_hist[e].copy()
    n = int(ep.time_gap_pending_n[e])
    np.add.at(hist, ep.time_gap_pending[e, :n].astype(np.intp), 1.0)
    return hist


def new_episode_arrays(E: int) -> EpisodeArrays:
    return EpisodeArrays(
        np.zeros((E, len(EP_FIELDS))),
        np.zeros((E, TIME_GAP_BINS)),
        np.zeros((E, TIME_GAP_PENDING), dtype=np.int16),
        np.zeros(E, dtype=np.int64),
        np.zeros(E, dtype=np.int64),
        np.zeros(E, dtype=np.int64),
        np.zeros(E, dtype=np.int64),
        np.zeros(E),
        np.zeros(E, dtype=np.bool_),
        np.zeros((4, E)),
    )


def new_outputs(E: int, obs_dim: int, slots: int, n_terms: int) -> StepOutputs:
    return StepOutputs(
        np.zeros((E, obs_dim), dtype=np.float32),
        np.zeros(E),
        np.zeros((E, n_terms)),
        np.zeros((E, slots)),
        np.zeros(E, dtype=np.bool_),
        np.zeros(E, dtype=np.bool_),
    )


KERNEL_FIELDS = ("ring", "drivers", "av", "recon", "episode", "out", "pending", "spec", "rspec", "live", "ring_params")


@structref.register
class KernelStateType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class KernelState(structref.StructRefProxy):
    """One handle on everything the kernel reads and writes (fields :data:`KERNEL_FIELDS`);
    build it with :func:`new_kernel_state`."""


structref.define_proxy(KernelState, KernelStateType, list(KERNEL_FIELDS))


@njit(cache=True)
def _make_state(ring, drivers, av, recon, episode, out, pending, spec, rspec, live, ring_params):  # pragma: no cover
    return KernelState(ring, drivers, av, recon, episode, out, pending, spec, rspec, live, ring_params)


def new_kernel_state(ring, drivers, av, recon, episode, out, pending, spec, rspec, live, ring_params) -> KernelState:
    """The :class:`KernelState` of these tuples (compiled once per field types and cached on disk)."""
    return _make_state(ring, drivers, av, recon, episode, out, pending, spec, rspec, live, ring_params)
