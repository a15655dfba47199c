"""Batched single-lane ring-road simulator: human drivers by a car-following law plus externally
controlled vehicles. One block step serves the simulator (:func:`simulate`, :func:`ring_step`,
:class:`RingBuffers`) and the environments (:mod:`gsom_env.envs.kernel`).

State arrays have shape (E, N) = (num_envs, num_vehicles), float64: ``position_m`` (unwrapped,
m), ``speed_mps``, ``accel_mps2``. Vehicle k follows vehicle k + 1 (mod N): indices increase in
the driving direction and the last vehicle follows the first across the wrap-around, so its gap
is ``x[0] + L - x[N-1] - l[0]``. Ring length L is per env, shape (E,).

One step (explicit, dt fixed):

1. gaps s_k = x_{k+1} - x_k - l_{k+1} (wrap-around for the last vehicle);
2. a_k = the law's acceleration (:mod:`gsom_env.micro.laws`: OVM or IDM) plus optional additive
   noise for human drivers, or the given external acceleration for controlled vehicles; a human's
   acceleration is optionally capped by the safe-velocity law (an emergency brake,
   :mod:`gsom_env.micro.safety`); then clipped to [accel_min_mps2, accel_max_mps2];
3. ballistic integration with speed kept >= 0 (:func:`ballistic_step`): v' = v + a dt,
   x' = x + (v + v') dt / 2; if v' < 0 the vehicle stops inside the step at x + v^2 / (2 |a|) and
   v' = 0 (the stored acceleration is then the effective one, -v / dt);
4. gaps after the move; an env with any gap < 0 has collided. Collisions are reported
   (``collided``, ``min_gap_m``), never corrected.

Layout (:class:`RingArrays`): (E, N) arrays in Fortran order, so column k (vehicle k of every env)
is contiguous and the step's inner loop runs over envs, vectorised. Position, speed and length
carry one ghost column N holding vehicle 0 plus one lap (its old state while the others move,
its new state for the gaps), so every vehicle reads its leader from column k + 1 in one loop.

The step is compiled once per combination of what a configuration uses (law, noise, external
control, emergency brake): those are literal arguments, so a configuration without noise or
without a brake runs a loop without them. The readable reference it must match lives in
``tests/micro/reference.py``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np
from numba import literally, njit

from ..jitopts import NO_REFCOUNT
from .handle import new_ring_handle
from .laws import KERNEL_SLOTS, kernel_params, law_accel, law_of_params
from .noise import normal_draw
from .ovm import OVMParams, ovm_accel_scalar
from .safety import safe_speed_scalar

__all__ = [
    "RingState",
    "StepReport",
    "ring_gaps",
    "ring_step",
    "simulate",
    "Simulation",
    "RingBuffers",
    "ballistic_step",
    "advance_vehicle",
    "RingArrays",
    "DriverArrays",
    "RingStepParams",
    "step_ring_block",
    "new_ring_arrays",
    "driver_arrays",
    "NOISE_NONE",
    "NOISE_GIVEN",
    "NOISE_COUNTER",
]

NOISE_NONE, NOISE_GIVEN, NOISE_COUNTER = 0, 1, 2  # noise modes of the step (module doc of step_ring_block)
# batches of at least this many envs step each column in a call of its own (step_ring_block's
# column_calls): 1.5-2.5x faster at 1024-4096 rings, slower at 64 (each call's fixed cost; measured
# when the inlined loop still took a second pass for the gaps and read the live mask; since then
# the two ran within noise of each other at 256-4096 rings, three alternated pairs)
COLUMN_CALL_MIN_ENVS = 256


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
_TINY_ACCEL = 1e-300  # m/s^2: ballistic_step's divisor bound (below any acceleration that stops a vehicle)


@njit(inline="always", fastmath=_FASTMATH, error_model="numpy")
def ballistic_step(x, v, a, dt):  # pragma: no cover - compiled
    """Ballistic update at constant acceleration ``a`` with speed kept >= 0 (module doc, step 3):
    returns (x', v', a_effective). Branch-free (selects), so loops over it vectorise."""
    vn = v + a * dt
    stop = vn < 0.0
    # v^2 / (-2 a), read only where the vehicle stops (then a < 0, as v >= 0): the divisor is
    # kept below zero instead of a branch on a < 0, which LLVM did not turn into a select
    # inside the env kernel's loop nest (the ring loop then ran scalar)
    d_stop = (v * v) / (-2.0 * min(a, -_TINY_ACCEL))
    xn = x + (d_stop if stop else 0.5 * (v + vn) * dt)
    an = (-v / dt) if stop else a
    return xn, (0.0 if stop else vn), an


@njit(inline="always", fastmath=_FASTMATH, error_model="numpy")
def advance_vehicle(
    x, v, xl, vl, leader_len, s0, inv_tg, vf, inv_tau, beta, noise, ext, ctrl, amin, amax, dt, use_noise, use_ctrl
):  # pragma: no cover - compiled
    """One OVM vehicle's step from scalars (the calibration rollouts' form): (x', v', a_effective)."""
    a = ovm_accel_scalar(xl - x - leader_len, v, vl, s0, inv_tg, vf, inv_tau, beta)
    if use_noise:
        a += noise
    if use_ctrl:
        a = ext if ctrl else a
    return ballistic_step(x, v, min(max(a, amin), amax), dt)


class RingArrays(NamedTuple):
    """Batched ring state (module doc): (E, N) arrays in Fortran order plus per-env values (E,).

    ``position_m`` / ``speed_mps`` are the first N columns of ``position_ext`` / ``speed_ext``
    (column N: the ghost of vehicle 0 one lap ahead). ``gap_m[e, k]`` is vehicle k's gap to its
    leader after the last step, ``min_gap_m`` the smallest per env, ``step_distance_m`` the
    distance all vehicles of the env drove in it, ``position_prev_m`` the positions before it and
    ``capped[e, k]`` whether the emergency brake lowered vehicle k's acceleration in it (steps with a brake);
    ``scratch_accel`` holds the step's accelerations between the two passes of a column (with control and brake)."""

    position_m: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    gap_m: np.ndarray
    position_prev_m: np.ndarray
    position_ext: np.ndarray
    speed_ext: np.ndarray
    ring_length_m: np.ndarray
    min_gap_m: np.ndarray
    step_distance_m: np.ndarray
    scratch_noise: np.ndarray
    capped: np.ndarray
    scratch_accel: np.ndarray


