"""The batched engine under every ring env: E rings stepped together.

One step of all E envs (no Python loop over envs or vehicles):

1. AV actions in [-1, 1] -> accelerations (``max_accel_mps2`` up, ``max_decel_mps2`` down);
   non-finite actions raise (or, with ``nan_action="zero"``, become 0 and are counted);
2. the compiled ring step (``gsom_env.micro.ring``) for all envs;
3. the compiled streaming Edie accumulation (``gsom_env.recon.streaming``);
4. every ``cell_dt_s`` a cell row completes (per env): Edie density, flow, speed, the cell
   attribute omega (oracle: DESIGN 2.5 from the simulator's own V_f, s0, T and omega^L;
   data-driven: the mapping network of DESIGN 2.7 on streamed per-vehicle features), the FD
   scatter of the episode, the running reconstruction errors E_FD of V(rho, omega) and V(rho);
5. rewards (named terms) and the observation (compiled kernel, ``gsom_env.envs.observe``).

Reward terms (each normalised, then weighted by ``reward_weights``; ``info["rewards"]`` holds
the weighted terms and the reward is their sum):

- ``speed`` = + system mean speed / v_max, the Edie speed of the step's space-time strip
  (total distance driven / (N dt));
- ``wave`` = - spatial std of the latest row's cell speeds / v_max (stop-and-go amplitude);
- ``heterogeneity`` = - std of the latest row's omega / omega_scale;
- ``accel`` = - mean over AVs of (a / max_decel)^2;
- ``collision`` = - 1 in the step an env collides (the episode then terminates);
- ``uniformity`` = max(||v*|| - ||v - v*||, 0) / ||v*|| over all vehicles, v* the ring's
  uniform-flow (equilibrium) speed: Flow's ``desired_velocity`` reward, dense in time (weight 0
  by default; the committed PPO training uses it).

Defaults (1, 0.5, 0, 0.05, 10, 0) make a wave-damping controller score above uncontrolled traffic:
it raises the mean speed and lowers the wave term at a small acceleration cost
(``tests/envs/test_ring_env.py``, ``agents``).

The FD of ``recon_error`` is, by default, the analytic population FD of the env's drivers:
V(rho) = V_opt of their mean s0, T, V_f, l at gap 1/rho - l, and V(rho, omega) = V(rho) + (omega
- mean V_f) for the oracle omega (which is mean V_f plus the drivers' weighted deviation from
their own equilibrium speed, DESIGN 2.5), or omega V(rho) for the data-driven omega (DESIGN
2.7); a learned FD file replaces either.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..micro.ovm import OVMParams
from ..micro.ring import RingBuffers
from ..recon.streaming import N_FEATURE_SUMS, stream_step
from .config import REWARD_TERMS
from .kernels import clear_rows, row_fields, row_finish, step_stats, warmup
from .observe import OBS_MODES, obs_bounds, observe, slot_size

__all__ = ["RingCore", "EpisodeArrays"]

MIN_SPEED_FOR_ERROR_MPS = 0.5


@dataclass
class EpisodeArrays:
    """Per-env episode statistics kept by the core (arrays (E,))."""

    steps: np.ndarray
    speed_sum: np.ndarray
    speed_std_sum: np.ndarray
    min_gap: np.ndarray
    abs_accel_sum: np.ndarray
    abs_jerk_sum: np.ndarray
    nan_actions: np.ndarray


class RingCore:
    """E ring-road envs in arrays. Shells (single env, vector envs) call ``reset`` and ``step``."""

    def __init__(self, num_envs: int, cfg: dict, *, collect_features: bool = False):
        self.cfg = cfg
        # collect_features: keep every completed row's per-vehicle features (to train the mapping)
        self.collected: list | None = [] if collect_features else None
        self.E = E = int(num_envs)
        self.N = N = int(cfg["num_vehicles"])
        self.variable_avs = cfg["av_share"] is not None
        self.max_avs = int(round(cfg["av_share"][1] * N)) if self.variable_avs else int(cfg["num_avs"])
        self.slots = max(self.max_avs, 1)
        rl = cfg["ring_length_m"]
        self.L_lo, self.L_hi = (float(rl), float(rl)) if np.isscalar(rl) else (float(rl[0]), float(rl[1]))
        self.dt = float(cfg["dt_s"])
        self.dx = float(cfg["cell_dx_m"])
        self.L_cap = float(cfg["max_ring_length_m"] or self.L_hi)
        self.gap_scale = float(cfg["gap_scale_m"] or self.L_hi)
        self.nx_max = int(np.ceil(self.L_cap / self.dx - 1e-9))
        self.steps_per_row = int(round(cfg["cell_dt_s"] / self.dt))
        self.warmup_steps = int(round(cfg["warmup_s"] / self.dt))
        self.rows_max = (self.warmup_steps + cfg["control_steps"]) // self.steps_per_row + 2
        self.v_max = float(cfg["max_speed_mps"])
        self.length = float(cfg["vehicle_length_m"])
        self.rho_jam = 1.0 / self.length
        self.data_driven = cfg["attributes"] == "data-driven"
        self.use_feat = self.data_driven or collect_features
        self.om_scale = 2.0 if self.data_driven else 2.0 * self.v_max
        self.mode = OBS_MODES[cfg["obs"]]
        self.K = int(cfg["macro_cells"])
        self.mem_steps = int(round(cfg["obs_mean_speed_s"] / self.dt))
        self.slot_dim = slot_size(cfg["obs"], self.K, self.nx_max, self.variable_avs, self.mem_steps > 0)
        self.obs_dim = self.slot_dim * self.slots
        lo, hi = obs_bounds(cfg["obs"], self.K, self.nx_max, self.variable_avs, self.mem_steps > 0)
        self.obs_low, self.obs_high = np.tile(lo, self.slots), np.tile(hi, self.slots)
        self.weights = np.array([cfg["reward_weights"][t] for t in REWARD_TERMS])
        self.external = cfg["av_policy"] == "external"
        self.failsafe = cfg["av_failsafe"] == "safe_velocity"
        self.action_mode = cfg["action_mode"]
        amin, amax = cfg["accel_bounds_mps2"]
        h = cfg["human"]
        base = OVMParams.of(tau_s=h["tau_s"], beta_per_s=h["beta_per_s"], s0_m=h["s0_m"], time_gap_s=h["time_gap_s"],
                            v_free_mps=h["v_free_mps"], length_m=self.length).broadcast((E, N))
        self.buf = RingBuffers(base, np.full(E, self.L_cap), amin, amax)
        self.ring = self.buf.ring_length_m
        self.n_cells = np.zeros(E, dtype=np.int64)
        self.pos, self.speed, self.accel = (np.zeros((E, N), order="F") for _ in range(3))
        self.pos_prev = np.zeros((E, N), order="F")
        self.accel_prev = np.zeros((E, N), order="F")
        self.omega_L = np.full((E, N), float(cfg["human_omega_L"]))
        self.w_l = np.exp(-self.omega_L)
        self.noise_std = np.zeros((E, N), order="F")
        self.av_idx = np.full((E, self.slots), -1, dtype=np.int64)
        self.n_avs = np.zeros(E, dtype=np.int64)
        nx = self.nx_max
        # accumulators row-major: the streaming kernel runs envs outer, each env's block stays in cache
        self.tot_t, self.tot_x = np.zeros((E, nx)), np.zeros((E, nx))
        self.veh_t, self.veh_x = np.zeros((E, N, nx)), np.zeros((E, N, nx))
        self.feat = np.zeros((E, N, nx, N_FEATURE_SUMS) if self.use_feat else (1, 1, 1, N_FEATURE_SUMS))
        self.row_rho, self.row_v, self.row_q, self.row_om = (np.zeros((E, nx)) for _ in range(4))
        self.row_ok = np.zeros((E, nx), dtype=np.bool_)
        self.hist = np.zeros((E, self.rows_max, nx, 4))
        self.hist_ok = np.zeros((E, self.rows_max, nx), dtype=np.bool_)
        self.hist_rows = np.zeros(E, dtype=np.int64)
        self.step_in_row = np.zeros(E, dtype=np.int64)
        self.control_step = np.zeros(E, dtype=np.int64)
        self.err = np.zeros((E, 4))  # sum sq rel err 2D, count 2D, sum sq 1D, count 1D
        self.wave_std = np.zeros(E)
        self.omega_spread = np.zeros(E)
        self.step_distance = np.zeros(E)
        self.obs = np.zeros((E, self.obs_dim), dtype=np.float32)
        self.reward = np.zeros(E)
        self.terms = np.zeros((E, len(REWARD_TERMS)))
        self.terminated = np.zeros(E, dtype=np.bool_)
        self.truncated = np.zeros(E, dtype=np.bool_)
        self.ep = EpisodeArrays(*(np.zeros(E) for _ in range(7)))
        # the AVs' own speed history for obs_mean_speed_s: a ring buffer and its running sum
        w = max(self.mem_steps, 1)
        self.mem = np.zeros((E, self.slots, w))
        self.mem_sum = np.zeros((E, self.slots))
        self.mem_head = 0
        self.mem_mean = np.zeros((E, self.slots))
        self._slot_flat = self._av_flat = np.zeros(0, dtype=np.int64)
        self._ext_flat = self.buf.external_accel_mps2.ravel(order="F")
        self.rngs = [np.random.default_rng() for _ in range(E)]
        self.noise_rng = np.random.default_rng()
        self.pop = np.zeros((E, 4))  # mean s0, T, V_f, l of the env's drivers (population FD)
        self.v_eq = np.zeros(E)  # uniform-flow speed of each ring (set at reset)
        self._setup_population()
        self._setup_fds()
        self._rows = np.arange(E)

    # ---------------------------------------------------------------------------------- set-up
    def _setup_population(self):
        cfg = self.cfg
        self.distribution = None
        if cfg["drivers_csv"] is not None:
            import pandas as pd

            from ..micro.population import DriverDistribution

            self.distribution = DriverDistribution.from_drivers_table(pd.read_csv(cfg["drivers_csv"]))
        elif cfg["human_distribution"] is not None:
            from ..micro.population import DriverDistribution

            hd = cfg["human_distribution"]
            self.distribution = DriverDistribution() if hd == "default" else DriverDistribution(**hd)

    def _setup_fds(self):
        cfg = self.cfg
        from ..recon import fd as fdm

        self.fd2 = fdm.load(cfg["fd_path"]) if cfg["fd_path"] else None
        self.fd1 = fdm.load(cfg["fd1_path"]) if cfg["fd1_path"] else None
        if self.fd2 is not None and self.fd2.inputs != 2:
            raise ValueError(f"config['fd_path'] = {cfg['fd_path']} is V(rho); it must be V(rho, omega)")
        if self.fd1 is not None and self.fd1.inputs != 1:
            raise ValueError(f"config['fd1_path'] = {cfg['fd1_path']} is V(rho, omega); it must be V(rho)")
        self.mapping = None
        if self.data_driven:
            from ..recon.mapping import OmegaMapping

            self.mapping = OmegaMapping.load(cfg["mapping_path"])
            if self.mapping.report.get("kinematics") != "streaming":
                raise ValueError(f"{cfg['mapping_path']} was not trained on streamed features (kinematics "
                                 "'streaming'); train it with scripts/train_env_mapping.py")

    # ------------------------------------------------------------------------------------ reset
    def seed(self, seed, env_ids) -> None:
        for i, e in enumerate(env_ids):
            self.rngs[e] = np.random.default_rng(None if seed is None else int(seed) + i)
        self.noise_rng = np.random.default_rng(None if seed is None else [int(seed), 7919])

    def reset(self, env_ids=None, options: dict | None = None) -> None:
        """Start new episodes in ``env_ids`` (default all): draw ring, drivers and AVs, warm up.

        ``options`` may hold ``ring_length_m`` (a number, for every reset env) and
        ``num_avs`` (an int within the slot count): used for evaluation at fixed lengths.
        """
        ids = np.arange(self.E) if env_ids is None else np.asarray(env_ids, dtype=np.int64)
        if ids.size == 0:
            return
        options = dict(options or {})
        unknown = set(options) - {"ring_length_m", "num_avs"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; valid: ring_length_m, num_avs")
        N, cfg = self.N, self.cfg
        fixed_L = options.get("ring_length_m")
        if fixed_L is not None and not fixed_L > N * self.length:
            raise ValueError(f"reset option ring_length_m = {fixed_L} is too short for {N} vehicles of "
                             f"{self.length} m")
        if fixed_L is not None and fixed_L / self.dx > self.nx_max + 1e-9:
            raise ValueError(f"reset option ring_length_m = {fixed_L} needs more than the {self.nx_max} cells sized "
                             f"for the longest ring {self.L_cap} m; set config max_ring_length_m >= {fixed_L}")
        for e in ids:
            rng = self.rngs[e]
            L = float(fixed_L) if fixed_L is not None else float(rng.uniform(self.L_lo, self.L_hi))
            self.ring[e] = L
            self.n_cells[e] = int(np.ceil(L / self.dx - 1e-9))
            if "num_avs" in options:
                a = int(options["num_avs"])
                if not 0 <= a <= self.slots:
                    raise ValueError(f"reset option num_avs = {a} must be in [0, {self.slots}]")
            elif self.variable_avs:
                a = int(np.clip(round(rng.uniform(*cfg["av_share"]) * N), 1 if self.external else 0, self.max_avs))
            else:
                a = self.max_avs
            self.n_avs[e] = a
            self.av_idx[e] = -1
            self.av_idx[e, :a] = (np.arange(a) * N) // max(a, 1)
        self._draw_drivers(ids)
        self._initial_state(ids)
        self._warmup(ids)
        for arr in (self.ep.steps, self.ep.speed_sum, self.ep.speed_std_sum, self.ep.abs_accel_sum,
                    self.ep.abs_jerk_sum, self.ep.nan_actions):
            arr[ids] = 0
        self.ep.min_gap[ids] = np.inf
        self.control_step[ids] = 0
        self.terminated[ids] = False
        self.truncated[ids] = False
        self.buf.controlled[ids] = False
        if self.external:
            for e in ids:
                self.buf.controlled[e, self.av_idx[e, : self.n_avs[e]]] = True
        self.buf.external_accel_mps2[ids] = 0.0
        if self.mem_steps:
            v0 = np.take_along_axis(self.speed[ids], np.maximum(self.av_idx[ids], 0), axis=1)
            self.mem[ids] = v0[:, :, None]
            self.mem_sum[ids] = v0 * self.mem_steps
            self.mem_mean[ids] = v0
        self.reset_av_views()

    def reset_av_views(self) -> None:
        """Recompute the AV index views after ``av_idx`` / ``controlled`` changed (reset)."""
        self.buf.use_control = bool(self.buf.controlled.any())
        valid = self.av_idx >= 0
        e_idx, s_idx = np.nonzero(valid)
        self._slot_flat = e_idx * self.slots + s_idx  # into actions.ravel() (row-major (E, slots))
        self._av_flat = self.av_idx[e_idx, s_idx] * self.E + e_idx  # into the (E, N) Fortran buffer
        self._ext_flat = self.buf.external_accel_mps2.ravel(order="F")  # a view
        self._lead_flat = ((self.av_idx[e_idx, s_idx] + 1) % self.N) * self.E + e_idx
        self._gap_flat = self.buf.gap_m.ravel(order="F")
        self._speed_flat = self.speed.ravel(order="F")
        self._observe()

    def _draw_drivers(self, ids):
        N = self.N
        p = self.buf.params
        if self.distribution is not None:
            for e in ids:
                d = self.distribution.sample((N,), self.rngs[e])
                new = d.params
                self.buf.set_params(OVMParams(*(a[None, :] for a in (new.tau_s, new.beta_per_s, new.s0_m,
                                                                      new.time_gap_s, new.v_free_mps,
                                                                      np.full(N, self.length)))), envs=[e])
                self.noise_std[e] = d.accel_noise_mps2
        else:
            self.noise_std[ids] = self.cfg["human_accel_noise_mps2"]
        self.pop[ids] = np.column_stack([p.s0_m[ids].mean(1), p.time_gap_s[ids].mean(1), p.v_free_mps[ids].mean(1),
                                         p.length_m[ids].mean(1)])
        self.buf.use_noise = bool(np.any(self.noise_std > 0))

    def _initial_state(self, ids):
        p = self.buf.params
        for e in ids:
            L = self.ring[e]
            s0, T, l = p.s0_m[e], p.time_gap_s[e], p.length_m[e]
            v = (L - l.sum() - s0.sum()) / T.sum()
            v = float(np.clip(v, 0.0, p.v_free_mps[e].min()))
            self.v_eq[e] = v
            gaps = s0 + T * v
            gaps = gaps + (L - l.sum() - gaps.sum()) / self.N
            x = np.concatenate([[0.0], np.cumsum(gaps[:-1] + l[1:])])
            pert = self.cfg["initial_perturbation_m"]
            if pert > 0:
                x = x + self.rngs[e].normal(0.0, pert, self.N)
                x = np.sort(x - x[0])
                x[1:] = np.maximum(x[1:], x[:-1] + l[1:] + 0.1)  # keep order and positive gaps
            self.pos[e] = x
            self.speed[e] = v
            self.accel[e] = 0.0

    def _warmup(self, ids):
        """Warm-up with the AVs driving as humans (one compiled loop); its last cell row is
        streamed, so the first observation already sees a completed row."""
        sub = np.asarray(ids)
        n = sub.size
        b = RingBuffers(self.buf.params.take(sub), self.ring[sub], self.buf.accel_min_mps2, self.buf.accel_max_mps2)
        pos, speed, accel = (np.asfortranarray(a[sub]) for a in (self.pos, self.speed, self.accel))
        std = np.asfortranarray(self.noise_std[sub])
        use_noise = bool(np.any(std > 0))
        stream = min(self.steps_per_row, self.warmup_steps)
        plain = self.warmup_steps - stream
        if use_noise:
            noise = np.asfortranarray(self.noise_rng.standard_normal((plain + stream, self.N, n)).transpose(0, 2, 1)
                                      * std[None])
        else:
            noise = np.zeros((1, n, self.N), order="F")
        nx = self.nx_max
        acc = [np.zeros((n, nx)), np.zeros((n, nx)), np.zeros((n, self.N, nx)), np.zeros((n, self.N, nx))]
        feat = np.zeros((n, self.N, nx, N_FEATURE_SUMS) if self.use_feat else (1, 1, 1, N_FEATURE_SUMS))
        dist = np.zeros(n)
        ncell = self.n_cells[sub].copy()
        pos_prev, accel_prev = np.zeros_like(pos), np.zeros_like(accel)
        warmup(pos, speed, accel, b.gap_m, b.inv_tau, b.beta, b.s0, b.inv_tg, b.vf, b.length, b.ring_length_m,
               b.controlled, b.external_accel_mps2, noise, use_noise, b.accel_min_mps2, b.accel_max_mps2, self.dt,
               plain, stream, b.collided, b.min_gap_m, b._lead_x, b._lead_v, ncell, self.dx, *acc, feat,
               self.use_feat, dist, pos_prev, accel_prev)
        for name, val in (("pos", pos), ("speed", speed), ("accel", accel)):
            getattr(self, name)[sub] = val
        self.accel_prev[sub] = accel
        self.buf.gap_m[sub] = b.gap_m
        self.buf.collided[sub] = False
        self.buf.min_gap_m[sub] = b.min_gap_m
        self.tot_t[sub], self.tot_x[sub], self.veh_t[sub], self.veh_x[sub] = acc
        if self.use_feat:
            self.feat[sub] = feat
        self.hist_rows[sub] = 0
        self.err[sub] = 0.0
        self.step_in_row[sub] = 0
        self.step_distance[sub] = dist
        self.row_ok[sub] = False
        self.wave_std[sub] = 0.0
        self.omega_spread[sub] = 0.0
        if stream == self.steps_per_row:
            self._complete_rows(sub, record=False)
        else:
            self._clear_accumulators(sub)

    # ------------------------------------------------------------------------------------- step
    def step(self, actions) -> None:
        E, A = self.E, self.slots
        a = np.asarray(actions, dtype=np.float64)
        if a.size != E * A:
            raise ValueError(f"actions have shape {a.shape}; expected ({E}, {A}) (one value in [-1, 1] per AV slot)")
        a = a.reshape(E, A)
        finite = np.isfinite(a)
        if not finite.all():
            if self.cfg["nan_action"] == "raise":
                bad = np.argwhere(~finite)[0]
                raise ValueError(f"action [{bad[0]}, {bad[1]}] is {a[tuple(bad)]}: actions must be finite numbers in "
                                 "[-1, 1] (or set config nan_action='zero' to replace and count them)")
            self.ep.nan_actions += (~finite).sum(axis=1)
            a = np.where(finite, a, 0.0)
        if self.external:
            a = np.clip(a, -1.0, 1.0)
            if self.action_mode != "accel":
                if self.action_mode == "speed":
                    v_target = 0.5 * (a.ravel()[self._slot_flat] + 1.0) * self.v_max
                else:  # speed_offset: own mean speed over obs_mean_speed_s plus the action's offset
                    v_target = np.clip(self.mem_mean.ravel()[self._slot_flat]
                                       + a.ravel()[self._slot_flat] * self.cfg["speed_offset_mps"], 0.0, self.v_max)
                acc = (v_target - self._speed_flat[self._av_flat]) / self.cfg["speed_tracking_s"]
                acc = np.clip(acc, -self.cfg["max_decel_mps2"], self.cfg["max_accel_mps2"])
            else:
                acc = np.where(a > 0, a * self.cfg["max_accel_mps2"], a * self.cfg["max_decel_mps2"])
                acc = acc.ravel()[self._slot_flat]
            if self.failsafe:
                # v_next <= sqrt(2 b (gap - s_min) + v_lead^2): the AV can stop behind the leader's stop
                b = self.cfg["max_decel_mps2"]
                gap = self._gap_flat[self._av_flat]
                v = self._speed_flat[self._av_flat]
                v_lead = self._speed_flat[self._lead_flat]
                v_safe = np.sqrt(np.maximum(2.0 * b * (gap - self.cfg["failsafe_min_gap_m"]) + v_lead**2, 0.0))
                acc = np.minimum(acc, (v_safe - v) / self.dt)
            # AV slots' positions in the column-major buffer (set at reset): no mask indexing per step
            self._ext_flat[self._av_flat] = acc
        if self.buf.use_noise:
            self.buf.noise_mps2[:] = self.noise_rng.standard_normal((E, self.N)) * self.noise_std
        self.pos_prev[:] = self.pos
        self.accel_prev[:] = self.accel
        self.buf.step(self.pos, self.speed, self.accel, self.dt)
        stream_step(self.pos_prev, self.pos, self.speed, self.accel, self.accel_prev, self.ring, self.n_cells, self.dx,
                    self.dt, self.tot_t, self.tot_x, self.veh_t, self.veh_x, self.feat, self.use_feat,
                    self.step_distance)
        self.step_in_row += 1
        if self.step_in_row.max() >= self.steps_per_row:
            self._complete_rows(np.flatnonzero(self.step_in_row >= self.steps_per_row))
        self.control_step += 1
        self.terminated[:] = self.buf.collided
        self.truncated[:] = (self.control_step >= self.cfg["control_steps"]) & ~self.terminated
        ep = self.ep
        step_stats(self.speed, self.accel, self.accel_prev, self.av_idx, self.step_distance, self.terminated,
                   self.wave_std, self.omega_spread, self.buf.min_gap_m, self.weights, self.dt, self.v_max,
                   self.om_scale, float(self.cfg["max_decel_mps2"]), self.v_eq, self.terms, self.reward, ep.steps,
                   ep.speed_sum,
                   ep.speed_std_sum, ep.min_gap, ep.abs_accel_sum, ep.abs_jerk_sum)
        if self.mem_steps:
            v = np.take_along_axis(self.speed, np.maximum(self.av_idx, 0), axis=1)
            self.mem_sum += v - self.mem[:, :, self.mem_head]
            self.mem[:, :, self.mem_head] = v
            self.mem_head = (self.mem_head + 1) % self.mem_steps
            self.mem_mean[:] = self.mem_sum / self.mem_steps
        self._observe()

    def _observe(self):
        observe(self.pos, self.speed, self.buf.gap_m, self.av_idx, self.ring, self.n_cells, self.dx, self.row_rho,
                self.row_v, self.row_om, self.row_ok, self.mode, self.K, self.v_max, self.gap_scale, self.rho_jam,
                self.om_scale, self.variable_avs, self.mem_mean, self.mem_steps > 0, self.obs)

    # --------------------------------------------------------------------------------- cell rows
    def _complete_rows(self, ids, record: bool = True):
        ids = np.asarray(ids, dtype=np.int64)
        p = self.buf.params
        row_fields(ids, self.tot_t, self.tot_x, self.veh_t, self.veh_x, p.v_free_mps, p.s0_m, p.time_gap_s,
                   p.length_m, self.w_l, self.ring, self.n_cells, self.dx, self.steps_per_row * self.dt,
                   not self.data_driven, self.row_rho, self.row_q, self.row_v, self.row_om, self.row_ok)
        if self.data_driven or (self.collected is not None and record):
            feats, flat = self.row_features(ids, self.row_rho[ids])
            if self.collected is not None and record:
                sel = self.row_ok[ids].ravel()
                self.collected.append({"density_vpm": self.row_rho[ids].ravel()[sel],
                                       "speed_mps": self.row_v[ids].ravel()[sel],
                                       "flow_vps": self.row_q[ids].ravel()[sel],
                                       "features": feats, "cell": np.cumsum(sel)[flat] - 1})
            if self.data_driven:
                om = self.mapping.predict(feats, flat, len(ids) * self.nx_max).reshape(len(ids), self.nx_max)
                self.row_om[ids] = np.where(self.row_ok[ids], om, 0.0)
        analytic = self.fd1 is None and self.fd2 is None
        row_finish(ids, self.row_rho, self.row_q, self.row_v, self.row_om, self.row_ok, self.n_cells, self.pop,
                   self.hist, self.hist_ok, self.hist_rows, record, analytic, self.data_driven, self.wave_std,
                   self.omega_spread, self.err, MIN_SPEED_FOR_ERROR_MPS)
        if record and not analytic:
            self._recon_errors(ids, self.row_rho[ids], self.row_v[ids], self.row_om[ids], self.row_ok[ids])
        self._clear_accumulators(ids)

    def _clear_accumulators(self, ids):
        clear_rows(np.asarray(ids, dtype=np.int64), self.tot_t, self.tot_x, self.veh_t, self.veh_x, self.feat,
                   self.use_feat, self.step_in_row)

    def row_features(self, ids, rho):
        """DESIGN 2.7 features of every (env, vehicle, cell) with samples in the finished row:
        density; mean, std of speed and accel; mean, mean |.|, std of jerk (backward
        difference of acceleration at dt). Returns (features (M, 8), flat cell index e * n_x + i)."""
        f = self.feat[ids]
        e_i, k_i, c_i = np.nonzero(f[..., 0] > 0)
        s = f[e_i, k_i, c_i]
        cnt = s[:, 0]

        def mean_std(a, a2):
            m = a / cnt
            return m, np.sqrt(np.maximum(a2 / cnt - m * m, 0.0))

        vm, vs = mean_std(s[:, 1], s[:, 2])
        am, as_ = mean_std(s[:, 3], s[:, 4])
        jm, js = mean_std(s[:, 5], s[:, 7])
        feats = np.column_stack([rho[e_i, c_i], vm, vs, am, as_, jm, s[:, 6] / cnt, js])
        return feats, e_i * self.nx_max + c_i

    def fd_speeds(self, ids, rho, omega):
        """(V(rho, omega), V(rho)) of the env's FDs for the given envs and cells."""
        s0, tg, vf, ln = (self.pop[ids, i][:, None] for i in range(4))
        if self.fd1 is not None:
            v1 = self.fd1(rho)
        else:
            with np.errstate(invalid="ignore", divide="ignore"):
                gap = np.where(rho > 0, 1.0 / np.where(rho > 0, rho, 1.0), np.inf) - ln
            v1 = np.clip((gap - s0) / tg, 0.0, vf)
        if self.fd2 is not None:
            lo, hi = self.fd2.omega_range
            v2 = self.fd2(rho, np.clip(omega, lo, hi))
        elif self.data_driven:
            v2 = omega * v1
        else:
            v2 = np.maximum(v1 + (omega - vf), 0.0)
        return v2, v1

    def _recon_errors(self, ids, rho, v, omega, ok):
        v2, v1 = self.fd_speeds(ids, rho, omega)
        m = ok & (v >= MIN_SPEED_FOR_ERROR_MPS)
        with np.errstate(invalid="ignore", divide="ignore"):
            e2 = np.where(m, ((v2 - v) / np.where(m, v, 1.0)) ** 2, 0.0)
            e1 = np.where(m, ((v1 - v) / np.where(m, v, 1.0)) ** 2, 0.0)
        self.err[ids, 0] += e2.sum(1)
        self.err[ids, 1] += m.sum(1)
        self.err[ids, 2] += e1.sum(1)
        self.err[ids, 3] += m.sum(1)

    # ------------------------------------------------------------------------------------- views
    def recon_error(self, e: int | None = None):
        """E_FD (%) of V(rho, omega) and of V(rho) over the episode's completed cells."""
        err = self.err if e is None else self.err[e: e + 1]
        with np.errstate(invalid="ignore", divide="ignore"):
            e2 = np.where(err[:, 1] > 0, np.sqrt(err[:, 0] / np.maximum(err[:, 1], 1)) * 100, np.nan)
            e1 = np.where(err[:, 3] > 0, np.sqrt(err[:, 2] / np.maximum(err[:, 3], 1)) * 100, np.nan)
        return (e2, e1) if e is None else (float(e2[0]), float(e1[0]))

    def fd_scatter(self, e: int) -> np.ndarray:
        """(k, 4) rho (veh/m), q (veh/s), v (m/s), omega of the cells completed this episode."""
        r = self.hist_rows[e]
        rows = self.hist[e, :r]
        return rows[self.hist_ok[e, :r]]

    def speed_history(self, e: int) -> np.ndarray:
        """(rows, n_cells) cell speeds of this episode's completed rows (NaN where empty)."""
        r, nc = self.hist_rows[e], self.n_cells[e]
        v = self.hist[e, :r, :nc, 2].copy()
        v[~self.hist_ok[e, :r, :nc]] = np.nan
        return v

    def fd_scatter_padded(self, e: int) -> tuple[np.ndarray, int]:
        """The FD scatter in a fixed (rows_max x n_x_max, 4) array: its k rows, then zeros."""
        pts = self.fd_scatter(e)
        out = np.zeros((self.rows_max * self.nx_max, 4))
        out[: len(pts)] = pts
        return out, len(pts)

    def info(self, e: int) -> dict:
        """The full per-step info dict of env ``e`` (documented in the env). Arrays have fixed
        shapes and hold no NaN (Gymnasium's checker compares infos with ==): cell rows are
        padded with zeros beyond the ring's cells, ``cell_valid`` marks the cells vehicles
        visited, ``fd_scatter`` has ``fd_scatter_count`` rows then zeros, and ``recon_error``
        is 0 until ``recon_cells`` > 0 cells have been scored."""
        e2, e1 = self.recon_error(e)
        scatter, count = self.fd_scatter_padded(e)
        n_scored = int(self.err[e, 1])
        return {
            "omega": self.row_om[e].copy(), "density_vpm": self.row_rho[e].copy(), "flow_vps": self.row_q[e].copy(),
            "speed_mps": self.row_v[e].copy(), "cell_valid": self.row_ok[e].copy(), "n_cells": int(self.n_cells[e]),
            "fd_scatter": scatter, "fd_scatter_count": count,
            "recon_error": e2 if n_scored else 0.0, "recon_error_1d": e1 if n_scored else 0.0, "recon_cells": n_scored,
            "rewards": dict(zip(REWARD_TERMS, self.terms[e].tolist())),
            "collision": bool(self.terminated[e]), "min_gap_m": float(self.buf.min_gap_m[e]),
            "mean_speed_mps": float(self.step_distance[e] / (self.N * self.dt)),
            "speed_std_mps": float(self.speed[e].std()), "ring_length_m": float(self.ring[e]),
            "num_avs": int(self.n_avs[e]), "nan_actions": int(self.ep.nan_actions[e]),
        }

    def episode_summary(self, e: int) -> dict:
        ep = self.ep
        n = max(ep.steps[e], 1)
        e2, e1 = self.recon_error(e)
        return {"steps": int(ep.steps[e]), "mean_speed_mps": float(ep.speed_sum[e] / n),
                "speed_std_mps": float(ep.speed_std_sum[e] / n), "min_gap_m": float(ep.min_gap[e]),
                "mean_abs_accel_mps2": float(ep.abs_accel_sum[e] / n), "mean_abs_jerk_mps3": float(ep.abs_jerk_sum[e] / n),
                "collision": bool(self.terminated[e]), "recon_error": e2, "recon_error_1d": e1,
                "ring_length_m": float(self.ring[e])}
