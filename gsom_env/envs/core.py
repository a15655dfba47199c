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

import numpy as np

from ..errors import GsomError
from ..limits import require_memory
from ..micro.ovm import OVMParams, ring_equilibrium_batch
from ..micro.ring import RingArrays, driver_arrays
from ..recon.fd import MIN_SPEED_FOR_ERROR_MPS, efd_pct
from ..recon.streaming import N_FEATURE_SUMS, ReconSpec, new_recon_arrays, row_features
from .config import REWARD_TERMS, ConfigError, EnvConfig, make_env_config
from .kernel import run_parallel, run_serial
from .observe import OBS_MODES, obs_bounds, slot_size
from .seeding import env_streams
from .state import EP_FIELDS, KernelState, make_spec, new_av_arrays, new_episode_arrays, new_outputs

__all__ = ["RingCore", "ResetNeeded", "PARALLEL_MIN_ENVS", "default_threads"]

PARALLEL_MIN_ENVS = 64  # batches at least this large may run on numba's threads


def default_threads() -> int:
    """Kernel threads when a core does not say: ``GSOM_ENV_NUM_THREADS`` (default 1).

    One thread by default: on a shared or busy machine a parallel region waits for its slowest
    thread, so a descheduled worker makes a step orders of magnitude slower; on a quiet machine
    ``GSOM_ENV_NUM_THREADS=2`` (or ``threads=2``) runs the envs of a step in parallel."""
    import os

    from ..validate import integer

    raw = os.environ.get("GSOM_ENV_NUM_THREADS", "1")
    value: int | str
    try:
        value = int(raw)
    except ValueError:
        value = raw
    return integer(value, "environment variable GSOM_ENV_NUM_THREADS", lo=1, hi=1024)