class DriverArrays(NamedTuple):
    """Per-vehicle law parameters as the kernels use them: ``kp`` (N, KERNEL_SLOTS, E) in the law's
    kernel form (:func:`gsom_env.micro.laws.kernel_params`), lengths with the ghost column
    (``length_ext`` (E, N + 1), ``length_m`` its first N columns), the std of each human's
    acceleration noise (E, N) and each env's noise key (E,)."""

    kp: np.ndarray
    length_m: np.ndarray
    length_ext: np.ndarray
    noise_std_mps2: np.ndarray
    noise_key: np.ndarray


class RingStepParams(NamedTuple):
    """The step's scalars: acceleration bounds of every vehicle (m/s^2), time step (s) and the
    humans' emergency-brake gap (m; negative: no brake)."""

    accel_min_mps2: float
    accel_max_mps2: float
    dt_s: float
    human_min_gap_m: float


def new_ring_arrays(E: int, N: int, ring_length_m=0.0) -> RingArrays:
    """Zeroed :class:`RingArrays` for E rings of N vehicles (Fortran order, ghost columns)."""
    f = lambda n=N: np.zeros((E, n), order="F")  # noqa: E731
    pos_ext, speed_ext = f(N + 1), f(N + 1)
    ring = np.array(np.broadcast_to(np.asarray(ring_length_m, np.float64), (E,)), copy=True)
    return RingArrays(
        pos_ext[:, :N],
        speed_ext[:, :N],
        f(),
        f(),
        f(),
        pos_ext,
        speed_ext,
        ring,
        np.zeros(E),
        np.zeros(E),
        f(),
        np.zeros((E, N), dtype=np.bool_, order="F"),
        f(),
    )


def driver_arrays(params, noise_std_mps2=0.0, noise_key=None) -> DriverArrays:
    """:class:`DriverArrays` of (E, N) parameters of any law (copies, Fortran order)."""
    E, N = params.shape
    length_ext = np.zeros((E, N + 1), order="F")
    length_ext[:, :N] = params.length_m
    length_ext[:, N] = length_ext[:, 0]
    key = np.zeros(E, dtype=np.uint64) if noise_key is None else np.asarray(noise_key, dtype=np.uint64)
    noise = np.asfortranarray(np.broadcast_to(np.asarray(noise_std_mps2, dtype=np.float64), (E, N))).copy(order="F")
    return DriverArrays(kernel_params(params), length_ext[:, :N], length_ext, noise, key.copy())


