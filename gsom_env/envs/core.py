"""The batched engine under every ring env: E rings stepped together by one compiled kernel.

:class:`RingCore` owns the state (:mod:`gsom_env.envs.state`), draws episodes, runs the kernel
(:mod:`gsom_env.envs.kernel`) and offers a small read API that the shells (single env,
Gymnasium vector env, SB3 VecEnv, PettingZoo env), the evaluation protocol and rendering use:
``obs``, ``reward``, ``terms``, ``terminated``, ``truncated`` (arrays over envs) and
:meth:`vehicle_state`, :meth:`av_indices`, :meth:`latest_row`, :meth:`fd_scatter`,
:meth:`speed_history`, :meth:`recon_error`, :meth:`info`, :meth:`step_infos`,
:meth:`episode_summary`, :meth:`driver_params`, :meth:`place_avs`, :meth:`agent_rewards`.

Seeding (one convention, :mod:`gsom_env.envs.seeding`): env i of a batch seeded with s draws
from ``SeedSequence(s, spawn_key=(i,))``; :meth:`seed_each` gives env i its own seed s_i and the
stream ``SeedSequence(s_i, spawn_key=(0,))``, which is what a single env seeded with s_i uses.
Each env's stream feeds its episode draws (ring length, AV count, drivers, initial offsets) and
a key for its humans' acceleration noise (:mod:`gsom_env.micro.noise`), so an episode never
depends on the other envs of its batch.

Episode start (:meth:`reset`): ring length and AV count drawn (or fixed by ``options``), AVs
evenly spaced, drivers drawn, uniform equilibrium spacing (:func:`ring_equilibrium_batch`)
plus Gaussian offsets clipped to a quarter of the smallest gap, then the warm-up through the
normal step path with the AV slots driving as their humans; its last cell row is streamed, so
the first observation already sees a completed row. A start that is infeasible (drivers that
cannot move, a collision in the warm-up) is refused with the reason and the fix.
"""

from __future__ import annotations

import functools
import math
import os
import warnings

import numpy as np

from ..errors import GsomError
from ..limits import require_memory
from ..micro.laws import KERNEL_SLOTS, equilibrium_speed_np, kernel_params, ring_equilibrium_kernel
from ..micro.ring import NOISE_COUNTER, NOISE_NONE, RingStepParams, driver_arrays, new_ring_arrays
from ..recon.fd import MIN_SPEED_FOR_ERROR_MPS, efd_pct
from ..recon.streaming import (
    EP_ROW,
    ERR,
    N_FEATURE_SUMS,
    ReconSpec,
    new_recon_arrays,
    population_fd,
    row_features,
    start_streams,
)
from .actions import check_actions
from .config import ConfigError, EnvConfig, make_env_config
from .kernel import PHASE_FINISH, PHASE_FULL, PHASE_TO_ROW, kernels
from .observe import OBS_MODES, obs_bounds
from .reward import REWARD_TERMS
from .seeding import env_streams
from .state import (
    ACTION_MODES,
    EP,
    TIME_GAP_BIN_S,
    StepSpec,
    new_av_arrays,
    new_episode_arrays,
    new_kernel_state,
    new_outputs,
    time_gap_counts,
)

__all__ = ["RingCore", "ResetNeeded", "PARALLEL_MIN_ENVS", "default_threads"]

PARALLEL_MIN_ENVS = 64  # batches at least this large may run on numba's threads


@functools.cache
def _warn_if_wait_missed() -> None:
    """Once per process: the package's OpenMP wait (gsom_env/openmp.py) came after torch's libgomp read its own."""
    from .. import openmp

    if openmp.MISSED:
        warnings.warn(
            "torch was imported before gsom_env, so numba's OpenMP workers keep libgomp's default wait (about 3 ms "
            "of spinning: beside a busy process 2 threads ran at 0.1-0.2x of one's speed; gsom_env/openmp.py): "
            "import gsom_env first, or set OMP_WAIT_POLICY=PASSIVE before Python starts",
            RuntimeWarning,
            stacklevel=3,
        )


def default_threads() -> int:
    """Kernel threads when a core does not say: ``GSOM_ENV_NUM_THREADS`` (default 1).

    One thread by default: on a shared or busy machine a parallel region waits for its slowest
    thread, so a descheduled worker makes a step orders of magnitude slower; on a quiet machine
    ``GSOM_ENV_NUM_THREADS=2`` (or ``threads=2``) runs the envs of a step in parallel."""
    from ..validate import integer

    raw = os.environ.get("GSOM_ENV_NUM_THREADS", "1")
    value: int | str
    try:
        value = int(raw)
    except ValueError:
        value = raw
    return integer(value, "environment variable GSOM_ENV_NUM_THREADS", lo=1, hi=1024)


POP_FD_SAMPLE = 4096  # drivers drawn (fixed seed) to tabulate a drawn population's FD V_pop
POP_FD_GRID = 1024  # densities of the V_pop table


def make_spec(cfg: EnvConfig, obs_mode: int, data_driven: bool) -> StepSpec:
    """The config's scalars in kernel form (:class:`~gsom_env.envs.state.StepSpec`)."""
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
        human_min_gap=-1.0 if cfg.human_failsafe_min_gap_m is None else float(cfg.human_failsafe_min_gap_m),
        norm_by_equilibrium=cfg.reward_speed_norm == "equilibrium",
        weights=np.array(cfg.weights, dtype=np.float64),
    )


class ResetNeeded(GsomError):
    """``step`` called on an env whose episode has ended (or never started): call ``reset`` first."""


