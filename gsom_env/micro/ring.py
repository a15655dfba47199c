"""Batched single-lane ring-road simulator: OVM human drivers plus externally controlled vehicles.

State arrays have shape (E, N) = (num_envs, num_vehicles), float64:
``position_m`` (unwrapped, m), ``speed_mps``, ``accel_mps2``. Vehicle k follows vehicle
k + 1 (mod N): indices increase in the driving direction and the last vehicle follows the
first across the wrap-around, so its gap is ``x[0] + L - x[N-1] - l[0]``. Ring length L is
per env, shape (E,).

One step (explicit, dt fixed):

1. gaps s_k = x_{k+1} - x_k - l_{k+1} (wrap-around for the last vehicle);
2. a_k = OVM acceleration (DESIGN 2.1) plus optional additive noise for human drivers, or the
   given external acceleration for controlled vehicles; then clipped to
   [accel_min_mps2, accel_max_mps2];
3. ballistic integration with speed kept >= 0: v' = v + a dt, x' = x + (v + v') dt / 2; if
   v' < 0 the vehicle stops inside the step at x + v^2 / (2 |a|) and v' = 0 (the stored
   acceleration is then the effective one, -v / dt);
4. gaps after the move; an env with any gap < 0 has collided. Collisions are reported
   (``collided``, ``min_gap_m``), never corrected.

The hot loop is one compiled pass over envs and vehicles (numba); the readable reference it must
match lives in ``tests/micro/reference.py``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from .noise import normal_draw
from .ovm import OVMParams, ovm_accel_scalar
from .safety import safe_speed_scalar

__all__ = [
    "RingState",
    "StepReport",
    "ring_gaps",
    "ring_step",
    "simulate",
    "RingBuffers",
    "advance_vehicle",
    "RingArrays",
    "DriverArrays",
    "step_ring_block",
    "driver_arrays",
]


@dataclass(frozen=True)
class RingState:
    """Vehicle states, each (E, N) float64. ``position_m`` is unwrapped (never taken mod L)."""

    position_m: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray

    def copy(self) -> RingState:
        return RingState(self.position_m.copy(), self.speed_mps.copy(), self.accel_mps2.copy())


@dataclass(frozen=True)
class StepReport:
    """Per-env outcome of a step: ``collided`` (E,) bool, ``min_gap_m`` (E,) after the move."""

    collided: np.ndarray
    min_gap_m: np.ndarray


def ring_gaps(position_m: np.ndarray, length_m: np.ndarray, ring_length_m: np.ndarray) -> np.ndarray:
    """Net gap of every vehicle to its leader (m), shape (E, N); numpy, for checks and resets."""
    position_m = np.atleast_2d(position_m)
    lead = np.roll(position_m, -1, axis=-1)
    lead[..., -1] += np.asarray(ring_length_m, dtype=np.float64).reshape(-1)
    return lead - position_m - np.roll(np.broadcast_to(length_m, position_m.shape), -1, axis=-1)


# Floating-point flags for the hot loops: contraction to FMA, reciprocal and reassociation are
# allowed (results differ from the reference by round-off only); no-NaN / no-inf are NOT assumed,
# because acceleration bounds may be +-inf and bad inputs must stay visible.
_FASTMATH = {"contract", "arcp", "reassoc", "nsz", "afn"}


@njit(inline="always", fastmath=_FASTMATH, error_model="numpy")
def advance_vehicle(
    x, v, xl, vl, leader_len, s0, inv_tg, vf, inv_tau, beta, noise, ext, ctrl, amin, amax, dt, use_noise, use_ctrl
):  # pragma: no cover - compiled
    """One vehicle's step; returns (x', v', a_effective). Branch-free so the env loop vectorises."""
    a = ovm_accel_scalar(xl - x - leader_len, v, vl, s0, inv_tg, vf, inv_tau, beta)
    if use_noise:
        a += noise
    if use_ctrl:
        a = ext if ctrl else a
    a = min(max(a, amin), amax)
    vn = v + a * dt
    stop = vn < 0.0
    d_stop = (v * v) / (-2.0 * a) if a < 0.0 else 0.0
    xn = x + (d_stop if stop else 0.5 * (v + vn) * dt)
    an = (-v / dt) if stop else a
    return xn, (0.0 if stop else vn), an