@njit(inline="always", fastmath=_FASTMATH, error_model="numpy")
def _brake_binds(a, g, v, vl, amin, amax, dt, hgap):  # pragma: no cover - compiled
    """Whether the humans' emergency brake lowers acceleration ``a`` (module doc of
    :func:`step_ring_block`): iff min(a, amax) > u' = (u_safe - v) / dt (then a_eff = top =
    max(u', amin) < clip(a, amin, amax)), tested without u_safe's square root: y = v + min(a,
    amax) dt > u_safe = max(b (sqrt(disc) - dt / 2), 0) (0 where disc <= 0) iff y > 0 and
    (disc <= 0 or w^2 > disc), w = y / b + dt / 2, b = -amin (:mod:`gsom_env.micro.safety`)."""
    inv_b = -1.0 / amin
    room = g + vl * vl * (0.5 * inv_b) - hgap - 0.5 * dt * v
    disc = 0.25 * dt * dt + 2.0 * room * inv_b
    y = v + min(a, amax) * dt
    w = y * inv_b + 0.5 * dt
    # bitwise, not `and` / `or`: short-circuit operators are branches, which kept the ring loop
    # from vectorising
    return (a > amin) & (y > 0.0) & ((disc <= 0.0) | (w * w > disc))


@njit(inline="always", fastmath=_FASTMATH, error_model="numpy")
def _vehicle_step(use_ctrl, use_brake, a, x, v, vl, g, ctrl, ext_a, amin, amax, dt, hgap):  # pragma: no cover
    """One vehicle's step from its law's acceleration ``a`` (noise included): the brake test, the
    AV's external acceleration, the bounds and the ballistic step. Returns (x', v', a', capped,
    fix): ``fix`` where the brake binds on a human (the caller keeps its state and steps it with
    :func:`_braked_step` after the column)."""
    cap = False
    if use_brake:
        cap = _brake_binds(a, g, v, vl, amin, amax, dt, hgap)
    fix = cap
    if use_ctrl:
        a = ext_a if ctrl else a
        fix = cap & (not ctrl)
    xn, vn, an = ballistic_step(x, v, min(max(a, amin), amax), dt)
    return xn, vn, an, cap, fix


@njit(inline="always", fastmath=_FASTMATH, error_model="numpy")
def _braked_step(x, v, g, vl, amin, amax, dt, hgap):  # pragma: no cover - compiled
    """A human the brake binds on, stepped at top = clip((u_safe - v) / dt, amin, amax)."""
    b = -amin
    us = safe_speed_scalar(g, v, vl, b, b, hgap, dt, np.inf)
    return ballistic_step(x, v, max(min(amax, (us - v) / dt), amin), dt)


@njit(inline="always", fastmath=_FASTMATH, error_model="numpy")
def _law_at(law, noise_mode, X, V, XL, VL, LL, NZ, kpk, ulo, i):  # pragma: no cover - compiled
    """Vehicle i of a column (:func:`_column_step`): (x, v, leader's v, gap, the law's
    acceleration plus the noise)."""
    x = X[i]
    v = V[i]
    vl = VL[i]
    g = XL[i] - x - LL[i]
    a = law_accel(law, g, v, vl, kpk, ulo + np.uint64(i))
    if noise_mode != NOISE_NONE:
        a += NZ[i]
    return x, v, vl, g, a


@njit(inline="always", fastmath=_FASTMATH, error_model="numpy")
def _store_step(save_prev, keep, x, v, xn, vn, an, X, V, A, PR, DI, i):  # pragma: no cover - compiled
    """Vehicle i's new state (x', v', a'), or its old one where ``keep``, through selects."""
    if save_prev:
        PR[i] = x
    X[i] = x if keep else xn
    V[i] = v if keep else vn
    A[i] = A[i] if keep else an
    DI[i] += 0.0 if keep else xn - x