_EP = {name: i for i, name in enumerate(EP_FIELDS)}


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
        self.config = cfg = make_env_config(config)
        self.cfg = cfg.as_dict()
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
        self.external = cfg.av_policy == "external"
        self.data_driven = cfg.attributes == "data-driven"
        self.collected: list | None = [] if collect_features else None
        use_feat = self.data_driven or collect_features
        mode = cfg.obs
        self.slot_dim = slot_size(mode, cfg.macro_cells, nx, cfg.variable_avs, cfg.mem_steps > 0)
        self.obs_dim = self.slot_dim * self.slots
        lo, hi = obs_bounds(mode, cfg.macro_cells, nx, cfg.variable_avs, cfg.mem_steps > 0)
        self.obs_low, self.obs_high = np.tile(lo, self.slots), np.tile(hi, self.slots)
        per_env = 8.0 * (
            2 * N * nx
            + (N * nx * N_FEATURE_SUMS if use_feat else 0)
            + self.rows_max * nx * 4.2
            + 12 * nx
            + 30 * N
            + self.slots * (max(cfg.mem_steps, 1) + 8)
            + self.obs_dim / 2
        )
        require_memory(
            E * per_env,
            f"{E} envs of {N} vehicles and {nx} cells",
            "use fewer envs (num_envs), fewer cells (larger cell_dx_m) or a shorter episode",
        )
        self._load_models(cfg)
        self.spec = make_spec(cfg, OBS_MODES[mode], self.fd1 is None and self.fd2 is None, self.data_driven)
        self.rspec = ReconSpec(
            self.dx,
            float(cfg.cell_dt_s),
            self.dt,
            use_feat,
            not self.data_driven,
            self.data_driven,
            MIN_SPEED_FOR_ERROR_MPS,
        )
        h = cfg.human
        base = OVMParams.of(
            tau_s=h["tau_s"],
            beta_per_s=h["beta_per_s"],
            s0_m=h["s0_m"],
            time_gap_s=h["time_gap_s"],
            v_free_mps=h["v_free_mps"],
            length_m=self.length,
        ).broadcast((E, N))
        self._params = OVMParams(
            *(
                a.copy()
                for a in (base.tau_s, base.beta_per_s, base.s0_m, base.time_gap_s, base.v_free_mps, base.length_m)
            )
        )
        self.drivers = driver_arrays(base, cfg.human_accel_noise_mps2)
        z = np.zeros
        f = lambda: np.zeros((E, N), order="F")  # noqa: E731 - (E, N) state in Fortran order (the ring step's)
        self.ring = RingArrays(f(), f(), f(), f(), np.full(E, cfg.max_ring_length), z(E), z(E), z(E), f(), f())
        self.av = new_av_arrays(E, N, self.slots, cfg.mem_steps)
        self.recon = new_recon_arrays(E, N, nx, self.rows_max, use_feat)
        self.recon.w_l[:] = np.exp(-float(cfg.human_omega_L))
        self.episode = new_episode_arrays(E)
        self.out = new_outputs(E, self.obs_dim)
        self._pending = z(E, dtype=np.bool_)
        self._pos_prev, self._accel_prev = f(), f()
        self._live = z(E, dtype=np.bool_)
        self._rngs: list = [None] * E
        self._started = z(E, dtype=np.bool_)
        self._ended = z(E, dtype=np.bool_)
        self._all = np.arange(E, dtype=np.int64)
        self._row_info_cache: dict = {}
        self._distribution = self._population(cfg)
        self._av_distribution = self._av_population(cfg)
        self._use_noise = bool(np.any(self.drivers.noise_std_mps2 > 0))
        self.ring.scratch_cap[:] = float(cfg.accel_bounds_mps2[1])  # the cap without the humans' brake
        self._state = KernelState(
            self.ring,
            self.drivers,
            self.av,
            self.recon,
            self.episode,
            self.out,
            self._pending,
            self._pos_prev,
            self._accel_prev,
            self.spec,
            self.rspec,
            self._live,
            f(),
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
            return (
                DriverDistribution() if hd == "default" else DriverDistribution(**{k: tuple(v) for k, v in hd.items()})
            )
        return None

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
            elif cfg.variable_avs:
                a = int(np.clip(round(rng.uniform(*cfg.av_share) * N), 1 if self.external else 0, cfg.max_avs))
            else:
                a = cfg.max_avs
            av.n_avs[e] = a
            av.av_idx[e] = -1
            av.av_idx[e, :a] = (np.arange(a) * N) // max(a, 1)
        self._draw_drivers(ids)
        self._initial_state(ids)
        self._start_episode(ids)
        self._warmup(ids)

    def _draw_drivers(self, ids) -> None:
        d, p = self.drivers, self._params
        names = ("tau_s", "beta_per_s", "s0_m", "time_gap_s", "v_free_mps")
        if self._distribution is not None or self._av_distribution is not None:
            for e in ids:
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
            d.inv_tau[ids] = 1.0 / p.tau_s[ids]
            d.beta[ids] = p.beta_per_s[ids]
            d.s0_m[ids] = p.s0_m[ids]
            d.inv_time_gap[ids] = 1.0 / p.time_gap_s[ids]
            d.v_free_mps[ids] = p.v_free_mps[ids]
            d.length_m[ids] = p.length_m[ids]
        self.recon.pop[ids] = np.column_stack(
            [p.s0_m[ids].mean(1), p.time_gap_s[ids].mean(1), p.v_free_mps[ids].mean(1), p.length_m[ids].mean(1)]
        )
        self._use_noise = bool(np.any(d.noise_std_mps2 > 0))

    def _initial_state(self, ids) -> None:
        p, r = self._params, self.ring
        n = ids.size
        v_star = np.zeros(n)
        gaps = np.zeros((n, self.N))
        c = np.ascontiguousarray
        ring_equilibrium_batch(
            c(r.ring_length_m[ids]),
            c(p.s0_m[ids]),
            c(p.time_gap_s[ids]),
            c(p.v_free_mps[ids]),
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
        ep.stats[ids, _EP["min_gap"]] = np.inf
        ep.control_step[ids] = 0
        ep.clock[ids] = 0
        ep.warmup_collided[ids] = False
        self.out.terminated[ids] = False
        self.out.truncated[ids] = False
        self.out.reward[ids] = 0.0
        self.out.terms[ids] = 0.0
        av.controlled[ids] = False
        if self.external:
            for e in ids:
                av.controlled[e, av.av_idx[e, : av.n_avs[e]]] = True
        av.ext_accel[ids] = 0.0
        av.actions[ids] = 0.0
        av.commanded[ids] = 0.0
        av.braking[ids] = False
        for a in (
            rec.tot_t,
            rec.tot_x,
            rec.veh_t,
            rec.veh_x,
            rec.row_rho,
            rec.row_q,
            rec.row_v,
            rec.row_om,
            rec.row_ok,
            rec.hist_rows,
            rec.err,
            rec.row_stats,
            rec.ep_rows,
            rec.step_in_row,
        ):
            a[ids] = 0
        if self.rspec.use_feat:
            rec.feat[ids] = 0.0
        self._pending[ids] = False

    def _run(self, ids, n_steps, phase, control, record, stream_from):
        ids = np.unique(np.asarray(ids, dtype=np.int64))  # the kernel takes ascending, distinct ids
        if ids.size == 0:
            return
        parallel = self.threads > 1 and ids.size >= PARALLEL_MIN_ENVS
        if parallel:
            import numba

            numba.set_num_threads(min(self.threads, numba.config.NUMBA_NUM_THREADS))
        run = run_parallel if parallel else run_serial
        run(ids, n_steps, phase, control, record, stream_from, self._use_noise, self._state)

    def _warmup(self, ids) -> None:
        stream = min(self.steps_per_row, self.warmup_steps)
        n = self.warmup_steps
        two = self._two_phase
        if n == 0:
            self._run(ids, 0, 0, False, False, 0)
        else:
            self._run(ids, n, 1 if two else 0, False, False, n - stream)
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
        v0 = np.take_along_axis(self.ring.speed_mps[ids], np.maximum(p.av_idx[ids], 0), axis=1)
        p.pi_cmd[ids] = v0  # PI's command starts at the AV's speed (action_mode "pi_residual")
        if self.config.mem_steps:
            self._start_mean_speed(ids, v0)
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
        """Advance every env one step with ``actions`` ((E, slots) in [-1, 1]); see the kernel doc."""
        from .actions import check_actions

        if not self._started.all():
            e = int(np.flatnonzero(~self._started)[0])
            raise ResetNeeded(f"env {e} was never reset: call reset() before step()")
        if self._ended.any():
            e = int(np.flatnonzero(self._ended)[0])
            raise ResetNeeded(f"env {e}'s episode has ended (terminated or truncated): call reset() before step()")
        a, bad = check_actions(actions, self.E, self.slots, self.config.nan_action)
        self.av.actions[:] = a
        if bad.any():
            self.episode.stats[:, _EP["nan_actions"]] += bad
        learned = self.fd1 is not None or self.fd2 is not None
        rows_before = self.recon.hist_rows.copy() if learned else None
        self.out.reward[:] = 0.0
        self.out.terms[:] = 0.0
        repeat = self.config.action_repeat
        if self._two_phase:
            live = self._all
            for _ in range(repeat):
                self._run(live, 1, 1, True, True, 0)
                self._finish_pending(live, True, record=True)
                live = live[~(self.out.terminated[live] | self.out.truncated[live])]
                if live.size == 0:
                    break
        else:
            self._run(self._all, repeat, 0, True, True, 0)
        if learned:
            done = np.flatnonzero(self.recon.hist_rows > rows_before)
            if done.size:
                self._learned_errors(done)
        self._ended[:] = self.out.terminated | self.out.truncated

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
        self._run(pend, 1, 2, control, record, 0)

    def _learned_errors(self, ids) -> None:
        """E_FD sums of the learned FD files over the rows just completed (:mod:`gsom_env.recon.fd.error`)."""
        from ..recon.fd import efd_sums

        rec = self.recon
        rho, v, om, ok = rec.row_rho[ids], rec.row_v[ids], rec.row_om[ids], rec.row_ok[ids]
        v2, v1 = self.fd_speeds(ids, rho, om)
        for j, e in enumerate(ids):
            m = ok[j]
            rec.err[e, 0:2] += efd_sums(v2[j][m], v[j][m], MIN_SPEED_FOR_ERROR_MPS)
            rec.err[e, 2:4] += efd_sums(v1[j][m], v[j][m], MIN_SPEED_FOR_ERROR_MPS)

    def fd_speeds(self, ids, rho, omega):
        """(V(rho, omega), V(rho)) of the env's FDs (learned files, else the analytic population FD)."""
        from ..micro.ovm import density_speed

        pop = self.recon.pop
        s0, tg, vf, ln = (pop[ids, i][:, None] for i in range(4))
        v1 = self.fd1(rho) if self.fd1 is not None else density_speed(rho, s0, tg, vf, ln)
        if self.fd2 is not None:
            lo, hi = self.fd2.omega_range
            v2 = self.fd2(rho, np.clip(omega, lo, hi))
        elif self.data_driven:
            v2 = omega * v1
        else:
            v2 = np.maximum(v1 + (omega - vf), 0.0)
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

    def driver_params(self, e: int) -> OVMParams:
        """The OVM parameters of env ``e``'s drivers this episode (N,)."""
        p = self._params
        return OVMParams(
            *(getattr(p, f)[e].copy() for f in ("tau_s", "beta_per_s", "s0_m", "time_gap_s", "v_free_mps", "length_m"))
        )

    def equilibrium_speed(self, e: int) -> float:
        return float(self.episode.v_eq[e])

    def latest_row(self, e: int) -> dict:
        rec = self.recon
        return {
            "density_vpm": rec.row_rho[e].copy(),
            "flow_vps": rec.row_q[e].copy(),
            "speed_mps": rec.row_v[e].copy(),
            "omega": rec.row_om[e].copy(),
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

    def recon_error(self, e: int | None = None):
        """E_FD (%) of V(rho, omega) and of V(rho) over the episode's scored cells (NaN before any)."""
        err = self.recon.err if e is None else self.recon.err[e : e + 1]
        e2, e1 = efd_pct(err[:, 0], err[:, 1]), efd_pct(err[:, 2], err[:, 3])
        return (e2, e1) if e is None else (float(e2[0]), float(e1[0]))

    def agent_rewards(self) -> np.ndarray:
        """(E, slots) per-AV rewards: the shared system terms plus the AV's own acceleration penalty."""
        i = REWARD_TERMS.index("accel")
        shared = self.out.reward - self.out.terms[:, i]
        valid = self.av.av_idx >= 0
        a = np.take_along_axis(self.ring.accel_mps2, np.where(valid, self.av.av_idx, 0), axis=1)
        own = -self.spec.weights[i] * (a / self.spec.max_decel) ** 2
        return np.where(valid, shared[:, None] + own, 0.0)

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
        if self.config.mem_steps:
            self._start_mean_speed(np.array([e]), self.ring.speed_mps[e, pos][None])
        self._run(np.array([e], dtype=np.int64), 0, 0, False, False, 0)  # re-observe

    # ---------------------------------------------------------------------------------- infos
    def _row_info(self, e: int) -> dict:
        """Entries of ``info`` that change only when a cell row completes (rebuilt then, else reused)."""
        key = (int(self.episode.episode[e]), int(self.recon.hist_rows[e]), int(self.episode.control_step[e] == 0))
        cached = self._row_info_cache.get(e)
        if cached is not None and cached[0] == key:
            return cached[1]
        rec = self.recon
        pts = self.fd_scatter(e)
        scatter = np.zeros((self.rows_max * self.nx_max, 4))
        scatter[: len(pts)] = pts
        e2, e1 = self.recon_error(e)
        scored = int(rec.err[e, 1])
        info = {
            **self.latest_row(e),
            "fd_scatter": scatter,
            "fd_scatter_count": len(pts),
            "recon_error": e2 if scored else 0.0,
            "recon_error_1d": e1 if scored else 0.0,
            "recon_cells": scored,
            "recon_error_valid": scored > 0,
            "ring_length_m": float(self.ring.ring_length_m[e]),
            "num_avs": int(self.av.n_avs[e]),
        }
        self._row_info_cache[e] = (key, info)
        return info

    def info(self, e: int) -> dict:
        """The per-step info dict of env ``e`` (documented in the env). Arrays have fixed shapes and
        hold no NaN: cell rows are padded with zeros beyond the ring's cells, ``cell_valid`` marks
        the visited cells, ``fd_scatter`` has ``fd_scatter_count`` rows then zeros, and
        ``recon_error`` is the sentinel 0.0 with ``recon_error_valid = False`` until a cell is
        scored. The row entries are built once per completed row and copied for every call (no
        two infos share an array)."""
        r, st = self.ring, self.episode.stats[e]
        n = self.N
        row = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in self._row_info(e).items()}
        return {
            **row,
            "rewards": dict(zip(REWARD_TERMS, self.out.terms[e].tolist())),
            "collision": bool(self.out.terminated[e]),
            "min_gap_m": float(r.min_gap_m[e]),
            "mean_speed_mps": float(self.recon.step_distance[e] / (n * self.dt)),
            "speed_std_mps": float(r.speed_mps[e].std()),
            "nan_actions": int(st[_EP["nan_actions"]]),
        }

    def step_infos(self) -> dict:
        """Per-step values of every env as arrays (Gymnasium's dict-of-arrays convention)."""
        e2, e1 = self.recon_error()
        valid = self.recon.err[:, 1] > 0
        return {
            "mean_speed_mps": self.recon.step_distance / (self.N * self.dt),
            "speed_std_mps": self.ring.speed_mps.std(axis=1),
            "min_gap_m": self.ring.min_gap_m.copy(),
            "collision": self.out.terminated.copy(),
            "recon_error": np.where(valid, e2, 0.0),
            "recon_error_1d": np.where(valid, e1, 0.0),
            "recon_error_valid": valid,
            "rewards": {t: self.out.terms[:, i].copy() for i, t in enumerate(REWARD_TERMS)},
        }

    def episode_summary(self, e: int) -> dict:
        """The episode's metrics (the evaluation protocol's, see :mod:`agents.protocol`)."""
        from ..recon.scatter import fd_spread

        st = self.episode.stats[e]
        n = max(st[_EP["steps"]], 1.0)
        e2, e1 = self.recon_error(e)
        L = float(self.ring.ring_length_m[e])
        mean_speed = float(st[_EP["speed_sum"]] / n)
        dist_km = mean_speed * st[_EP["steps"]] * self.dt * self.N / 1000.0
        pts = self.fd_scatter(e)
        rows = self.recon.ep_rows[e]
        return {
            "steps": int(st[_EP["steps"]]),
            "mean_speed_mps": mean_speed,
            "speed_std_mps": float(st[_EP["speed_std_sum"]] / n),
            "min_gap_m": float(st[_EP["min_gap"]]),
            "mean_abs_accel_mps2": float(st[_EP["av_abs_accel_sum"]] / n),
            "mean_abs_jerk_mps3": float(st[_EP["av_abs_jerk_sum"]] / n),
            "collision": bool(self.out.terminated[e]),
            "recon_error": None if np.isnan(e2) else e2,
            "recon_error_1d": None if np.isnan(e1) else e1,
            "ring_length_m": L,
            "throughput_vph": mean_speed * self.N / L * 3600.0,
            "fuel_l_per_100km": float(st[_EP["fuel_ml"]] / 1000.0 / max(dist_km, 1e-9) * 100.0),
            "av_braking_events": float(st[_EP["av_braking_events"]]),
            "failsafe_mean_mps2": float(st[_EP["failsafe_sum"]] / n * self.spec.max_decel),
            "wave_std_mps": float(st[_EP["wave_sum"]] / n),
            "omega_spread": float(rows[1] / rows[0]) if rows[0] > 0 else 0.0,
            "fd_spread_vph": fd_spread(pts[:, 0] * 1000, pts[:, 1] * 3600, 2.0) if len(pts) > 2 else 0.0,
            "nan_actions": int(st[_EP["nan_actions"]]),
            "equilibrium_speed_mps": float(self.episode.v_eq[e]),
            "num_avs": int(self.av.n_avs[e]),
        }