class RingArrays(NamedTuple):
    """Batched ring state: (E, N) arrays in Fortran order (column k of every env contiguous, the
    ring step's inner loop) plus per-env values (E,). ``gap_m[e, k]`` is vehicle k's gap to its
    leader after the last step; ``lead_x`` / ``lead_v`` are scratch (vehicle 0's old state)."""

    position_m: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    gap_m: np.ndarray
    ring_length_m: np.ndarray
    min_gap_m: np.ndarray
    lead_x: np.ndarray
    lead_v: np.ndarray
    scratch_cap: np.ndarray
    scratch_noise: np.ndarray


class DriverArrays(NamedTuple):
    """Per-vehicle OVM parameters as the kernels use them ((E, N) Fortran order; reciprocals of
    tau and T precomputed), the std of each human's acceleration noise and each env's noise key (E,)."""

    inv_tau: np.ndarray
    beta: np.ndarray
    s0_m: np.ndarray
    inv_time_gap: np.ndarray
    v_free_mps: np.ndarray
    length_m: np.ndarray
    noise_std_mps2: np.ndarray
    noise_key: np.ndarray


def driver_arrays(params: OVMParams, noise_std_mps2=0.0, noise_key=None) -> DriverArrays:
    """:class:`DriverArrays` of (E, N) parameters (copies, Fortran order)."""
    shape = params.shape
    c = lambda a: np.asfortranarray(np.broadcast_to(np.asarray(a, dtype=np.float64), shape)).copy(order="F")  # noqa: E731
    key = np.zeros(shape[0], dtype=np.uint64) if noise_key is None else np.asarray(noise_key, dtype=np.uint64)
    return DriverArrays(
        c(1.0 / params.tau_s),
        c(params.beta_per_s),
        c(params.s0_m),
        c(1.0 / params.time_gap_s),
        c(params.v_free_mps),
        c(params.length_m),
        c(noise_std_mps2),
        key.copy(),
    )