@njit(inline="always", fastmath=_FASTMATH, error_model="numpy")
def _column_step(
    law, noise_mode, use_ctrl, use_brake, save_prev, all_live,
    X, V, XL, VL, LL, A, PR, NZ, CT, EXT, CAP, AT, kpk, lo, LV, DI, amin, amax, dt, hgap,
):  # fmt: skip  # pragma: no cover - compiled
    """Vehicle k of the envs lo .. lo + m - 1 (one column of :func:`step_ring_block`), from the
    column's contiguous 1-D views (``X`` its positions, ``XL`` its leaders', ..., ``AT`` scratch),
    in place; the flags are literal. The parameters are read from ``kpk = kp[k]`` at the unsigned
    index lo + i (a slice ``kp[k][:, lo:hi]`` has a stride numba does not know: strided loads, no
    vector loop). Every loop here is a vector loop: tests are bitwise (``&``, ``|``; ``and`` and
    ``or`` are branches) and state is written through selects; with both control and brake the
    step takes two passes (the law, the brake test and the AV's external acceleration into
    ``AT``, then the ballistic step), because in one loop LLVM's cost model judged the vector loop
    not worth it and it ran scalar. The humans the brake binds on keep their state in those passes
    and are stepped at top in a last pass (their leader has not moved yet)."""
    ulo = np.uint64(lo)
    m = X.shape[0]
    n_fix = 0
    if use_ctrl and use_brake:
        for i in range(m):
            x, v, vl, g, a = _law_at(law, noise_mode, X, V, XL, VL, LL, NZ, kpk, ulo, i)
            cap = _brake_binds(a, g, v, vl, amin, amax, dt, hgap)
            ct = CT[i]
            CAP[i] = cap
            AT[i] = EXT[i] if ct else a
            n_fix += cap & (not ct)
        for i in range(m):
            x = X[i]
            v = V[i]
            xn, vn, an = ballistic_step(x, v, min(max(AT[i], amin), amax), dt)
            keep = (not (all_live | LV[i])) | (CAP[i] & (not CT[i]))
            _store_step(save_prev, keep, x, v, xn, vn, an, X, V, A, PR, DI, i)
    else:
        for i in range(m):
            x, v, vl, g, a = _law_at(law, noise_mode, X, V, XL, VL, LL, NZ, kpk, ulo, i)
            xn, vn, an, cap, fix = _vehicle_step(
                use_ctrl, use_brake, a, x, v, vl, g, CT[i], EXT[i], amin, amax, dt, hgap
            )
            if use_brake:
                CAP[i] = cap
            keep = (not (all_live | LV[i])) | fix
            n_fix += fix
            _store_step(save_prev, keep, x, v, xn, vn, an, X, V, A, PR, DI, i)
    if use_brake and n_fix > 0:
        for i in range(m):
            if CAP[i] and (all_live or LV[i]) and not (use_ctrl and CT[i]):
                x = X[i]
                xn, vn, an = _braked_step(x, V[i], XL[i] - x - LL[i], VL[i], amin, amax, dt, hgap)
                X[i] = xn
                V[i] = vn
                A[i] = an
                DI[i] += xn - x


@njit(cache=True, fastmath=_FASTMATH, error_model="numpy", **NO_REFCOUNT)
def _step_column(
    law, noise_mode, use_ctrl, use_brake, save_prev, all_live,
    X, V, XL, VL, LL, A, PR, NZ, CT, EXT, CAP, AT, kpk, lo, LV, DI, amin, amax, dt, hgap,
):  # fmt: skip  # pragma: no cover - compiled
    """:func:`_column_step` in a function of its own, compiled for each combination of the literal
    flags. On long columns (the simulator's whole batch) it ran 1.5-2.5x faster than the loop
    inlined into the block step's loop nest; a call costs about half a microsecond more
    (measured), so blocks of 64 envs keep the inlined loop (see COLUMN_CALL_MIN_ENVS for the
    later measurement)."""
    literally(law)
    literally(noise_mode)
    literally(use_ctrl)
    literally(use_brake)
    literally(save_prev)
    literally(all_live)
    _column_step(
        law, noise_mode, use_ctrl, use_brake, save_prev, all_live,
        X, V, XL, VL, LL, A, PR, NZ, CT, EXT, CAP, AT, kpk, lo, LV, DI, amin, amax, dt, hgap,
    )  # fmt: skip


@njit(inline="always", fastmath=_FASTMATH, error_model="numpy")
def _gap_column(X, XL, LL, G, MG):  # pragma: no cover - compiled
    """Gaps G = XL - X - LL of one column (vehicle k of the block's envs, its leader's position
    ``XL`` and length ``LL``) after the step, and the running minimum ``MG`` per env."""
    for i in range(X.shape[0]):
        g = XL[i] - X[i] - LL[i]
        G[i] = g
        MG[i] = min(MG[i], g)


