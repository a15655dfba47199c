"""Optimal velocity model (OVM) with per-vehicle parameters (DESIGN 2.1).

    dv/dt    = (V_opt(s) - v) / tau + beta * (v_leader - v)
    V_opt(s) = max(0, min(V_f, (s - s0) / T))

``s`` is the net gap (leader's rear bumper to own front bumper) in m, ``v`` speed in m/s.
Parameters per vehicle: ``tau_s`` (relaxation time, s), ``beta_per_s`` (relative-speed gain,
1/s), ``s0_m`` (jam gap, m), ``time_gap_s`` (T, inverse slope of V_opt, s), ``v_free_mps``
(V_f, m/s) and ``length_m`` (l, m).

Everything here is a pure function over arrays that broadcast against each other, so one call
handles a batch of environments times vehicles, with every vehicle's parameters its own. The law
is written once: the compiled scalar forms (``v_opt_scalar``, ``ovm_accel_scalar``,
``density_speed_scalar``; inlined into every kernel: the ring simulator, the calibration
rollouts, the env's cell attribute) sit next to the numpy forms (``v_opt``, ``ovm_accel``,
``density_speed``) used by controllers, analytic FDs and checks; ``tests/micro/test_ovm.py``
holds them equal.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np
from numba import njit

__all__ = [
    "OVMParams",
    "v_opt",
    "v_opt_scalar",
    "ovm_accel_scalar",
    "density_speed",
    "density_speed_scalar",
    "ring_equilibrium_batch",
    "v_opt_slope",
    "ovm_accel",
    "equilibrium_gap_m",
    "string_stability_margin",
    "ring_low_frequency_growth",
    "ring_equilibrium",
]

_PARAM_FIELDS = ("tau_s", "beta_per_s", "s0_m", "time_gap_s", "v_free_mps", "length_m")


@dataclass(frozen=True)
class OVMParams:
    """Per-vehicle OVM parameters; every field an array of the same shape (usually (E, N)).

    Use :meth:`of` to build from scalars or arrays that broadcast, and :meth:`broadcast` to
    expand to a batch shape. Derived quantities (jam density, critical gap) are properties.
    """

    tau_s: np.ndarray
    beta_per_s: np.ndarray
    s0_m: np.ndarray
    time_gap_s: np.ndarray
    v_free_mps: np.ndarray
    length_m: np.ndarray
    law = 0  # the car-following law code of gsom_env.micro.laws (OVM)

    @classmethod
    def of(cls, *, tau_s, beta_per_s, s0_m, time_gap_s, v_free_mps, length_m=5.0) -> OVMParams:
        arrays = np.broadcast_arrays(
            *(np.asarray(a, dtype=np.float64) for a in (tau_s, beta_per_s, s0_m, time_gap_s, v_free_mps, length_m))
        )
        p = cls(*(np.array(a, dtype=np.float64, order="C") for a in arrays))  # keeps 0-d as 0-d
        p.validate()
        return p

    @property
    def shape(self) -> tuple[int, ...]:
        return self.tau_s.shape

    def validate(self) -> None:
        """Raise ``ValueError`` naming the field for non-finite or out-of-domain values."""
        for name in _PARAM_FIELDS:
            a = getattr(self, name)
            if a.shape != self.tau_s.shape:
                raise ValueError(f"OVMParams.{name} has shape {a.shape}, expected {self.tau_s.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"OVMParams.{name} contains NaN or inf; give finite values")
        if np.any(self.tau_s <= 0):
            raise ValueError("OVMParams.tau_s must be > 0 s (the relaxation time divides the OVM term)")
        if np.any(self.time_gap_s <= 0):
            raise ValueError("OVMParams.time_gap_s must be > 0 s (T is the inverse slope of V_opt)")
        for name in ("beta_per_s", "s0_m", "v_free_mps"):
            if np.any(getattr(self, name) < 0):
                raise ValueError(f"OVMParams.{name} must be >= 0")
        if np.any(self.length_m <= 0):
            raise ValueError("OVMParams.length_m must be > 0 m")

    def broadcast(self, shape: tuple[int, ...]) -> OVMParams:
        """Return a copy with every field broadcast (and made contiguous) to ``shape``."""
        return OVMParams(*(np.ascontiguousarray(np.broadcast_to(getattr(self, f), shape)) for f in _PARAM_FIELDS))

    def take(self, index) -> OVMParams:
        """Select vehicles/envs with numpy indexing on every field."""
        return OVMParams(*(np.ascontiguousarray(getattr(self, f)[index]) for f in _PARAM_FIELDS))

    def with_values(self, **changes) -> OVMParams:
        return replace(self, **{k: np.asarray(v, dtype=np.float64) for k, v in changes.items()})

    def as_dict(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def critical_gap_m(self) -> np.ndarray:
        """Gap above which V_opt saturates at V_f: s0 + V_f T (m)."""
        return self.s0_m + self.v_free_mps * self.time_gap_s


@njit(cache=True, inline="always")
def v_opt_scalar(gap_m, s0_m, inv_time_gap, v_free_mps):  # pragma: no cover - compiled
    """V_opt(s) = min(max((s - s0) / T, 0), V_f) (m/s) for one vehicle; ``inv_time_gap`` = 1 / T."""
    return min(max((gap_m - s0_m) * inv_time_gap, 0.0), v_free_mps)


@njit(cache=True, inline="always")
def ovm_accel_scalar(
    gap_m, speed_mps, leader_speed_mps, s0_m, inv_time_gap, v_free_mps, inv_tau, beta_per_s
):  # pragma: no cover - compiled
    """dv/dt = (V_opt(s) - v) / tau + beta (v_leader - v) (m/s^2) for one vehicle."""
    return (v_opt_scalar(gap_m, s0_m, inv_time_gap, v_free_mps) - speed_mps) * inv_tau + beta_per_s * (
        leader_speed_mps - speed_mps
    )


@njit(cache=True, inline="always")
def density_speed_scalar(rho_vpm, s0_m, inv_time_gap, v_free_mps, length_m):  # pragma: no cover - compiled
    """Uniform-flow speed at density rho: V_opt(1 / rho - l); V_f at rho = 0."""
    if rho_vpm <= 0.0:
        return v_free_mps
    return v_opt_scalar(1.0 / rho_vpm - length_m, s0_m, inv_time_gap, v_free_mps)


def v_opt(gap_m, s0_m, time_gap_s, v_free_mps):
    """Optimal velocity V_opt(s) = max(0, min(V_f, (s - s0) / T)) in m/s."""
    return np.clip((np.asarray(gap_m) - s0_m) / time_gap_s, 0.0, v_free_mps)


def density_speed(rho_vpm, s0_m, time_gap_s, v_free_mps, length_m):
    """Uniform-flow (equilibrium) speed at density rho (veh/m): V_opt(1 / rho - l); V_f at 0."""
    rho = np.asarray(rho_vpm, dtype=np.float64)
    with np.errstate(divide="ignore"):
        gap = np.where(rho > 0, 1.0 / np.where(rho > 0, rho, 1.0) - length_m, np.inf)
    return v_opt(gap, s0_m, time_gap_s, v_free_mps)


def v_opt_slope(gap_m, s0_m, time_gap_s, v_free_mps):
    """dV_opt/ds (1/s): 1/T on the linear branch s0 < s < s0 + V_f T, else 0."""
    gap_m = np.asarray(gap_m)
    linear = (gap_m > s0_m) & (gap_m < s0_m + v_free_mps * time_gap_s)
    return np.where(linear, 1.0 / time_gap_s, 0.0)


def ovm_accel(gap_m, speed_mps, leader_speed_mps, p: OVMParams):
    """OVM acceleration (m/s^2) for arrays broadcasting against the parameter arrays."""
    vo = v_opt(gap_m, p.s0_m, p.time_gap_s, p.v_free_mps)
    return (vo - speed_mps) / p.tau_s + p.beta_per_s * (leader_speed_mps - speed_mps)


def equilibrium_gap_m(speed_mps, p: OVMParams):
    """Gap at which a vehicle is in equilibrium at ``speed_mps`` (< V_f): s0 + T v (m)."""
    speed = np.asarray(speed_mps, dtype=np.float64)
    if np.any(speed >= p.v_free_mps):
        raise ValueError("equilibrium_gap_m: speed_mps must be below v_free_mps (the gap is not unique at V_f)")
    return p.s0_m + p.time_gap_s * np.maximum(speed, 0.0)


def string_stability_margin(gap_m, p: OVMParams):
    """Linear string-stability margin of uniform OVM flow at ``gap_m`` (1/s).

    Uniform flow of identical vehicles is string-unstable when
    ``V_opt'(s) > 1 / (2 tau) + beta`` (DESIGN 2.1). Returns ``V_opt'(s) - 1/(2 tau) - beta``:
    positive means unstable (waves grow), negative means stable.

    >>> p = OVMParams.of(tau_s=1.7, beta_per_s=0.9, s0_m=15, time_gap_s=0.5, v_free_mps=40)
    >>> round(float(string_stability_margin(20.0, p)), 4)   # Appendix C HV at s* = 20 m
    0.8059
    """
    slope = v_opt_slope(gap_m, p.s0_m, p.time_gap_s, p.v_free_mps)
    return slope - 1.0 / (2.0 * p.tau_s) - p.beta_per_s


def ring_low_frequency_growth(gaps_m, p: OVMParams, axis: int = -1):
    """Low-frequency growth rate of a perturbation once around a mixed ring (dimensionless).

    Linearised OVM vehicle k: a = f_s ds + f_dv (v_l - v) - f_v v with f_s = V_opt'(s)/tau,
    f_v = 1/tau, f_dv = beta. Its transfer function from leader to follower speed is
    G_k(s) = (f_dv s + f_s) / (s^2 + (f_dv + f_v) s + f_s), and for small frequency w
    ln |G_k(jw)|^2 = w^2 (2 f_s - f_v^2 - 2 f_dv f_v) / f_s^2 + O(w^4).
    The ring amplifies long waves when the sum over its vehicles of that coefficient is > 0.
    For identical vehicles this is exactly the criterion of :func:`string_stability_margin`.
    A vehicle on a flat branch of V_opt (f_s = 0) has |G(0)| < 1 and damps all long waves: the
    result is then ``-inf``.
    """
    f_s = v_opt_slope(gaps_m, p.s0_m, p.time_gap_s, p.v_free_mps) / p.tau_s
    f_v = 1.0 / p.tau_s
    f_dv = p.beta_per_s
    with np.errstate(divide="ignore", invalid="ignore"):
        coeff = np.where(f_s > 0, (2.0 * f_s - f_v**2 - 2.0 * f_dv * f_v) / np.where(f_s > 0, f_s, 1.0) ** 2, -np.inf)
    return np.sum(coeff, axis=axis)


@njit(cache=True)
def ring_equilibrium_batch(ring_length_m, s0_m, time_gap_s, v_free_mps, length_m, v_star, gaps_m):
    """Uniform-flow equilibrium of E rings at once (see :func:`ring_equilibrium`): fills
    ``v_star`` (E,) and ``gaps_m`` (E, N). Returns the index of the first ring whose vehicles
    do not fit (or -1)."""  # pragma: no cover - compiled
    n_env, n_veh = s0_m.shape
    for e in range(n_env):
        total_len = 0.0
        sum_s0 = 0.0
        sum_t = 0.0
        vf_min = np.inf
        for k in range(n_veh):
            total_len += length_m[e, k]
            sum_s0 += s0_m[e, k]
            sum_t += time_gap_s[e, k]
            vf_min = min(vf_min, v_free_mps[e, k])
        free = ring_length_m[e] - total_len
        if free <= 0.0:
            return e
        v = (free - sum_s0) / sum_t
        if v <= 0.0:
            v_star[e] = 0.0
            for k in range(n_veh):  # jammed: the room shared in proportion to s0
                gaps_m[e, k] = s0_m[e, k] * free / sum_s0 if sum_s0 > 0.0 else free / n_veh
            continue
        v = min(v, vf_min)
        v_star[e] = v
        sum_g = 0.0
        for k in range(n_veh):
            sum_g += s0_m[e, k] + time_gap_s[e, k] * v
        extra = (free - sum_g) / n_veh
        for k in range(n_veh):
            gaps_m[e, k] = s0_m[e, k] + time_gap_s[e, k] * v + extra
    return -1


def ring_equilibrium(ring_length_m: float, p: OVMParams):
    """Uniform-flow equilibrium of a (possibly mixed) single-lane ring.

    All N vehicles share one speed v*, each at its own equilibrium gap s_k = s0_k + T_k v*, and
    sum_k (s_k + l_k) = L, so on the linear branch of V_opt

        v* = (L - sum_k l_k - sum_k s0_k) / sum_k T_k,

    clipped to [0, min_k V_f,k]. If v* hits the slowest V_f the gaps are not unique; the extra
    room is then shared equally. If v* = 0 the ring is jammed and the room is shared in
    proportion to s0 (every gap stays positive). ``p`` holds the vehicles of one ring (1-D
    fields); :func:`ring_equilibrium_batch` is the same for E rings at once.

    Returns ``(v_star_mps, gaps_m)``. Raises ``ValueError`` if the vehicles do not fit.

    >>> p = OVMParams.of(tau_s=1.7, beta_per_s=0.9, s0_m=15, time_gap_s=0.5, v_free_mps=40,
    ...                  length_m=np.full(24, 5.0))
    >>> v, gaps = ring_equilibrium(600.0, p)
    >>> round(v, 6), round(float(gaps[0]), 6)          # s* = 600/24 - 5 = 20 m
    (10.0, 20.0)
    """
    f = [np.atleast_2d(np.asarray(a, dtype=np.float64)) for a in (p.s0_m, p.time_gap_s, p.v_free_mps, p.length_m)]
    f = [np.ascontiguousarray(np.broadcast_to(a, f[3].shape)) for a in f]
    v = np.zeros(1)
    gaps = np.zeros_like(f[3])
    bad = ring_equilibrium_batch(np.array([float(ring_length_m)]), f[0], f[1], f[2], f[3], v, gaps)
    if bad >= 0:
        raise ValueError(
            f"ring_length_m={ring_length_m} is not longer than the vehicles' total length {float(f[3].sum()):.2f} m; "
            "use a longer ring or fewer vehicles"
        )
    return float(v[0]), gaps[0]