@njit(fastmath=_FASTMATH, error_model="numpy", cache=True)
def step_ring_block(
    ids,
    lo,
    hi,
    use_ids,
    r,
    d,
    ext,
    controlled,
    use_ctrl,
    noise_mode,
    noise,
    episode,
    clock,
    amin,
    amax,
    dt,
    human_min_gap,
    live,
):  # pragma: no cover - compiled
    """One step of envs ``ids[lo:hi]`` (or of envs lo..hi-1 when not ``use_ids``): the ring step of
    the module doc, column by column (vehicle k of every env, then k + 1), so the inner loop runs
    over envs on contiguous memory with (E, N) arrays in Fortran order. Vehicle k reads its
    leader k + 1 before that one moves; the last vehicle reads vehicle 0's saved old state.

    Noise: ``noise_mode`` 1 the given (E, N) array ``noise`` (all zeros for none), 2 counter-based
    per env (``d.noise_std_mps2`` x :func:`gsom_env.micro.noise.normal_draw` of the env's key,
    episode and clock: batch-independent). ``human_min_gap`` >= 0 gives the humans an emergency brake: their
    acceleration is capped by the safe-velocity law of :mod:`gsom_env.micro.safety` (both vehicles
    braking at up to -amin); the cap is at least amax wherever the largest acceleration is safe, so
    it binds only where OVM's own braking would not suffice. A negative value is pure OVM. Envs
    with ``live[e]`` False keep their state. Fills ``r.gap_m`` and ``r.min_gap_m``.

    The noise and the brake's cap are computed in passes of their own (``r.scratch_noise``,
    ``r.scratch_cap``), so the update loop has no data-dependent branch and vectorises; without the
    brake, ``r.scratch_cap`` must hold ``amax`` (the caller fills it once)."""
    pos, speed, accel, gap, ring = r.position_m, r.speed_mps, r.accel_mps2, r.gap_m, r.ring_length_m
    lead_x, lead_v, min_gap, cap, nzs = r.lead_x, r.lead_v, r.min_gap_m, r.scratch_cap, r.scratch_noise
    length, s0, inv_tg, vf, inv_tau, beta = d.length_m, d.s0_m, d.inv_time_gap, d.v_free_mps, d.inv_tau, d.beta
    noise_std, keys = d.noise_std_mps2, d.noise_key
    n = pos.shape[1]
    guard = human_min_gap >= 0.0
    src = noise if noise_mode == 1 else nzs
    b = -amin
    m = hi - lo
    for t in range(m):
        e = ids[lo + t] if use_ids else lo + t
        lead_x[e] = pos[e, 0] + ring[e]
        lead_v[e] = speed[e, 0]
    # the update loops load the noise and the cap unconditionally (a load behind a flag would keep
    # them from vectorising): mode 2 fills the noise scratch, the brake fills the cap
    if noise_mode == 2:
        for k in range(n):
            for t in range(m):
                e = ids[lo + t] if use_ids else lo + t
                std = noise_std[e, k]
                nzs[e, k] = std * normal_draw(keys[e], episode[e], clock[e], k) if std > 0.0 else 0.0
    if guard:
        for k in range(n):
            for t in range(m):
                e = ids[lo + t] if use_ids else lo + t
                if k < n - 1:
                    g = pos[e, k + 1] - pos[e, k] - length[e, k + 1]
                    vl = speed[e, k + 1]
                else:
                    g = lead_x[e] - pos[e, k] - length[e, 0]
                    vl = lead_v[e]
                v = speed[e, k]
                us = safe_speed_scalar(g, v, vl, b, b, human_min_gap, dt, np.inf)
                c = max(min(amax, (us - v) / dt), amin)
                cap[e, k] = amax if (use_ctrl and controlled[e, k]) else c
    if not use_ids:  # the common case, written out with plain ranges so the inner loop vectorises
        for k in range(n - 1):
            for e in range(lo, hi):
                x = pos[e, k]
                v = speed[e, k]
                xn, vn, an = advance_vehicle(
                    x,
                    v,
                    pos[e, k + 1],
                    speed[e, k + 1],
                    length[e, k + 1],
                    s0[e, k],
                    inv_tg[e, k],
                    vf[e, k],
                    inv_tau[e, k],
                    beta[e, k],
                    src[e, k],
                    ext[e, k],
                    controlled[e, k],
                    amin,
                    cap[e, k],
                    dt,
                    True,
                    use_ctrl,
                )
                keep = not live[e]
                pos[e, k] = x if keep else xn
                speed[e, k] = v if keep else vn
                accel[e, k] = accel[e, k] if keep else an
        k = n - 1
        for e in range(lo, hi):
            x = pos[e, k]
            v = speed[e, k]
            xn, vn, an = advance_vehicle(
                x,
                v,
                lead_x[e],
                lead_v[e],
                length[e, 0],
                s0[e, k],
                inv_tg[e, k],
                vf[e, k],
                inv_tau[e, k],
                beta[e, k],
                src[e, k],
                ext[e, k],
                controlled[e, k],
                amin,
                cap[e, k],
                dt,
                True,
                use_ctrl,
            )
            keep = not live[e]
            pos[e, k] = x if keep else xn
            speed[e, k] = v if keep else vn
            accel[e, k] = accel[e, k] if keep else an
        for e in range(lo, hi):
            g = pos[e, 0] + ring[e] - pos[e, n - 1] - length[e, 0]
            gap[e, n - 1] = g
            min_gap[e] = g
        for k in range(n - 1):
            for e in range(lo, hi):
                g = pos[e, k + 1] - pos[e, k] - length[e, k + 1]
                gap[e, k] = g
                min_gap[e] = min(min_gap[e], g)
        return
    for k in range(n):
        last = k == n - 1
        for t in range(m):
            e = ids[lo + t]
            x = pos[e, k]
            v = speed[e, k]
            if last:
                xl = lead_x[e]
                vl = lead_v[e]
                ll = length[e, 0]
            else:
                xl = pos[e, k + 1]
                vl = speed[e, k + 1]
                ll = length[e, k + 1]
            xn, vn, an = advance_vehicle(
                x,
                v,
                xl,
                vl,
                ll,
                s0[e, k],
                inv_tg[e, k],
                vf[e, k],
                inv_tau[e, k],
                beta[e, k],
                src[e, k],
                ext[e, k],
                controlled[e, k],
                amin,
                cap[e, k],
                dt,
                True,
                use_ctrl,
            )
            keep = not live[e]  # selects, not branches: the loop stays vectorisable
            pos[e, k] = x if keep else xn
            speed[e, k] = v if keep else vn
            accel[e, k] = accel[e, k] if keep else an
    for t in range(m):
        e = ids[lo + t]
        g = pos[e, 0] + ring[e] - pos[e, n - 1] - length[e, 0]
        gap[e, n - 1] = g
        min_gap[e] = g
    for k in range(n - 1):
        for t in range(m):
            e = ids[lo + t]
            g = pos[e, k + 1] - pos[e, k] - length[e, k + 1]
            gap[e, k] = g
            min_gap[e] = min(min_gap[e], g)