@njit(inline="always", fastmath=_FASTMATH, error_model="numpy")
def step_ring_block(
    law,
    noise_mode,
    use_ctrl,
    use_brake,
    save_prev,
    all_live,
    column_calls,
    lo,
    hi,
    r,
    d,
    ext,
    controlled,
    live,
    episode,
    clock,
    p,
):  # pragma: no cover - compiled
    """One step (module doc) of the envs lo..hi-1 with ``live[e]``, in place (the others keep their
    state: the loop runs over the whole range and selects, so it stays one contiguous vector loop).

    Literal flags (callers pass constants, so each combination compiles its own loop): ``law``
    (:data:`gsom_env.micro.laws.OVM` / ``IDM``); ``noise_mode`` NOISE_NONE, NOISE_GIVEN (the caller
    filled ``r.scratch_noise``) or NOISE_COUNTER (``d.noise_std_mps2`` x the counter-based normal
    of :mod:`gsom_env.micro.noise` of the env's key, ``episode[e]``, ``clock[e]`` and the vehicle:
    batch-independent); ``use_ctrl``: vehicles with ``controlled[e, k]`` take ``ext[e, k]``;
    ``use_brake``: the humans' emergency brake keeping ``p.human_min_gap_m`` behind the leader's
    stopping point (both braking at up to -accel_min; it binds only where the law's own braking
    would not suffice); ``save_prev``: keep the positions before the step in
    ``r.position_prev_m`` (the streaming reconstruction interpolates edge crossings with them);
    ``all_live``: every env of the range steps, ``live`` is not read (the simulator: the vector
    loops then write the new state without reading the old acceleration for a select);
    ``column_calls``: each column is a call of :func:`_step_column` (long ranges: the
    simulator's whole batch) instead of the inlined loop (the env kernel's blocks). Fills ``r.gap_m``, ``r.min_gap_m`` and (live envs) ``r.step_distance_m``.

    Column by column (vehicle k of every env, then k + 1): vehicle k reads its leader k + 1
    before that one moves; the last one reads the ghost column (vehicle 0's old state). The inner
    loop runs over one column's contiguous 1-D views with every scalar in a local (the compiler
    then sees plain vectors and vectorises; 2-D indexing or scalars read through a tuple inside
    the loop measured 2-9x slower). Vehicle k - 1's gap is taken right after column k's step (both
    columns still in cache; a separate pass over the block's positions afterwards re-read them
    from memory on the simulator's long columns), the last vehicle's from the ghost column."""
    pos_x, speed_x, accel, gap, prev = r.position_ext, r.speed_ext, r.accel_mps2, r.gap_m, r.position_prev_m
    ring, min_gap, dist, nz, capped = r.ring_length_m, r.min_gap_m, r.step_distance_m, r.scratch_noise, r.capped
    kp, len_x, noise_std, keys = d.kp, d.length_ext, d.noise_std_mps2, d.noise_key
    amin, amax, dt, hgap = p.accel_min_mps2, p.accel_max_mps2, p.dt_s, p.human_min_gap_m
    n = accel.shape[1]
    m = hi - lo
    # every loop runs i = 0 .. m-1 over views starting at env lo: an index numba can prove
    # non-negative needs no wrap-around select, so the loops vectorise (a loop from lo did not:
    # 1.5-1.8x slower, measured)
    RG, MG, DI, LV = ring[lo:hi], min_gap[lo:hi], dist[lo:hi], live[lo:hi]
    XN, VN, X0, V0 = pos_x[lo:hi, n], speed_x[lo:hi, n], pos_x[lo:hi, 0], speed_x[lo:hi, 0]
    for i in range(m):
        XN[i] = X0[i] + RG[i]
        VN[i] = V0[i]
        DI[i] = 0.0 if (all_live | LV[i]) else DI[i]
        MG[i] = np.inf
    if noise_mode == NOISE_COUNTER:
        for k in range(n):
            NZ, SD = nz[lo:hi, k], noise_std[lo:hi, k]
            for i in range(m):
                e = lo + i
                std = SD[i]
                NZ[i] = std * normal_draw(keys[e], episode[e], clock[e], k) if std > 0.0 and (all_live | LV[i]) else 0.0
    at = r.scratch_accel
    for k in range(n):
        X, V, XL, VL, LL, A, PR, NZ, CT, EXT, CAP, AT = (
            pos_x[lo:hi, k], speed_x[lo:hi, k], pos_x[lo:hi, k + 1], speed_x[lo:hi, k + 1], len_x[lo:hi, k + 1],
            accel[lo:hi, k], prev[lo:hi, k], nz[lo:hi, k], controlled[lo:hi, k], ext[lo:hi, k], capped[lo:hi, k],
            at[lo:hi, k],
        )  # fmt: skip
        if column_calls:
            _step_column(
                law, noise_mode, use_ctrl, use_brake, save_prev, all_live,
                X, V, XL, VL, LL, A, PR, NZ, CT, EXT, CAP, AT, kp[k], lo, LV, DI, amin, amax, dt, hgap,
            )  # fmt: skip
        else:
            _column_step(
                law, noise_mode, use_ctrl, use_brake, save_prev, all_live,
                X, V, XL, VL, LL, A, PR, NZ, CT, EXT, CAP, AT, kp[k], lo, LV, DI, amin, amax, dt, hgap,
            )  # fmt: skip
        if k > 0:  # vehicle k - 1's gap after the step: both it and its leader k have moved
            _gap_column(pos_x[lo:hi, k - 1], X, len_x[lo:hi, k], gap[lo:hi, k - 1], MG)
    for i in range(m):
        XN[i] = X0[i] + RG[i]
        VN[i] = V0[i]
    _gap_column(pos_x[lo:hi, n - 1], XN, len_x[lo:hi, n], gap[lo:hi, n - 1], MG)