class RingCore:
    """E ring-road envs in arrays. Shells call :meth:`seed`, :meth:`reset` and :meth:`step`."""

    def __init__(
        self,
        num_envs: int,
        config: dict | EnvConfig | None = None,
        *,
        collect_features: bool = False,
        threads: int | None = None,
    ):
        from ..validate import integer

        self.threads = default_threads() if threads is None else integer(threads, "threads", lo=1, hi=1024)
        self.config = cfg = config if isinstance(config, EnvConfig) else make_env_config(config)
        self.E = E = integer(num_envs, "num_envs", lo=1, hi=10_000_000)
        self.N = N = cfg.num_vehicles
        self.slots = cfg.slots
        self.dt = float(cfg.dt_s)
        self.dx = float(cfg.cell_dx_m)
        self.nx_max = nx = cfg.nx_max
        self.rows_max = cfg.rows_max
        self.steps_per_row = cfg.steps_per_row
        self.warmup_steps = cfg.warmup_steps
        self.v_max = cfg.speed_scale
        self.length = float(cfg.vehicle_length_m)
        self.law = cfg.law
        self.external = cfg.av_policy == "external"
        self.data_driven = cfg.attributes == "data-driven"
        self.collected: list | None = [] if collect_features else None
        use_feat = self.data_driven or collect_features
        self.slot_dim = cfg.slot_dim
        self.obs_dim = cfg.obs_dim
        lo, hi = obs_bounds(cfg.obs, cfg.macro_cells, nx, cfg.variable_avs, cfg.mem_steps > 0)
        self.obs_low, self.obs_high = np.tile(lo, self.slots), np.tile(hi, self.slots)
        per_env = 8.0 * (
            2 * N * nx
            + (N * nx * N_FEATURE_SUMS if use_feat else 0)
            + self.rows_max * nx * 4.2
            + 14 * nx
            + (40 + KERNEL_SLOTS) * N
            + self.slots * (max(cfg.mem_steps, 1) + 12)
            + 450
            + self.obs_dim / 2
        )
        require_memory(
            E * per_env,
            f"{E} envs of {N} vehicles and {nx} cells",
            "use fewer envs (num_envs), fewer cells (larger cell_dx_m) or a shorter episode",
        )
        self._load_models(cfg)
        self.spec = make_spec(cfg, OBS_MODES[cfg.obs], self.data_driven)
        self.rspec = ReconSpec(
            self.dx,
            float(cfg.cell_dt_s),
            self.dt,
            use_feat,
            not self.data_driven,
            self.data_driven,
            MIN_SPEED_FOR_ERROR_MPS,
            self.law.code,
            1.0 / self.length,
        )
        self._params = self.law.make_params(
            {k: np.full((E, N), float(cfg.human[k])) for k in self.law.fields}, np.full((E, N), self.length)
        )
        self.drivers = driver_arrays(self._params, cfg.human_accel_noise_mps2)
        self.ring = new_ring_arrays(E, N, cfg.max_ring_length)
        self.av = new_av_arrays(E, N, self.slots, cfg.mem_steps)
        self.recon = new_recon_arrays(E, N, nx, self.rows_max, use_feat, POP_FD_GRID)
        self.recon.w_l[:] = np.exp(-float(cfg.human_omega_L))
        self.episode = new_episode_arrays(E)
        self.out = new_outputs(E, self.obs_dim, self.slots, len(REWARD_TERMS))
        self._pending = np.zeros(E, dtype=np.bool_)
        self._live = np.zeros(E, dtype=np.bool_)
        self._rngs: list = [None] * E
        self._started = np.zeros(E, dtype=np.bool_)
        self._ended = np.zeros(E, dtype=np.bool_)
        self._all = np.arange(E, dtype=np.int64)
        self._row_info_cache: dict = {}
        self._heterogeneity_cache: dict = {}
        self._called: set = set()  # the kernels this core has called (compiled for its state's types)
        self._distribution = self._population(cfg)
        self._av_distribution = self._av_population(cfg)
        self.recon.pop_fd[:] = self._population_fd()
        self._noise_mode = NOISE_COUNTER if np.any(self.drivers.noise_std_mps2 > 0) else NOISE_NONE
        self._learned_err = np.zeros((E, 4))  # E_FD sums (sq, n) of the learned fd_path and fd1_path files
        ring_params = RingStepParams(self.spec.amin, self.spec.amax, self.dt, self.spec.human_min_gap)
        self._state = new_kernel_state(
            self.ring,
            self.drivers,
            self.av,
            self.recon,
            self.episode,
            self.out,
            self._pending,
            self.spec,
            self.rspec,
            self._live,
            ring_params,
        )

    # ------------------------------------------------------------------------------ set-up
    def _load_models(self, cfg: EnvConfig) -> None:
        from ..recon import fd as fdm

        tp = cfg.trust_pickle
        self.fd2 = fdm.load(cfg.fd_path, trust_pickle=tp) if cfg.fd_path else None
        self.fd1 = fdm.load(cfg.fd1_path, trust_pickle=tp) if cfg.fd1_path else None
        if self.fd2 is not None and self.fd2.inputs != 2:
            raise ConfigError(f"config['fd_path'] = {cfg.fd_path} is V(rho); it must be V(rho, omega)")
        if self.fd1 is not None and self.fd1.inputs != 1:
            raise ConfigError(f"config['fd1_path'] = {cfg.fd1_path} is V(rho, omega); it must be V(rho)")
        self.mapping = None
        if self.data_driven:
            from ..recon.mapping import OmegaMapping

            self.mapping = OmegaMapping.load(cfg.mapping_path, trust_pickle=tp)
            if self.mapping.report.get("kinematics") != "streaming":
                raise ConfigError(
                    f"{cfg.mapping_path} was not trained on streamed features (kinematics "
                    "'streaming'); train it with scripts/train_env_mapping.py"
                )

    @staticmethod
    def _av_population(cfg: EnvConfig):
        if cfg.av_drivers_csv is None:
            return None
        from ..micro.population import DriverDistribution
        from ..recon.drivers import read_drivers

        return DriverDistribution.from_drivers_table(read_drivers(cfg.av_drivers_csv), vehicle_type=None)

    @staticmethod
    def _population(cfg: EnvConfig):
        from ..micro.population import DriverDistribution

        if cfg.drivers_csv is not None:
            from ..recon.drivers import read_drivers

            return DriverDistribution.from_drivers_table(read_drivers(cfg.drivers_csv))
        if cfg.human_distribution is not None:
            hd = cfg.human_distribution
            if isinstance(hd, dict):
                return DriverDistribution(**{k: (float(v[0]), float(v[1])) for k, v in hd.items()})
            return DriverDistribution()
        return None

    def _population_fd(self) -> np.ndarray:
        """V_pop on the density grid (:func:`gsom_env.recon.streaming.population_fd`): the humans'
        FD, over a fixed-seed sample of the population when drivers are drawn (documented there)."""
        if self._distribution is None:
            one = self.law.make_params(
                {k: np.array([float(self.config.human[k])]) for k in self.law.fields}, [self.length]
            )
            sample = one
        else:
            draw = self._distribution.sample((POP_FD_SAMPLE,), np.random.default_rng(np.random.SeedSequence(0)))
            p = draw.params
            sample = p.with_values(length_m=np.full(POP_FD_SAMPLE, self.length))
        return population_fd(sample, 1.0 / self.length, POP_FD_GRID)

    # ------------------------------------------------------------------------------- seeding
    def seed(self, seed: int | None, env_ids=None) -> None:
        """Env i of ``env_ids`` (default all) gets the stream ``SeedSequence(seed, spawn_key=(i,))``."""
        ids = self._ids(env_ids)
        for i, e in enumerate(ids):
            self._set_stream(e, seed, i)

    def seed_each(self, seeds, env_ids=None) -> None:
        """Env ``env_ids[j]`` gets its own seed ``seeds[j]`` (stream ``SeedSequence(seeds[j], spawn_key=(0,))``):
        the episode a single env seeded with ``seeds[j]`` would run."""
        ids = self._ids(env_ids)
        seeds = list(seeds)
        if len(seeds) != ids.size:
            raise GsomError(f"seed_each got {len(seeds)} seeds for {ids.size} envs")
        for s, e in zip(seeds, ids):
            self._set_stream(e, s, 0)

    def _set_stream(self, e, seed, index) -> None:
        rng, key = env_streams(seed, index)
        self._rngs[e] = rng
        self.drivers.noise_key[e] = key
        self.episode.episode[e] = 0

    def _ids(self, env_ids) -> np.ndarray:
        if env_ids is None:
            return self._all
        ids = np.asarray(env_ids, dtype=np.int64).reshape(-1)
        if ids.size and (ids.min() < 0 or ids.max() >= self.E):
            raise GsomError(f"env ids must be in [0, {self.E}), got {ids.tolist()}")
        return ids

    # --------------------------------------------------------------------------------- reset
    def reset(self, env_ids=None, options: dict | None = None) -> None:
        """Start new episodes in ``env_ids`` (default all); see the module doc.

        ``options`` may hold ``ring_length_m`` (a number, for every reset env) and ``num_avs``
        (an int within the slot count): used for evaluation at fixed lengths."""
        from ..validate import integer, number

        ids = self._ids(env_ids)
        if ids.size == 0:
            return
        options = dict(options or {})
        unknown = set(options) - {"ring_length_m", "num_avs"}
        if unknown:
            raise GsomError(f"unknown reset option(s) {sorted(unknown)}; valid: ring_length_m, num_avs")
        cfg = self.config
        N = self.N
        fixed_L = options.get("ring_length_m")
        if fixed_L is not None:
            fixed_L = number(fixed_L, "reset option ring_length_m", lo=N * self.length, lo_open=True)
            if np.ceil(fixed_L / self.dx - 1e-9) > self.nx_max:
                raise GsomError(
                    f"reset option ring_length_m = {fixed_L} needs more than the {self.nx_max} cells sized "
                    f"for the longest ring {cfg.max_ring_length} m; set config max_ring_length_m >= "
                    f"{fixed_L}"
                )
        fixed_a = options.get("num_avs")
        if fixed_a is not None:
            fixed_a = integer(fixed_a, "reset option num_avs", lo=0 if not self.external else 1, hi=self.slots)
        for e in ids:
            if self._rngs[e] is None:
                self._set_stream(e, None, 0)
        L_lo, L_hi = cfg.ring_range
        av = self.av
        for e in ids:
            rng = self._rngs[e]
            L = fixed_L if fixed_L is not None else float(rng.uniform(L_lo, L_hi))
            self.ring.ring_length_m[e] = L
            self.recon.n_cells[e] = int(np.ceil(L / self.dx - 1e-9))
            if fixed_a is not None:
                a = fixed_a
            elif cfg.av_share is not None:
                share = rng.uniform(cfg.av_share[0], cfg.av_share[1])
                a = int(np.clip(round(share * N), 1 if self.external else 0, cfg.max_avs))
            else:
                a = cfg.max_avs
            av.n_avs[e] = a
            av.av_idx[e] = -1
            av.av_idx[e, :a] = (np.arange(a) * N) // max(a, 1)
        self._draw_drivers(ids)
        self._initial_state(ids)
        self._start_episode(ids)
        self._warmup(ids)

    MAX_DRAWS = 200  # redraws of a population that leaves the ring no room to move (then an error)

    def _draw_drivers(self, ids) -> None:
        """The episode's drivers of the envs ``ids``: the config's humans, or a population's draw
        (the AV slots' own parameters from ``av_drivers_csv`` when given). A drawn population whose
        jam gaps and lengths do not fit the ring is drawn again (from the env's own stream: the
        population conditioned on the ring leaving its drivers room to move; documented in docs/env.md)."""
        d, p = self.drivers, self._params
        names = self.law.fields
        if self._distribution is not None or self._av_distribution is not None:
            for e in ids:
                L = self.ring.ring_length_m[e]
                for _ in range(self.MAX_DRAWS):
                    if self._distribution is not None:
                        draw = self._distribution.sample((self.N,), self._rngs[e])
                        for name in names:
                            getattr(p, name)[e] = getattr(draw.params, name)
                        d.noise_std_mps2[e] = draw.accel_noise_mps2
                    else:  # the config's humans (AV slots move between episodes)
                        for name in names:
                            getattr(p, name)[e] = self.config.human[name]
                        d.noise_std_mps2[e] = self.config.human_accel_noise_mps2
                    if self._av_distribution is not None:  # the AV slots' own parameters
                        slots = self.av.av_idx[e, : self.av.n_avs[e]]
                        draw = self._av_distribution.sample((slots.size,), self._rngs[e])
                        for name in names:
                            getattr(p, name)[e, slots] = getattr(draw.params, name)
                        d.noise_std_mps2[e, slots] = 0.0
                    p.length_m[e] = self.length
                    if self.N * self.length + p.s0_m[e].sum() < L:
                        break
                else:
                    raise ConfigError(
                        f"env {e}: {self.MAX_DRAWS} draws of {self.N} drivers from the population all needed more than "
                        f"the {L:g} m ring (jam gaps plus lengths): use a longer ring_length_m or fewer vehicles"
                    )
            d.kp[:, :, ids] = kernel_params(p.take(ids))
            d.length_ext[ids, : self.N] = p.length_m[ids]
            d.length_ext[ids, self.N] = p.length_m[ids, 0]
            self._noise_mode = NOISE_COUNTER if np.any(d.noise_std_mps2 > 0) else NOISE_NONE
        mean = self.law.make_params(
            {k: getattr(p, k)[ids].mean(axis=1, keepdims=True) for k in names},
            p.length_m[ids].mean(axis=1, keepdims=True),
        )
        self.recon.ep_kp[:, :, ids] = kernel_params(mean)
        self.recon.ep_length_m[ids] = p.length_m[ids].mean(axis=1)

    def _initial_state(self, ids) -> None:
        p, r = self._params, self.ring
        n = ids.size
        v_star = np.zeros(n)
        gaps = np.zeros((n, self.N))
        c = np.ascontiguousarray
        ring_equilibrium_kernel(
            self.law.code,
            c(r.ring_length_m[ids]),
            np.ascontiguousarray(self.drivers.kp[:, :, ids]),
            c(p.length_m[ids]),
            v_star,
            gaps,
        )
        jammed = np.flatnonzero(v_star <= 0.0)
        if jammed.size:
            e = int(ids[jammed[0]])
            need = float(p.length_m[e].sum() + p.s0_m[e].sum())
            raise ConfigError(
                f"env {e}: a {r.ring_length_m[e]:g} m ring leaves its {self.N} drivers no room to move "
                f"(jam gaps and lengths sum to {need:.1f} m): the minimum feasible ring length for these "
                f"drivers is {need:.1f} m; use a longer ring_length_m or fewer vehicles"
            )
        lead_len = np.roll(p.length_m[ids], -1, axis=1)
        x = np.concatenate([np.zeros((n, 1)), np.cumsum(gaps[:, :-1] + lead_len[:, :-1], axis=1)], axis=1)
        sigma = float(self.config.initial_perturbation_m)
        if sigma > 0:
            bound = gaps.min(axis=1, keepdims=True) / 4.0
            offs = np.stack([self._rngs[e].normal(0.0, sigma, self.N) for e in ids])
            x = x + np.clip(offs, -bound, bound)
        r.position_m[ids] = x
        r.speed_mps[ids] = v_star[:, None]
        r.accel_mps2[ids] = 0.0
        self.episode.v_eq[ids] = v_star

    def _start_episode(self, ids) -> None:
        ep, av, rec = self.episode, self.av, self.recon
        ep.episode[ids] += 1  # the noise counter of the new episode
        ep.stats[ids] = 0.0
        for f in ("min_gap", "time_gap_min", "ttc_min"):
            ep.stats[ids, getattr(EP, f)] = np.inf
        ep.time_gap_hist[ids] = 0.0
        ep.time_gap_pending_n[ids] = 0
        ep.control_step[ids] = 0
        ep.clock[ids] = 0
        ep.warmup_collided[ids] = False
        self.out.terminated[ids] = False
        self.out.truncated[ids] = False
        self.out.reward[ids] = 0.0
        self.out.terms[ids] = 0.0
        self.out.agent_reward[ids] = 0.0
        av.controlled[ids] = False
        for e in ids:
            av.controlled[e, av.av_idx[e, : av.n_avs[e]]] = True  # the AVs (driven as humans in the warm-up)
        av.ext_accel[ids] = 0.0
        av.actions[ids] = 0.0
        av.commanded[ids] = 0.0
        av.braking[ids] = False
        av.accel_prev[ids] = 0.0
        for a in (rec.row_rho, rec.row_q, rec.row_v, rec.row_om, rec.row_om_pred, rec.row_ok, rec.hist_rows, rec.err,
                  rec.row_stats, rec.ep_rows, rec.step_in_row, rec.veh_t, rec.veh_x):  # fmt: skip
            a[ids] = 0
        if self.rspec.use_feat:
            rec.feat[ids] = 0.0
        self._learned_err[ids] = 0.0
        self._pending[ids] = False

    # -------------------------------------------------------------------------- the phases
    def _kernel(self, ids: np.ndarray):
        parallel = self.threads > 1 and ids.size >= PARALLEL_MIN_ENVS
        serial, par = kernels(self.law.code, self._noise_mode, self.spec.human_min_gap >= 0.0)
        if parallel:
            import numba

            _warn_if_wait_missed()
            numba.set_num_threads(min(self.threads, numba.config.NUMBA_NUM_THREADS))  # type: ignore[attr-defined]
            return par
        return serial

    def _run(self, ids, n_steps, phase, control, record, stream_from) -> None:
        if ids is not self._all:
            ids = np.unique(np.asarray(ids, dtype=np.int64))  # the kernel takes ascending, distinct ids
            if ids.size == 0:
                return
        kernel = self._kernel(ids)
        if kernel in self._called:
            kernel(ids, n_steps, phase, control, record, stream_from, self._state)
            return
        # the first call compiles (or loads the cache): numba notes that the reward terms' tuple of
        # compiled functions uses an experimental feature, a notice for numba's developers, not for
        # a user running with warnings as errors
        from numba.core.errors import NumbaExperimentalFeatureWarning

        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", category=NumbaExperimentalFeatureWarning)
            kernel(ids, n_steps, phase, control, record, stream_from, self._state)
        self._called.add(kernel)

    def _advance(self, ids, n_steps: int, *, control: bool, record: bool, stream_from: int, stop_at_rows: bool) -> None:
        """``n_steps`` steps of the envs ``ids`` (warm-up: ``control`` False), streaming from step
        ``stream_from``; with ``stop_at_rows`` an env whose row completes stops there (pending)."""
        self._run(ids, n_steps, PHASE_TO_ROW if stop_at_rows else PHASE_FULL, control, record, stream_from)

    def _finish_rows(self, ids, *, control: bool, record: bool) -> None:
        """Finish the pending rows of ``ids`` (after the Python work on them) and the rest of their step."""
        self._run(ids, 1, PHASE_FINISH, control, record, 0)

    def _observe(self, ids) -> None:
        """Write the observation of the envs ``ids`` from their current state (no step)."""
        self._run(ids, 0, PHASE_FULL, False, False, 0)

    def _warmup(self, ids) -> None:
        n = self.warmup_steps
        two = self._two_phase
        if n == 0:
            start_streams(
                np.asarray(ids, dtype=np.int64),
                self.recon,
                self.ring.position_m,
                self.ring.accel_mps2,
                self.ring.ring_length_m,
                self.rspec,
            )
            self._observe(ids)
        else:
            stream = min(self.steps_per_row, n)
            self._advance(ids, n, control=False, record=False, stream_from=n - stream, stop_at_rows=two)
            if two:
                self._finish_pending(ids, False, record=False)
        bad = ids[self.episode.warmup_collided[ids]]
        if bad.size:
            e = int(bad[0])
            L = self.ring.ring_length_m[e]
            raise GsomError(
                f"env {e}: the warm-up on a {L:g} m ring ended in a collision of its human drivers "
                f"({self.N} vehicles, {L / self.N - self.length:.2f} m of gap each): these drivers are not "
                "collision-free at this density; use a longer ring_length_m, a smaller "
                "initial_perturbation_m or human_accel_noise_mps2, or stronger drivers (beta_per_s)"
            )
        p = self.av
        if not self.external:
            p.controlled[ids] = False  # av_policy "human": the AV slots stay their humans
        v0 = np.take_along_axis(self.ring.speed_mps[ids], np.maximum(p.av_idx[ids], 0), axis=1)
        p.pi_cmd[ids] = v0  # PI's command starts at the AV's speed (action_mode "pi_residual")
        p.accel_prev[ids] = np.take_along_axis(self.ring.accel_mps2[ids], np.maximum(p.av_idx[ids], 0), axis=1)
        if self.config.mem_steps:
            self._start_mean_speed(ids, v0)
            self._observe(ids)  # the first observation shows the started window, not the last episode's
        self._started[ids] = True
        self._ended[ids] = False

    def _start_mean_speed(self, ids: np.ndarray, v0: np.ndarray) -> None:
        """Start the AVs' mean-speed windows of the envs ``ids`` with their speeds ``v0`` (E', slots): the
        mean is over the speeds seen so far, the window growing to obs_mean_speed_s (PI with saturation's U)."""
        p, w = self.av, self.config.mem_steps
        p.mem[ids] = 0.0
        p.mem[ids, :, 0] = v0
        p.mem_sum[ids] = v0
        p.mem_mean[ids] = v0
        p.mem_head[ids] = 1 % w
        p.mem_count[ids] = 1

    @property
    def _two_phase(self) -> bool:
        return self.data_driven or self.collected is not None

    # ---------------------------------------------------------------------------------- step
    def step(self, actions) -> None:
        """Advance every env one decision with ``actions`` ((E, slots) in [-1, 1]); see the kernel doc."""
        if self._ended.any() or not self._started.all():
            if not self._started.all():
                e = int(np.flatnonzero(~self._started)[0])
                raise ResetNeeded(f"env {e} was never reset: call reset() before step()")
            e = int(np.flatnonzero(self._ended)[0])
            raise ResetNeeded(f"env {e}'s episode has ended (terminated or truncated): call reset() before step()")
        a, bad = check_actions(actions, self.E, self.slots, self.config.nan_action)
        self.av.actions[:] = a
        if bad is not None:
            self.episode.stats[:, EP.nan_actions] += bad
        learned = self.fd1 is not None or self.fd2 is not None
        rows_before = self.recon.hist_rows.copy() if learned else None
        out = self.out
        out.reward.fill(0.0)
        out.terms.fill(0.0)
        out.agent_reward.fill(0.0)
        repeat = self.config.action_repeat
        if self._two_phase:
            live = self._all
            for _ in range(repeat):
                self._advance(live, 1, control=True, record=True, stream_from=0, stop_at_rows=True)
                self._finish_pending(live, True, record=True)
                live = live[~(out.terminated[live] | out.truncated[live])]
                if live.size == 0:
                    break
        else:
            self._advance(self._all, repeat, control=True, record=True, stream_from=0, stop_at_rows=False)
        if learned:
            done = np.flatnonzero(self.recon.hist_rows > rows_before)
            if done.size:
                self._learned_errors(done)
        np.logical_or(out.terminated, out.truncated, out=self._ended)

    def _finish_pending(self, ids, control, *, record) -> None:
        pend = ids[self._pending[ids]]
        if pend.size == 0:
            return
        rec = self.recon
        feats, flat = row_features(rec, pend)
        if self.collected is not None and record:
            sel = rec.row_ok[pend].ravel()
            self.collected.append(
                {
                    "density_vpm": rec.row_rho[pend].ravel()[sel],
                    "speed_mps": rec.row_v[pend].ravel()[sel],
                    "flow_vps": rec.row_q[pend].ravel()[sel],
                    "features": feats,
                    "cell": np.cumsum(sel)[flat] - 1,
                }
            )
        if self.data_driven:
            if self.mapping is None:
                raise RuntimeError("data-driven attributes without an omega mapping (config['mapping_path'])")
            om = self.mapping.predict(feats, flat, pend.size * self.nx_max).reshape(pend.size, self.nx_max)
            rec.row_om[pend] = np.where(rec.row_ok[pend], om, 0.0)
        self._finish_rows(pend, control=control, record=record)

    def _learned_errors(self, ids) -> None:
        """E_FD sums of the learned FD files over the rows just completed (:mod:`gsom_env.recon.fd.error`):
        ``fd_path`` with the observed omega (a consistency check, as the oracle), ``fd1_path`` as V(rho)."""
        from ..recon.fd import efd_sums

        rec = self.recon
        rho, v, om, ok = rec.row_rho[ids], rec.row_v[ids], rec.row_om[ids], rec.row_ok[ids]
        for j, e in enumerate(ids):
            m = ok[j]
            if self.fd2 is not None:
                lo, hi = self.fd2.omega_range
                self._learned_err[e, 0:2] += efd_sums(self.fd2(rho[j][m], np.clip(om[j][m], lo, hi)), v[j][m])
            if self.fd1 is not None:
                self._learned_err[e, 2:4] += efd_sums(self.fd1(rho[j][m]), v[j][m])

    def fd_speeds(self, ids, rho, omega):
        """(V(rho, omega), V(rho)) of the env's FDs at densities ``rho`` and observed omega: the learned
        files when given, else the episode drivers' mean FD (with omega as in the oracle error)."""
        rec = self.recon
        out1 = np.zeros(np.shape(rho))
        ids = np.atleast_1d(ids)
        vf = np.zeros(ids.size)
        for j, e in enumerate(ids):
            one = self.law.make_params(
                {k: getattr(self._params, k)[e].mean(keepdims=True) for k in self.law.fields}, [rec.ep_length_m[e]]
            )
            vf[j] = equilibrium_speed_np(1e9, one)[0]
            with np.errstate(divide="ignore"):
                g = np.where(rho[j] > 0, 1.0 / np.where(rho[j] > 0, rho[j], 1.0) - rec.ep_length_m[e], 1e9)
            out1[j] = equilibrium_speed_np(g, one.broadcast(g.shape))
        v1 = self.fd1(rho) if self.fd1 is not None else out1
        if self.fd2 is not None:
            lo, hi = self.fd2.omega_range
            v2 = self.fd2(rho, np.clip(omega, lo, hi))
        elif self.data_driven:
            v2 = omega * v1
        else:
            v2 = np.maximum(v1 + (omega - vf[:, None]), 0.0)
        return v2, v1

    # ------------------------------------------------------------------------- read API
    @property
    def obs(self) -> np.ndarray:
        return self.out.obs

    @property
    def reward(self) -> np.ndarray:
        return self.out.reward

    @property
    def terms(self) -> np.ndarray:
        return self.out.terms

    @property
    def terminated(self) -> np.ndarray:
        return self.out.terminated

    @property
    def truncated(self) -> np.ndarray:
        return self.out.truncated

    @property
    def started(self) -> np.ndarray:
        return self._started

    def vehicle_state(self, e: int) -> dict:
        """Copies of env ``e``'s positions (unwrapped), speeds, accelerations and gaps (N,)."""
        r = self.ring
        return {
            "position_m": r.position_m[e].copy(),
            "speed_mps": r.speed_mps[e].copy(),
            "accel_mps2": r.accel_mps2[e].copy(),
            "gap_m": r.gap_m[e].copy(),
            "ring_length_m": float(r.ring_length_m[e]),
        }

    def av_indices(self, e: int) -> np.ndarray:
        a = self.av.av_idx[e]
        return a[a >= 0].copy()

    def driver_params(self, e: int):
        """The law parameters of env ``e``'s drivers this episode (N,)."""
        p = self._params
        return p.take(e)

    def equilibrium_speed(self, e: int) -> float:
        return float(self.episode.v_eq[e])

    def driver_heterogeneity(self, e: int) -> float:
        """Spread of env ``e``'s human drivers (m/s): the std over them of their own equilibrium speed at
        the ring's mean gap L / N - l (their law and parameters; the AVs left out). Zero exactly when every
        human drives the same uniform flow there (identical drivers)."""
        av = set(self.av_indices(e).tolist()) if self.external else set()
        humans = np.array([k for k in range(self.N) if k not in av], dtype=np.int64)
        if humans.size < 2:
            return 0.0
        p = self._params.take((e, humans))
        gap = self.ring.ring_length_m[e] / self.N - p.length_m
        return float(np.std(equilibrium_speed_np(gap, p)))

    def latest_row(self, e: int) -> dict:
        rec = self.recon
        return {
            "density_vpm": rec.row_rho[e].copy(),
            "flow_vps": rec.row_q[e].copy(),
            "speed_mps": rec.row_v[e].copy(),
            "omega": rec.row_om[e].copy(),
            "omega_pred": rec.row_om_pred[e].copy(),
            "cell_valid": rec.row_ok[e].copy(),
            "n_cells": int(rec.n_cells[e]),
        }

    def fd_scatter(self, e: int) -> np.ndarray:
        """(k, 4) rho (veh/m), q (veh/s), v (m/s), omega of the cells completed this episode."""
        rec = self.recon
        r = rec.hist_rows[e]
        return rec.hist[e, :r][rec.hist_ok[e, :r]]

    def speed_history(self, e: int) -> np.ndarray:
        """(rows, n_cells) cell speeds of this episode's completed rows (NaN where empty)."""
        rec = self.recon
        r, nc = rec.hist_rows[e], rec.n_cells[e]
        v = rec.hist[e, :r, :nc, 2].copy()
        v[~rec.hist_ok[e, :r, :nc]] = np.nan
        return v

    def _err_sums(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """(sum of squared relative errors, cells scored) per env of each error (learned files win)."""
        err, le = self.recon.err, self._learned_err
        one = (le[:, 2], le[:, 3]) if self.fd1 is not None else (err[:, ERR.fd1_sq], err[:, ERR.fd1_n])
        orc = (le[:, 0], le[:, 1]) if self.fd2 is not None else (err[:, ERR.oracle_sq], err[:, ERR.oracle_n])
        return {
            "recon_error": (err[:, ERR.pred_sq], err[:, ERR.pred_n]),
            "recon_error_1d": one,
            "recon_error_oracle": orc,
        }

    def recon_errors(self) -> dict[str, np.ndarray]:
        """E_FD (%) per env of ``recon_error`` (predictive), ``recon_error_1d`` (population V(rho)) and
        ``recon_error_oracle`` (DESIGN 2.5 consistency check) over the episode's scored cells (NaN before any)."""
        return {k: efd_pct(sq, n) for k, (sq, n) in self._err_sums().items()}

    def recon_error(self, e: int | None = None):
        """(recon_error, recon_error_1d) E_FD (%): all envs as arrays, or env ``e`` as floats (NaN before any)."""
        r = self.recon_errors()
        if e is None:
            return r["recon_error"], r["recon_error_1d"]
        return float(r["recon_error"][e]), float(r["recon_error_1d"][e])

    def agent_rewards(self) -> np.ndarray:
        """(E, slots) per-AV rewards of the last decision (computed in the kernel, :mod:`gsom_env.envs.reward`):
        the system terms plus the AV's own accel / failsafe / action / time_gap terms; 0 for empty slots."""
        return self.out.agent_reward.copy()

    def place_avs(self, e: int, positions) -> None:
        """Put env ``e``'s AVs at these vehicle indices (one per slot, distinct), right after a reset."""
        pos = np.asarray(positions)
        if (
            pos.dtype.kind not in "iu"
            or pos.shape != (self.slots,)
            or np.any(pos < 0)
            or np.any(pos >= self.N)
            or len(set(pos.tolist())) != pos.size
        ):
            raise GsomError(
                f"av_positions must be {self.slots} distinct vehicle indices in [0, {self.N}), got {positions!r}"
            )
        av = self.av
        av.controlled[e] = False
        av.av_idx[e] = pos
        av.n_avs[e] = pos.size
        if self.external:
            av.controlled[e, pos] = True
        av.pi_cmd[e] = self.ring.speed_mps[e, pos]
        av.accel_prev[e] = self.ring.accel_mps2[e, pos]
        if self.config.mem_steps:
            self._start_mean_speed(np.array([e]), self.ring.speed_mps[e, pos][None])
        self._observe(np.array([e], dtype=np.int64))

    # ---------------------------------------------------------------------------------- infos
    def _row_info(self, e: int) -> tuple:
        """Entries of ``info`` that change only when a cell row completes (rebuilt then, else reused):
        ``(rows, scatter, cell_valid, plain)``: the five float64 cell rows stacked (5, n_x), the FD
        scatter, the visited-cell mask and the immutable entries."""
        key = (int(self.episode.episode[e]), int(self.recon.hist_rows[e]), int(self.episode.control_step[e] == 0))
        cached = self._row_info_cache.get(e)
        if cached is not None and cached[0] == key:
            return cached[1]
        rec = self.recon
        pts = self.fd_scatter(e)
        scatter = np.zeros((self.rows_max * self.nx_max, 4))
        scatter[: len(pts)] = pts
        rows = np.stack([rec.row_rho[e], rec.row_q[e], rec.row_v[e], rec.row_om[e], rec.row_om_pred[e]])
        sums = self._err_sums()
        errs = {k: efd_pct(sq[e], n[e]) for k, (sq, n) in sums.items()}
        scored = int(sums["recon_error"][1][e])
        plain = {
            "n_cells": int(rec.n_cells[e]),
            "fd_scatter_count": len(pts),
            **{k: (float(v) if np.isfinite(v) else 0.0) for k, v in errs.items()},
            "recon_cells": scored,
            "recon_error_valid": scored > 0,
            "ring_length_m": float(self.ring.ring_length_m[e]),
            "num_avs": int(self.av.n_avs[e]),
            "driver_heterogeneity_mps": self._episode_heterogeneity(e),
        }
        self._row_info_cache[e] = (key, (rows, scatter, rec.row_ok[e].copy(), plain))
        return self._row_info_cache[e][1]

    def _episode_heterogeneity(self, e: int) -> float:
        """:meth:`driver_heterogeneity` of env ``e``, computed once per episode and set of AVs."""
        key = (int(self.episode.episode[e]), self.av.av_idx[e].tobytes(), float(self.ring.ring_length_m[e]))
        cached = self._heterogeneity_cache.get(e)
        if cached is None or cached[0] != key:
            cached = (key, self.driver_heterogeneity(e))
            self._heterogeneity_cache[e] = cached
        return cached[1]

    def info(self, e: int) -> dict:
        """The per-step info dict of env ``e`` (documented in the env and docs/env.md). Arrays have
        fixed shapes and hold no NaN: cell rows are padded with zeros beyond the ring's cells,
        ``cell_valid`` marks the visited cells, ``fd_scatter`` has ``fd_scatter_count`` rows then
        zeros, and the ``recon_error*`` values are the sentinel 0.0 with ``recon_error_valid =
        False`` until a cell is scored. The row entries are built once per completed row and copied
        for every call (no two infos share an array: the stacked rows copied once, then views)."""
        r, st = self.ring, self.episode.stats[e]
        n = self.N
        rows, scatter, cell_valid, plain = self._row_info(e)
        buf = rows.copy()
        speeds = r.speed_mps[e].tolist()
        mean = sum(speeds) / n
        return {
            "density_vpm": buf[0],
            "flow_vps": buf[1],
            "speed_mps": buf[2],
            "omega": buf[3],
            "omega_pred": buf[4],
            "cell_valid": cell_valid.copy(),
            "fd_scatter": scatter.copy(),
            **plain,
            "rewards": dict(zip(REWARD_TERMS, self.out.terms[e].tolist())),
            "collision": bool(self.out.terminated[e]),
            "min_gap_m": float(r.min_gap_m[e]),
            "mean_speed_mps": float(r.step_distance_m[e] / (n * self.dt)),
            "speed_std_mps": math.sqrt(sum((v - mean) * (v - mean) for v in speeds) / n),
            "nan_actions": int(st[EP.nan_actions]),
        }

    def step_infos(self) -> dict:
        """Per-step values of every env as arrays (Gymnasium's dict-of-arrays convention)."""
        errs = self.recon_errors()
        valid = self.recon.err[:, ERR.pred_n] > 0
        out = {
            "mean_speed_mps": self.ring.step_distance_m / (self.N * self.dt),
            "speed_std_mps": self.ring.speed_mps.std(axis=1),
            "min_gap_m": self.ring.min_gap_m.copy(),
            "collision": self.out.terminated.copy(),
            **{k: np.where(np.isfinite(v), v, 0.0) for k, v in errs.items()},
            "recon_error_valid": valid,
            "rewards": {t: self.out.terms[:, i].copy() for i, t in enumerate(REWARD_TERMS)},
        }
        return out

    def safety_summary(self, e: int) -> dict:
        """The AVs' safety over env ``e``'s episode (docs/protocol.md): failsafe intervention share,
        time gaps (min, 5th percentile, share below 0.8 s) at speeds above 1 m/s, and the minimum time-to-collision."""
        from .reward import TIME_GAP_ISO_S  # noqa: F401 - documented threshold

        st = self.episode.stats[e]
        n_av = st[EP.av_steps]
        n_tg = st[EP.time_gap_n]
        hist = time_gap_counts(self.episode, e)
        p5 = None
        if n_tg > 0:
            c = np.cumsum(hist)
            b = int(np.searchsorted(c, 0.05 * n_tg))
            p5 = float((b + 0.5) * TIME_GAP_BIN_S)
        return {
            "failsafe_intervention_share": float(st[EP.failsafe_interventions] / n_av) if n_av > 0 else 0.0,
            "time_gap_min_s": float(st[EP.time_gap_min]) if np.isfinite(st[EP.time_gap_min]) else None,
            "time_gap_p5_s": p5,
            "time_gap_below_0_8s_share": float(st[EP.time_gap_below] / n_tg) if n_tg > 0 else 0.0,
            "min_ttc_s": float(st[EP.ttc_min]) if np.isfinite(st[EP.ttc_min]) else None,
            "av_steps": int(st[EP.av_steps]),
            "time_gap_steps": int(n_tg),
        }

    def episode_summary(self, e: int) -> dict:
        """The episode's metrics (the evaluation protocol's, see :mod:`agents.protocol`)."""
        from ..recon.scatter import fd_spread

        st = self.episode.stats[e]
        n = max(st[EP.steps], 1.0)
        errs = {k: float(v[e]) for k, v in self.recon_errors().items()}
        L = float(self.ring.ring_length_m[e])
        mean_speed = float(st[EP.speed_sum] / n)
        dist_km = mean_speed * st[EP.steps] * self.dt * self.N / 1000.0
        pts = self.fd_scatter(e)
        rows = self.recon.ep_rows[e]
        return {
            "steps": int(st[EP.steps]),
            "mean_speed_mps": mean_speed,
            "speed_std_mps": float(st[EP.speed_std_sum] / n),
            "min_gap_m": float(st[EP.min_gap]),
            "mean_abs_accel_mps2": float(st[EP.av_abs_accel_sum] / n),
            "mean_abs_jerk_mps3": float(st[EP.av_abs_jerk_sum] / n),
            "collision": bool(self.out.terminated[e]),
            **{k: (None if np.isnan(v) else v) for k, v in errs.items()},
            "ring_length_m": L,
            "throughput_vph": mean_speed * self.N / L * 3600.0,
            "fuel_l_per_100km": float(st[EP.fuel_ml] / 1000.0 / max(dist_km, 1e-9) * 100.0),
            "av_braking_events": float(st[EP.av_braking_events]),
            "failsafe_mean_mps2": float(st[EP.failsafe_sum] / n * self.spec.max_decel),
            "wave_std_mps": float(st[EP.wave_sum] / n),
            "omega_spread": float(rows[EP_ROW.omega_std_sum] / rows[EP_ROW.rows]) if rows[EP_ROW.rows] > 0 else 0.0,
            "driver_heterogeneity_mps": self._episode_heterogeneity(e),
            "fd_spread_vph": fd_spread(pts[:, 0] * 1000, pts[:, 1] * 3600, 2.0) if len(pts) > 2 else 0.0,
            "nan_actions": int(st[EP.nan_actions]),
            "equilibrium_speed_mps": float(self.episode.v_eq[e]),
            "num_avs": int(self.av.n_avs[e]),
            "safety": self.safety_summary(e),
        }