@njit(fastmath=_FASTMATH, error_model="numpy", cache=True)
def _step_kernel(
    pos,
    speed,
    accel,
    gap,
    inv_tau,
    beta,
    s0,
    inv_tg,
    vf,
    length,
    ring,
    controlled,
    ext,
    noise,
    amin,
    amax,
    dt,
    collided,
    min_gap,
    lead_x,
    lead_v,
    use_noise,
    use_ctrl,
    live,
    key,
    dummy,
    cap,
):  # pragma: no cover
    """All envs of the simulator's buffers, one step: :func:`step_ring_block` over every env
    (``live`` all True, ``key`` (1,) uint64, ``dummy`` (1,) int64 and ``cap`` (E, N) scratch from
    the caller)."""
    n_env = pos.shape[0]
    r = RingArrays(pos, speed, accel, gap, ring, min_gap, lead_x, lead_v, cap, noise)
    d = DriverArrays(inv_tau, beta, s0, inv_tg, vf, length, noise, key)
    step_ring_block(
        dummy, 0, n_env, False, r, d, ext, controlled, use_ctrl, 1, noise, dummy, dummy, amin, amax, dt, -1.0, live
    )
    for e in range(n_env):
        collided[e] = min_gap[e] < 0.0


@njit(cache=True)
def _simulate_kernel(
    pos,
    speed,
    accel,
    gap,
    inv_tau,
    beta,
    s0,
    inv_tg,
    vf,
    length,
    ring,
    controlled,
    ext,
    noise,
    amin,
    amax,
    dt,
    n_steps,
    record_every,
    rec_pos,
    rec_speed,
    rec_accel,
    collided,
    min_gap,
    first_collision_step,
    use_noise,
    use_ctrl,
):  # pragma: no cover - compiled
    n_env = pos.shape[0]
    step_collided = np.zeros(n_env, dtype=np.bool_)
    step_min_gap = np.empty(n_env)
    lead_x = np.empty(n_env)
    lead_v = np.empty(n_env)
    live = np.ones(n_env, dtype=np.bool_)
    key = np.zeros(1, dtype=np.uint64)
    dummy = np.zeros(1, dtype=np.int64)
    cap = np.full(pos.shape, amax)
    r = 0
    rec_pos[0] = pos
    rec_speed[0] = speed
    rec_accel[0] = accel
    for step in range(n_steps):
        _step_kernel(
            pos,
            speed,
            accel,
            gap,
            inv_tau,
            beta,
            s0,
            inv_tg,
            vf,
            length,
            ring,
            controlled,
            ext,
            noise[step if noise.shape[0] > 1 else 0],
            amin,
            amax,
            dt,
            step_collided,
            step_min_gap,
            lead_x,
            lead_v,
            use_noise,
            use_ctrl,
            live,
            key,
            dummy,
            cap,
        )
        for e in range(n_env):
            if step_min_gap[e] < min_gap[e]:
                min_gap[e] = step_min_gap[e]
            if step_collided[e] and not collided[e]:
                collided[e] = True
                first_collision_step[e] = step + 1
        if (step + 1) % record_every == 0:
            r += 1
            rec_pos[r] = pos
            rec_speed[r] = speed
            rec_accel[r] = accel