@functools.cache
def ring_kernels(law: int, noise_mode: int, use_ctrl: bool, use_brake: bool, every_env: bool = False):
    """The simulator's compiled loops for one combination of the step's flags (module doc): numba
    freezes the closure's constants, so each combination is its own loop without the others' work
    (compiled once, cached on disk). Returns ``(step_all, simulate_loop)``; ``step_all(r, d, ext,
    controlled, live, clock, p)`` steps the envs with ``live[e]`` or, with ``every_env``, every
    env (``live`` unread: :class:`RingBuffers`); ``simulate_loop`` steps every env."""

    @njit(cache=True, fastmath=_FASTMATH, error_model="numpy", **NO_REFCOUNT)
    def step_all(r, d, ext, controlled, live, clock, p):  # pragma: no cover - compiled
        n_env = r.position_m.shape[0]
        if n_env >= COLUMN_CALL_MIN_ENVS:
            step_ring_block(
                law, noise_mode, use_ctrl, use_brake, False, every_env, True, 0, n_env, r, d, ext, controlled, live,
                clock, clock, p,
            )  # fmt: skip
        else:
            step_ring_block(
                law, noise_mode, use_ctrl, use_brake, False, every_env, False, 0, n_env, r, d, ext, controlled, live,
                clock, clock, p,
            )  # fmt: skip

    @njit(cache=True, fastmath=_FASTMATH, error_model="numpy")
    def simulate_loop(r, d, ext, controlled, p, n_steps, record_every, noise, rec, collided, min_gap, first):
        # pragma: no cover - compiled
        n_env = r.position_m.shape[0]
        live = np.ones(n_env, dtype=np.bool_)
        clock = np.zeros(n_env, dtype=np.int64)
        rec[0][0] = r.position_m
        rec[1][0] = r.speed_mps
        rec[2][0] = r.accel_mps2
        k = 0
        for step in range(n_steps):
            if noise_mode == NOISE_GIVEN:
                r.scratch_noise[:, :] = noise[step]
            if n_env >= COLUMN_CALL_MIN_ENVS:
                step_ring_block(
                    law, noise_mode, use_ctrl, use_brake, False, True, True, 0, n_env, r, d, ext, controlled, live, clock,
                    clock, p,
                )  # fmt: skip
            else:
                step_ring_block(
                    law, noise_mode, use_ctrl, use_brake, False, True, False, 0, n_env, r, d, ext, controlled, live, clock,
                    clock, p,
                )  # fmt: skip
            for e in range(n_env):
                g = r.min_gap_m[e]
                if g < min_gap[e]:
                    min_gap[e] = g
                if g < 0.0 and not collided[e]:
                    collided[e] = True
                    first[e] = step + 1
            if (step + 1) % record_every == 0:
                k += 1
                rec[0][k] = r.position_m
                rec[1][k] = r.speed_mps
                rec[2][k] = r.accel_mps2

    return step_all, simulate_loop


@functools.cache
def ring_handle_step(law: int, noise_mode: int, use_ctrl: bool, use_brake: bool):
    """``step(h)``: ``ring_kernels``' ``step_all`` (every env) of the arrays of a
    :class:`~gsom_env.micro.handle.RingHandle`, then ``h.collided`` = min_gap_m < 0 per env; one
    pointer to unbox per call from Python instead of every array (:mod:`gsom_env.micro.handle`)."""
    step_all, _ = ring_kernels(law, noise_mode, use_ctrl, use_brake, True)

    @njit(cache=True)
    def step(h):  # pragma: no cover - compiled
        r = h.ring
        step_all(r, h.drivers, h.ext, h.controlled, h.live, h.clock, h.params)
        min_gap, collided = r.min_gap_m, h.collided
        for e in range(collided.size):
            collided[e] = min_gap[e] < 0.0

    return step


class RingBuffers:
    """Preallocated arrays for stepping a batch in place (the simulator's state holder).

    Parameters (any law) are expanded to (E, N) once in kernel form; state arrays passed to
    :meth:`step` are copied into the buffers' Fortran-ordered state and back.
    ``controlled``, ``external_accel_mps2`` and ``noise_mps2`` are read only when
    ``use_control`` / ``use_noise`` are on (set by the pure functions).
    """

    def __init__(self, params, ring_length_m, accel_min_mps2: float = -np.inf, accel_max_mps2: float = np.inf):
        if len(params.shape) != 2:
            raise ValueError(f"RingBuffers needs (E, N) parameters, got shape {params.shape}")
        if accel_min_mps2 > 0 or accel_max_mps2 < 0 or accel_min_mps2 >= accel_max_mps2:
            raise ValueError(
                f"acceleration bounds [{accel_min_mps2}, {accel_max_mps2}] m/s^2 must satisfy min <= 0 <= max, min < max"
            )
        self.shape = params.shape
        n_env, n_veh = self.shape
        self.params = params
        self.law = law_of_params(params)
        self.arrays = new_ring_arrays(n_env, n_veh, ring_length_m)
        self.ring_length_m = self.arrays.ring_length_m
        self.step_params = RingStepParams(float(accel_min_mps2), float(accel_max_mps2), 0.1, -1.0)
        self.accel_min_mps2 = float(accel_min_mps2)
        self.accel_max_mps2 = float(accel_max_mps2)
        self.drivers = driver_arrays(params)
        self.controlled = np.zeros(self.shape, dtype=np.bool_, order="F")
        self.external_accel_mps2 = np.zeros(self.shape, order="F")
        self.noise_mps2 = self.arrays.scratch_noise
        self.use_control = False
        self.use_noise = False
        self.collided = np.zeros(n_env, dtype=np.bool_)
        self.min_gap_m = self.arrays.min_gap_m
        self.gap_m = self.arrays.gap_m
        self._live = np.ones(n_env, dtype=np.bool_)
        self._clock = np.zeros(n_env, dtype=np.int64)
        self._compiled = None  # (compiled step, handle): see _compiled_step

    def new_state(self) -> RingState:
        """The buffers' own (E, N) state arrays (Fortran order): :meth:`step` on them copies nothing."""
        r = self.arrays
        return RingState(r.position_m, r.speed_mps, r.accel_mps2)

    def __setattr__(self, name, value):
        # any attribute given a new object (an array, the flags, the step's scalars) drops the
        # compiled step's handle, which holds the objects it was built from (_compiled_step)
        object.__setattr__(self, name, value)
        if name != "_compiled":
            object.__setattr__(self, "_compiled", None)

    def _compiled_step(self):
        """(the compiled step, its handle): the handle (:mod:`gsom_env.micro.handle`) of the
        buffers' current objects and the step resolved once for its numba type, both kept until
        an attribute is assigned (:meth:`__setattr__`; arrays written in place keep them). A call
        then unboxes one pointer and skips numba's per-call type dispatch (one ring: 2.5-2.6
        against 0.9 µs per step, measured). ``Dispatcher.compile`` returns the same compiled
        function the dispatcher would call (it loads the disk cache or compiles)."""
        hit = self._compiled
        if hit is not None:
            return hit
        key = (self.law.code, NOISE_GIVEN if self.use_noise else NOISE_NONE, self.use_control, False)
        handle = new_ring_handle(
            self.arrays,
            self.drivers,
            self.external_accel_mps2,
            self.controlled,
            self._live,
            self._clock,
            self.step_params,
            self.collided,
        )
        hit = (ring_handle_step(*key).compile((numba.typeof(handle),)), handle)
        self._compiled = hit
        return hit

    def step(self, position_m: np.ndarray, speed_mps: np.ndarray, accel_mps2: np.ndarray, dt_s: float) -> None:
        """Advance the given (E, N) state arrays in place by ``dt_s``; fills gap/collision buffers."""
        r = self.arrays
        own = position_m is r.position_m
        if not own:
            r.position_m[:] = position_m
            r.speed_mps[:] = speed_mps
            r.accel_mps2[:] = accel_mps2
        if self.step_params.dt_s != dt_s:
            self.step_params = self.step_params._replace(dt_s=float(dt_s))
        fn, handle = self._compiled_step()
        fn(handle)  # fills collided (min_gap_m < 0)
        if not own:
            position_m[:] = r.position_m
            speed_mps[:] = r.speed_mps
            accel_mps2[:] = r.accel_mps2