def _fortran(a, dtype=np.float64):
    return np.asfortranarray(a, dtype=dtype)


class RingBuffers:
    """Preallocated arrays for stepping a batch in place (what environments hold).

    Parameters are expanded to (E, N) once and stored column-major (Fortran order), with the
    reciprocals 1/tau and 1/T precomputed, so the kernel streams one contiguous column of all
    envs per vehicle index. State arrays passed to :meth:`step` are fastest in the same order
    (``new_state`` allocates them so). ``controlled``, ``external_accel_mps2`` and ``noise_mps2``
    are read only when ``use_control`` / ``use_noise`` are on (set automatically by the pure
    functions; environments set them once).
    """

    def __init__(
        self, params: OVMParams, ring_length_m, accel_min_mps2: float = -np.inf, accel_max_mps2: float = np.inf
    ):
        if params.tau_s.ndim != 2:
            raise ValueError(f"RingBuffers needs (E, N) parameters, got shape {params.shape}")
        if accel_min_mps2 > 0 or accel_max_mps2 < 0 or accel_min_mps2 >= accel_max_mps2:
            raise ValueError(
                f"acceleration bounds [{accel_min_mps2}, {accel_max_mps2}] m/s^2 must satisfy min <= 0 <= max, min < max"
            )
        self.shape = params.shape
        n_env, n_veh = self.shape
        self.params = params
        self.ring_length_m = np.array(np.broadcast_to(np.asarray(ring_length_m, np.float64), (n_env,)), copy=True)
        self.accel_min_mps2 = float(accel_min_mps2)
        self.accel_max_mps2 = float(accel_max_mps2)
        self.set_params(params)
        self.gap_m = np.zeros(self.shape, order="F")
        self.controlled = np.zeros(self.shape, dtype=np.bool_, order="F")
        self.external_accel_mps2 = np.zeros(self.shape, order="F")
        self.noise_mps2 = np.zeros(self.shape, order="F")
        self.use_control = False
        self.use_noise = False
        self.collided = np.zeros(n_env, dtype=np.bool_)
        self.min_gap_m = np.zeros(n_env)
        self._lead_x = np.empty(n_env)
        self._lead_v = np.empty(n_env)
        self._live = np.ones(n_env, dtype=np.bool_)
        self._key = np.zeros(1, dtype=np.uint64)
        self._dummy = np.zeros(1, dtype=np.int64)
        self._cap = np.full(self.shape, self.accel_max_mps2, order="F")

    def set_params(self, params: OVMParams, envs=None) -> None:
        """(Re)load parameters, for all envs or only ``envs`` (an index or mask), e.g. at reset."""
        if envs is None:
            self.params = params
            self.inv_tau = _fortran(1.0 / params.tau_s)
            self.beta = _fortran(params.beta_per_s)
            self.s0 = _fortran(params.s0_m)
            self.inv_tg = _fortran(1.0 / params.time_gap_s)
            self.vf = _fortran(params.v_free_mps)
            self.length = _fortran(params.length_m)
            return
        for f in ("tau_s", "beta_per_s", "s0_m", "time_gap_s", "v_free_mps", "length_m"):
            getattr(self.params, f)[envs] = getattr(params, f)
        self.inv_tau[envs] = 1.0 / params.tau_s
        self.beta[envs] = params.beta_per_s
        self.s0[envs] = params.s0_m
        self.inv_tg[envs] = 1.0 / params.time_gap_s
        self.vf[envs] = params.v_free_mps
        self.length[envs] = params.length_m

    def new_state(self) -> RingState:
        """Zeroed (E, N) state arrays in the kernel's preferred (Fortran) order."""
        return RingState(*(np.zeros(self.shape, order="F") for _ in range(3)))

    def step(self, position_m: np.ndarray, speed_mps: np.ndarray, accel_mps2: np.ndarray, dt_s: float) -> None:
        """Advance the given (E, N) state arrays in place by ``dt_s``; fills gap/collision buffers."""
        _step_kernel(
            position_m,
            speed_mps,
            accel_mps2,
            self.gap_m,
            self.inv_tau,
            self.beta,
            self.s0,
            self.inv_tg,
            self.vf,
            self.length,
            self.ring_length_m,
            self.controlled,
            self.external_accel_mps2,
            self.noise_mps2,
            self.accel_min_mps2,
            self.accel_max_mps2,
            float(dt_s),
            self.collided,
            self.min_gap_m,
            self._lead_x,
            self._lead_v,
            self.use_noise,
            self.use_control,
            self._live,
            self._key,
            self._dummy,
            self._cap,
        )