def _as_batch(a, shape, name, dtype=np.float64):
    a = np.asarray(a, dtype=dtype)
    try:
        return np.ascontiguousarray(np.broadcast_to(a, shape))
    except ValueError:
        raise ValueError(f"{name} has shape {a.shape}, which does not broadcast to the state shape {shape}") from None


def _check_state(state: RingState, params, ring_length_m):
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
    params,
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
        params: law parameters (:class:`~gsom_env.micro.ovm.OVMParams` or
            :class:`~gsom_env.micro.laws.IDMParams`) broadcastable to (E, N).
        ring_length_m: ring length per env, scalar or (E,).
        dt_s: time step (s).
        external_accel_mps2: accelerations for controlled vehicles, broadcastable to (E, N).
        controlled: boolean mask (E, N) of vehicles driven by ``external_accel_mps2``
            (default: none).
        noise_mps2: additive acceleration noise for human (uncontrolled) drivers, (E, N).
        accel_min_mps2, accel_max_mps2: bounds applied to every vehicle's acceleration.
    """
    if not dt_s > 0:
        raise ValueError(f"dt_s must be > 0, got {dt_s}")
    buf = _prepare(state, params, ring_length_m, controlled, external_accel_mps2, accel_min_mps2, accel_max_mps2)
    if noise_mps2 is not None:
        buf.noise_mps2[:] = _as_batch(noise_mps2, state.position_m.shape, "noise_mps2")
        buf.use_noise = True
    new = RingState(
        *(np.array(a, dtype=np.float64, order="F") for a in (state.position_m, state.speed_mps, state.accel_mps2))
    )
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
    params,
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
    """Run ``n_steps`` in one compiled loop (the block step of the envs), recording every ``record_every`` steps.

    ``params``: any law's parameters (OVM or IDM). Controlled vehicles hold the constant
    ``external_accel_mps2``; human drivers get Gaussian acceleration noise of std
    ``noise_std_mps2`` (per vehicle, broadcastable) drawn from ``numpy.random.default_rng(seed)``
    when given.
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
        mode = NOISE_GIVEN
    else:
        noise = np.zeros((1, n_env, n_veh))
        mode = NOISE_NONE
    n_rec = n_steps // record_every + 1
    rec = tuple(np.empty((n_rec,) + shape) for _ in range(3))
    r = buf.arrays
    r.position_m[:] = state.position_m
    r.speed_mps[:] = state.speed_mps
    r.accel_mps2[:] = state.accel_mps2
    collided = np.zeros(n_env, dtype=np.bool_)
    min_gap = np.full(n_env, np.inf)
    first = np.full(n_env, -1, dtype=np.int64)
    _, simulate_loop = ring_kernels(buf.law.code, mode, buf.use_control, False)
    simulate_loop(
        r,
        buf.drivers,
        buf.external_accel_mps2,
        buf.controlled,
        buf.step_params._replace(dt_s=float(dt_s)),
        int(n_steps),
        int(record_every),
        noise,
        rec,
        collided,
        min_gap,
        first,
    )
    time_s = t0_s + np.arange(n_rec) * record_every * dt_s
    return Simulation(time_s, rec[0], rec[1], rec[2], buf.ring_length_m, buf.params, collided, min_gap, first)


_ = KERNEL_SLOTS  # (the kernel parameter layout: gsom_env.micro.laws)