def _as_batch(a, shape, name, dtype=np.float64):
    a = np.asarray(a, dtype=dtype)
    try:
        return np.ascontiguousarray(np.broadcast_to(a, shape))
    except ValueError:
        raise ValueError(f"{name} has shape {a.shape}, which does not broadcast to the state shape {shape}") from None


def _check_state(state: RingState, params: OVMParams, ring_length_m):
    shape = state.position_m.shape
    if len(shape) != 2:
        raise ValueError(f"RingState arrays must be (num_envs, num_vehicles), got {shape}")
    for name in ("speed_mps", "accel_mps2"):
        if getattr(state, name).shape != shape:
            raise ValueError(f"RingState.{name} has shape {getattr(state, name).shape}, expected {shape}")
    p = params.broadcast(shape) if params.shape != shape else params
    ring = _as_batch(ring_length_m, (shape[0],), "ring_length_m")
    room = ring - p.length_m.sum(axis=1)
    if np.any(room <= 0):
        e = int(np.argmin(room))
        raise ValueError(
            f"ring_length_m[{e}] = {ring[e]} m is not longer than its vehicles' total length "
            f"{p.length_m[e].sum():.2f} m; lengthen the ring or remove vehicles"
        )
    return p, ring


def ring_step(
    state: RingState,
    params: OVMParams,
    ring_length_m,
    dt_s: float,
    *,
    external_accel_mps2=None,
    controlled=None,
    noise_mps2=None,
    accel_min_mps2: float = -np.inf,
    accel_max_mps2: float = np.inf,
) -> tuple[RingState, StepReport]:
    """Pure step: return the next state and the per-env collision report; inputs are not modified.

    Args:
        state: current (E, N) state.
        params: OVM parameters broadcastable to (E, N).
        ring_length_m: ring length per env, scalar or (E,).
        dt_s: time step (s).
        external_accel_mps2: accelerations for controlled vehicles, broadcastable to (E, N).
        controlled: boolean mask (E, N) of vehicles driven by ``external_accel_mps2``
            (default: every vehicle for which an external acceleration is given, i.e. none).
        noise_mps2: additive acceleration noise for human (uncontrolled) drivers, (E, N).
        accel_min_mps2, accel_max_mps2: bounds applied to every vehicle's acceleration.
    """
    if not dt_s > 0:
        raise ValueError(f"dt_s must be > 0, got {dt_s}")
    buf = _prepare(state, params, ring_length_m, controlled, external_accel_mps2, accel_min_mps2, accel_max_mps2)
    if noise_mps2 is not None:
        buf.noise_mps2[:] = _as_batch(noise_mps2, state.position_m.shape, "noise_mps2")
        buf.use_noise = True
    new = RingState(*(_fortran(a).copy(order="F") for a in (state.position_m, state.speed_mps, state.accel_mps2)))
    buf.step(new.position_m, new.speed_mps, new.accel_mps2, dt_s)
    return new, StepReport(buf.collided.copy(), buf.min_gap_m.copy())


def _prepare(state, params, ring_length_m, controlled, external_accel_mps2, accel_min_mps2, accel_max_mps2):
    p, ring = _check_state(state, params, ring_length_m)
    shape = state.position_m.shape
    buf = RingBuffers(p, ring, accel_min_mps2, accel_max_mps2)
    if controlled is not None:
        buf.controlled[:] = _as_batch(controlled, shape, "controlled", np.bool_)
        buf.use_control = bool(buf.controlled.any())
    if external_accel_mps2 is not None:
        ext = _as_batch(external_accel_mps2, shape, "external_accel_mps2")
        if not np.all(np.isfinite(ext[buf.controlled])):
            raise ValueError("external_accel_mps2 contains NaN or inf for a controlled vehicle; give finite values")
        buf.external_accel_mps2[:] = ext
    return buf


@dataclass(frozen=True)
class Simulation:
    """A recorded run: ``time_s`` (R,), and (R, E, N) arrays of the recorded states."""

    time_s: np.ndarray
    position_m: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    ring_length_m: np.ndarray
    params: OVMParams
    collided: np.ndarray
    min_gap_m: np.ndarray
    first_collision_step: np.ndarray

    @property
    def final_state(self) -> RingState:
        return RingState(self.position_m[-1].copy(), self.speed_mps[-1].copy(), self.accel_mps2[-1].copy())


def simulate(
    state: RingState,
    params: OVMParams,
    ring_length_m,
    dt_s: float,
    n_steps: int,
    *,
    record_every: int = 1,
    controlled=None,
    external_accel_mps2=None,
    noise_std_mps2=None,
    seed: int | None = None,
    accel_min_mps2: float = -np.inf,
    accel_max_mps2: float = np.inf,
    t0_s: float = 0.0,
) -> Simulation:
    """Run ``n_steps`` in one compiled loop, recording every ``record_every`` steps.

    Controlled vehicles hold the constant ``external_accel_mps2``; human drivers get Gaussian
    acceleration noise of std ``noise_std_mps2`` (per vehicle, broadcastable) drawn from
    ``numpy.random.default_rng(seed)`` when given.
    """
    if n_steps < 0 or record_every < 1:
        raise ValueError("n_steps must be >= 0 and record_every >= 1")
    if not dt_s > 0:
        raise ValueError(f"dt_s must be > 0, got {dt_s}")
    buf = _prepare(state, params, ring_length_m, controlled, external_accel_mps2, accel_min_mps2, accel_max_mps2)
    shape = state.position_m.shape
    n_env, n_veh = shape
    if noise_std_mps2 is not None:
        std = _as_batch(noise_std_mps2, shape, "noise_std_mps2")
        # drawn as (step, vehicle, env) so each step's slice is column-major like the state
        noise = np.random.default_rng(seed).standard_normal((n_steps, n_veh, n_env)).transpose(0, 2, 1) * std
        buf.use_noise = True
    else:
        noise = buf.noise_mps2[None]  # one zero slice, reused every step
    n_rec = n_steps // record_every + 1
    rec = [np.empty((n_rec,) + shape) for _ in range(3)]
    pos, speed, accel = (_fortran(a).copy(order="F") for a in (state.position_m, state.speed_mps, state.accel_mps2))
    collided = np.zeros(n_env, dtype=np.bool_)
    min_gap = np.full(n_env, np.inf)
    first = np.full(n_env, -1, dtype=np.int64)
    _simulate_kernel(
        pos,
        speed,
        accel,
        buf.gap_m,
        buf.inv_tau,
        buf.beta,
        buf.s0,
        buf.inv_tg,
        buf.vf,
        buf.length,
        buf.ring_length_m,
        buf.controlled,
        buf.external_accel_mps2,
        noise,
        buf.accel_min_mps2,
        buf.accel_max_mps2,
        float(dt_s),
        int(n_steps),
        int(record_every),
        rec[0],
        rec[1],
        rec[2],
        collided,
        min_gap,
        first,
        buf.use_noise,
        buf.use_control,
    )
    time_s = t0_s + np.arange(n_rec) * record_every * dt_s
    return Simulation(time_s, rec[0], rec[1], rec[2], buf.ring_length_m, buf.params, collided, min_gap, first)
