"""Car-following laws behind one seam: a law is a code, its parameter fields and shared functions.

The ring step, the calibration rollouts, the streaming cell attribute, the ring equilibrium and
the analytic fundamental diagram call a law through this module, never its formula. Two laws:

**OVM** (``"ovm"``, code :data:`OVM`; DESIGN 2.1), parameters ``tau_s``, ``beta_per_s``, ``s0_m``,
``time_gap_s``, ``v_free_mps``::

    dv/dt = (V_opt(s) - v) / tau + beta (v_l - v),    V_opt(s) = min(max((s - s0) / T, 0), V_f)

equilibrium speed at gap s: V_e(s) = V_opt(s); equilibrium gap at speed v < V_f: s0 + T v.

**IDM** (``"idm"``, code :data:`IDM`; Treiber, Hennecke & Helbing 2000, as Flow's
``IDMController``), parameters ``v_free_mps`` (v0), ``time_gap_s`` (T), ``s0_m``, ``a_mps2``,
``b_mps2``, ``delta``::

    dv/dt = a (1 - (v / v0)^delta - (s* / s)^2),   s* = s0 + max(0, v T + v (v - v_l) / (2 sqrt(a b)))

equilibrium gap at speed v < v0: s_e(v) = (s0 + v T) / sqrt(1 - (v / v0)^delta) (increasing in v);
equilibrium speed at gap s: the root of s_e(v) = s (0 for s <= s0), found by bisection to round-off.
The gap s is clamped below at 1 mm in the acceleration (as Flow does), so a touching pair brakes
hard instead of dividing by zero.

Kernel form: a law's parameters of every vehicle are one (N, P, E) float64 array ``kp``, C order
(:func:`kernel_params`): ``kp[k]`` is vehicle k's (P, E) block and ``kp[k, p]`` one contiguous
vector over the envs (the ring step's inner loop), holding the fields in the law's order followed
by derived values the step uses (reciprocals). Compiled functions take ``kpk = kp[k]`` and the env
index e.
The slot of every value has a name (:data:`OVM_SLOTS`, :data:`IDM_SLOTS`; module constants such
as ``OVM_INV_TAU`` that numba freezes at compile time). Compiled functions take the law code as
their first argument: a kernel called with a literal code (``numba.literally``) compiles the one
branch it uses.

The compiled functions are left to LLVM to inline (numba's own IR inlining of them kept the ring
step's loop from vectorising: 1.6x slower, measured), so a literal law code folds their branch.

``tests/micro/test_law_seam.py`` holds every compiled form equal to its numpy form and to the
definitions above.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np
from numba import njit

__all__ = [
    "OVM",
    "IDM",
    "LAWS",
    "Law",
    "law_by_name",
    "IDMParams",
    "KERNEL_SLOTS",
    "kernel_params",
    "set_kernel_slots",
    "law_accel",
    "free_speed",
    "equilibrium_speed",
    "equilibrium_gap",
    "ring_equilibrium_kernel",
    "law_accel_np",
    "equilibrium_speed_np",
    "equilibrium_gap_np",
    "ring_equilibrium_law",
    "params_of_law",
    "law_of_params",
    "OVM_SLOTS",
    "IDM_SLOTS",
]

OVM = 0
IDM = 1
KERNEL_SLOTS = 8  # kernel parameter slots per vehicle (the largest law needs 7)

# kernel slot names (module constants: frozen into every kernel at compile time)
OVM_SLOTS = ("inv_tau", "beta", "s0", "inv_time_gap", "v_free")
OVM_INV_TAU, OVM_BETA, OVM_S0, OVM_INV_T, OVM_VF = range(len(OVM_SLOTS))
IDM_SLOTS = ("v0", "inv_v0", "time_gap", "s0", "a", "inv_2sqrt_ab", "delta")
IDM_V0, IDM_INV_V0, IDM_T, IDM_S0, IDM_A, IDM_INV_2SQRT_AB, IDM_DELTA = range(len(IDM_SLOTS))
IDM_MIN_GAP_M = 1e-3  # the gap in IDM's interaction term is at least this (m), as in Flow


# ------------------------------------------------------------------------------------ parameters
@dataclass(frozen=True)
class IDMParams:
    """Per-vehicle IDM parameters; every field an array of the same shape (usually (E, N)).

    ``v_free_mps`` desired speed v0 (m/s), ``time_gap_s`` T (s), ``s0_m`` jam gap (m),
    ``a_mps2`` maximum acceleration, ``b_mps2`` comfortable deceleration (m/s^2), ``delta``
    acceleration exponent, ``length_m`` vehicle length (m)."""

    v_free_mps: np.ndarray
    time_gap_s: np.ndarray
    s0_m: np.ndarray
    a_mps2: np.ndarray
    b_mps2: np.ndarray
    delta: np.ndarray
    length_m: np.ndarray
    law = IDM

    @classmethod
    def of(cls, *, v_free_mps, time_gap_s, s0_m, a_mps2, b_mps2, delta=4.0, length_m=5.0) -> IDMParams:
        arrays = np.broadcast_arrays(
            *(np.asarray(a, dtype=np.float64) for a in (v_free_mps, time_gap_s, s0_m, a_mps2, b_mps2, delta, length_m))
        )
        p = cls(*(np.array(a, dtype=np.float64, order="C") for a in arrays))
        p.validate()
        return p

    @property
    def shape(self) -> tuple[int, ...]:
        return self.v_free_mps.shape

    def validate(self) -> None:
        """Raise ``ValueError`` naming the field for non-finite or out-of-domain values."""
        for f in fields(self):
            a = getattr(self, f.name)
            if a.shape != self.shape:
                raise ValueError(f"IDMParams.{f.name} has shape {a.shape}, expected {self.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"IDMParams.{f.name} contains NaN or inf; give finite values")
        for name in ("v_free_mps", "a_mps2", "b_mps2", "delta", "length_m"):
            if np.any(getattr(self, name) <= 0):
                raise ValueError(f"IDMParams.{name} must be > 0")
        for name in ("time_gap_s", "s0_m"):
            if np.any(getattr(self, name) < 0):
                raise ValueError(f"IDMParams.{name} must be >= 0")

    def broadcast(self, shape: tuple[int, ...]) -> IDMParams:
        return IDMParams(*(np.ascontiguousarray(np.broadcast_to(getattr(self, f.name), shape)) for f in fields(self)))

    def take(self, index) -> IDMParams:
        return IDMParams(*(np.ascontiguousarray(getattr(self, f.name)[index]) for f in fields(self)))

    def with_values(self, **changes) -> IDMParams:
        return replace(self, **{k: np.asarray(v, dtype=np.float64) for k, v in changes.items()})

    def as_dict(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class Law:
    """A car-following law: its code, name, parameter fields (units in the names) with the
    calibration box of each, the drivers-table column of each field, and its parameter class."""

    name: str
    code: int
    fields: tuple[str, ...]
    bounds: dict[str, tuple[float, float]] = field(repr=False)
    table_columns: dict[str, str] = field(repr=False)
    doc: str = ""

    @property
    def params_class(self):
        from .ovm import OVMParams

        return OVMParams if self.code == OVM else IDMParams

    def make_params(self, values: dict, length_m=5.0):
        """Parameter object of this law from ``{field: array}`` (every field required)."""
        missing = [f for f in self.fields if f not in values]
        if missing:
            raise ValueError(f"{self.name} parameters lack {missing}; give every field of {list(self.fields)}")
        return self.params_class.of(**{f: values[f] for f in self.fields}, length_m=length_m)


LAWS: dict[str, Law] = {
    "ovm": Law(
        "ovm",
        OVM,
        ("tau_s", "beta_per_s", "s0_m", "time_gap_s", "v_free_mps"),
        {
            "tau_s": (0.0, 20.0),
            "beta_per_s": (0.0, 5.0),
            "s0_m": (1.0, 20.0),
            "time_gap_s": (0.0, 5.0),
            "v_free_mps": (0.0, 50.0),
        },
        {"tau_s": "tau_s", "beta_per_s": "beta_per_s", "s0_m": "s0_m", "time_gap_s": "T_s", "v_free_mps": "v_free_mps"},
        "optimal velocity model (DESIGN 2.1)",
    ),
    "idm": Law(
        "idm",
        IDM,
        ("v_free_mps", "time_gap_s", "s0_m", "a_mps2", "b_mps2", "delta"),
        {
            "v_free_mps": (1.0, 50.0),
            "time_gap_s": (0.1, 5.0),
            "s0_m": (0.5, 20.0),
            "a_mps2": (0.1, 5.0),
            "b_mps2": (0.1, 9.0),
            "delta": (4.0, 4.0),
        },
        {
            "v_free_mps": "v_free_mps",
            "time_gap_s": "T_s",
            "s0_m": "s0_m",
            "a_mps2": "a_mps2",
            "b_mps2": "b_mps2",
            "delta": "delta",
        },
        "intelligent driver model (Treiber et al. 2000, Flow's IDMController)",
    ),
}


def law_by_name(name: str) -> Law:
    if name not in LAWS:
        raise ValueError(f"unknown car-following law {name!r}; valid: {', '.join(LAWS)}")
    return LAWS[name]


def law_of_params(params) -> Law:
    """The :class:`Law` of a parameter object (:class:`~gsom_env.micro.ovm.OVMParams` or :class:`IDMParams`)."""
    code = getattr(type(params), "law", OVM)
    return LAWS["ovm"] if code == OVM else LAWS["idm"]


def params_of_law(law: Law | str, values: dict, length_m=5.0):
    """Parameter object of ``law`` from a dict of field arrays."""
    return (law_by_name(law) if isinstance(law, str) else law).make_params(values, length_m)


def kernel_params(params) -> np.ndarray:
    """The (N, KERNEL_SLOTS, E) kernel form (module doc, C order) of an (E, N) parameter object
    (each vehicle's slots by :func:`set_kernel_slots`, the one place that derives them)."""
    law = law_of_params(params)
    E, N = params.shape
    values = np.stack([np.asarray(getattr(params, f), dtype=np.float64) for f in law.fields], axis=-1)
    kp = np.zeros((N, KERNEL_SLOTS, E))
    _fill_kernel_params(law.code, np.ascontiguousarray(values.reshape(E, N, len(law.fields))), kp)
    return kp


# ------------------------------------------------------------------------------- compiled forms
@njit(cache=True)
def _idm_pow(r, delta):  # pragma: no cover - compiled
    """r^delta for r >= 0, with delta = 4 (the usual exponent) as two multiplications."""
    r2 = r * r
    return r2 * r2 if delta == 4.0 else r**delta


@njit(cache=True, error_model="numpy")
def set_kernel_slots(law, values, kpk, e):  # pragma: no cover - compiled
    """Write one vehicle's kernel slots ``kpk[:, e]`` (``kpk = kp[k]``) from its field values
    ``values`` in the law's order (``LAWS[name].fields``): the slots of :func:`kernel_params`, for
    kernels that make parameter vectors as they go (the calibration's populations)."""
    if law == OVM:
        kpk[OVM_INV_TAU, e] = 1.0 / values[0]
        kpk[OVM_BETA, e] = values[1]
        kpk[OVM_S0, e] = values[2]
        kpk[OVM_INV_T, e] = 1.0 / values[3]
        kpk[OVM_VF, e] = values[4]
    else:
        kpk[IDM_V0, e] = values[0]
        kpk[IDM_INV_V0, e] = 1.0 / values[0]
        kpk[IDM_T, e] = values[1]
        kpk[IDM_S0, e] = values[2]
        kpk[IDM_A, e] = values[3]
        kpk[IDM_INV_2SQRT_AB, e] = 0.5 / math.sqrt(values[3] * values[4])
        kpk[IDM_DELTA, e] = values[5]


@njit(cache=True)
def _fill_kernel_params(law, values, kp):  # pragma: no cover - compiled
    for k in range(kp.shape[0]):
        for e in range(kp.shape[2]):
            set_kernel_slots(law, values[e, k], kp[k], e)


@njit(cache=True)
def law_accel(law, gap_m, speed_mps, leader_speed_mps, kpk, e):  # pragma: no cover - compiled
    """Acceleration (m/s^2) of vehicle k of env e by ``law`` (module doc), its parameters ``kpk = kp[k]``."""
    if law == OVM:
        vo = min(max((gap_m - kpk[OVM_S0, e]) * kpk[OVM_INV_T, e], 0.0), kpk[OVM_VF, e])
        return (vo - speed_mps) * kpk[OVM_INV_TAU, e] + kpk[OVM_BETA, e] * (leader_speed_mps - speed_mps)
    v = speed_mps
    s_star = kpk[IDM_S0, e] + max(0.0, v * kpk[IDM_T, e] + v * (v - leader_speed_mps) * kpk[IDM_INV_2SQRT_AB, e])
    h = max(gap_m, IDM_MIN_GAP_M)
    q = s_star / h
    return kpk[IDM_A, e] * (1.0 - _idm_pow(max(v, 0.0) * kpk[IDM_INV_V0, e], kpk[IDM_DELTA, e]) - q * q)


@njit(cache=True)
def free_speed(law, kpk, e):  # pragma: no cover - compiled
    """The law's free-flow speed of env e's vehicle (``kpk = kp[k]``): V_f (OVM) or v0 (IDM), m/s."""
    return kpk[OVM_VF, e] if law == OVM else kpk[IDM_V0, e]


@njit(cache=True)
def equilibrium_gap(law, speed_mps, kpk, e):  # pragma: no cover - compiled
    """Gap (m) at which env e's vehicle (``kpk = kp[k]``) is in equilibrium at ``speed_mps`` (below its free speed)."""
    v = max(speed_mps, 0.0)
    if law == OVM:
        return kpk[OVM_S0, e] + v / kpk[OVM_INV_T, e]
    r = 1.0 - _idm_pow(v * kpk[IDM_INV_V0, e], kpk[IDM_DELTA, e])
    if r <= 0.0:
        return np.inf
    return (kpk[IDM_S0, e] + v * kpk[IDM_T, e]) / math.sqrt(r)


@njit(cache=True)
def _idm_equilibrium_speed(gap_m, kpk, e):  # pragma: no cover - compiled
    s0 = kpk[IDM_S0, e]
    if not gap_m > s0:
        return 0.0
    lo = 0.0
    hi = kpk[IDM_V0, e]
    for _ in range(200):  # bisection on the increasing s_e(v): to round-off (about 60 halvings)
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if equilibrium_gap(IDM, mid, kpk, e) < gap_m:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@njit(cache=True)
def equilibrium_speed(law, gap_m, kpk, e):  # pragma: no cover - compiled
    """Uniform-flow speed (m/s) of env e's vehicle (``kpk = kp[k]``) at gap ``gap_m``: V_e(s) (module doc)."""
    if law == OVM:
        return min(max((gap_m - kpk[OVM_S0, e]) * kpk[OVM_INV_T, e], 0.0), kpk[OVM_VF, e])
    return _idm_equilibrium_speed(gap_m, kpk, e)


@njit(cache=True)
def ring_equilibrium_kernel(law, ring_length_m, kp, length_m, v_star, gaps_m):  # pragma: no cover - compiled
    """Uniform-flow equilibrium of E rings (see :func:`ring_equilibrium_law`): fills ``v_star``
    (E,) and ``gaps_m`` (E, N). Returns the index of the first ring whose vehicles do not fit, or -1.

    Every vehicle at the common speed v* and its own equilibrium gap s_k(v*), with
    sum_k (s_k(v*) + l_k) = L. OVM: v* = (L - sum l - sum s0) / sum T in closed form, clipped to
    [0, min V_f] (at the slowest V_f the extra room is shared equally; jammed: room shared in
    proportion to s0). IDM: s_k(v) is increasing in v on [0, v0_k), so v* is found by bisection on
    [0, min v0) to round-off, and the gaps are s_k(v*) plus an equal share of the round-off rest."""
    n_env, n_veh = length_m.shape
    for e in range(n_env):
        total_len = 0.0
        sum_s0 = 0.0
        sum_t = 0.0
        vf_min = np.inf
        for k in range(n_veh):
            kpk = kp[k]
            total_len += length_m[e, k]
            if law == OVM:
                sum_s0 += kpk[OVM_S0, e]
                sum_t += 1.0 / kpk[OVM_INV_T, e]
                vf_min = min(vf_min, kpk[OVM_VF, e])
            else:
                sum_s0 += kpk[IDM_S0, e]
                vf_min = min(vf_min, kpk[IDM_V0, e])
        free = ring_length_m[e] - total_len
        if free <= 0.0:
            return e
        if free <= sum_s0:  # jammed (both laws): no speed > 0 fits
            v_star[e] = 0.0
            for k in range(n_veh):
                s0k = kp[k][OVM_S0, e] if law == OVM else kp[k][IDM_S0, e]
                gaps_m[e, k] = s0k * free / sum_s0 if sum_s0 > 0.0 else free / n_veh
            continue
        if law == OVM:
            v = min((free - sum_s0) / sum_t, vf_min)
        else:
            lo = 0.0
            hi = vf_min
            for _ in range(200):
                mid = 0.5 * (lo + hi)
                if mid <= lo or mid >= hi:
                    break
                need = 0.0
                for k in range(n_veh):
                    need += equilibrium_gap(IDM, mid, kp[k], e)
                if need < free:
                    lo = mid
                else:
                    hi = mid
            v = 0.5 * (lo + hi)
        v_star[e] = v
        sum_g = 0.0
        for k in range(n_veh):
            g = equilibrium_gap(law, v, kp[k], e)
            gaps_m[e, k] = g
            sum_g += g
        extra = (free - sum_g) / n_veh
        for k in range(n_veh):
            gaps_m[e, k] += extra
    return -1


# ----------------------------------------------------------------------------------- numpy forms
@njit(cache=True)
def _accel_all(law, gap, v, vl, kp, out):  # pragma: no cover - compiled
    for e in range(gap.shape[0]):
        for k in range(gap.shape[1]):
            out[e, k] = law_accel(law, gap[e, k], v[e, k], vl[e, k], kp[k], e)


@njit(cache=True)
def _eq_speed_all(law, gap, kp, out):  # pragma: no cover - compiled
    for e in range(gap.shape[0]):
        for k in range(gap.shape[1]):
            out[e, k] = equilibrium_speed(law, gap[e, k], kp[k], e)


@njit(cache=True)
def _eq_gap_all(law, v, kp, out):  # pragma: no cover - compiled
    for e in range(v.shape[0]):
        for k in range(v.shape[1]):
            out[e, k] = equilibrium_gap(law, v[e, k], kp[k], e)


def _as2d(params, *arrays):
    """Broadcast ``arrays`` against the parameters; return 2-D views, the kernel parameters and the shape."""
    shape = np.broadcast_shapes(params.shape, *(np.shape(a) for a in arrays))
    p = params.broadcast(shape) if params.shape != shape else params
    flat = (int(np.prod(shape[:-1])) if len(shape) > 1 else 1, shape[-1] if shape else 1)
    kp = kernel_params(p if len(shape) == 2 else _reshape(p, flat))
    out = [np.ascontiguousarray(np.broadcast_to(np.asarray(a, np.float64), shape)).reshape(flat) for a in arrays]
    return out, kp, shape


def _reshape(params, shape):
    law = law_of_params(params)
    return law.make_params({f: getattr(params, f).reshape(shape) for f in law.fields}, params.length_m.reshape(shape))


def law_accel_np(gap_m, speed_mps, leader_speed_mps, params) -> np.ndarray:
    """The law's acceleration (m/s^2) for arrays broadcasting against the parameter arrays."""
    law = law_of_params(params)
    (g, v, vl), kp, shape = _as2d(params, gap_m, speed_mps, leader_speed_mps)
    out = np.empty(g.shape)
    _accel_all(law.code, g, v, vl, kp, out)
    return out.reshape(shape)


def equilibrium_speed_np(gap_m, params) -> np.ndarray:
    """V_e(s) (m/s) of each vehicle at gap ``gap_m`` (module doc)."""
    law = law_of_params(params)
    (g,), kp, shape = _as2d(params, gap_m)
    out = np.empty(g.shape)
    _eq_speed_all(law.code, g, kp, out)
    return out.reshape(shape)


def equilibrium_gap_np(speed_mps, params) -> np.ndarray:
    """s_e(v) (m) of each vehicle at speed ``speed_mps`` (inf at or above the free speed for IDM)."""
    law = law_of_params(params)
    (v,), kp, shape = _as2d(params, speed_mps)
    out = np.empty(v.shape)
    _eq_gap_all(law.code, v, kp, out)
    return out.reshape(shape)


def ring_equilibrium_law(ring_length_m: float, params):
    """Uniform-flow equilibrium ``(v_star_mps, gaps_m)`` of one ring of any law (1-D parameter
    fields, one vehicle each); see :func:`ring_equilibrium_kernel`. Raises ``ValueError`` if the
    vehicles do not fit."""
    law = law_of_params(params)
    p = params.broadcast((1, params.shape[-1])) if len(params.shape) <= 1 else params
    kp = kernel_params(p)
    length = np.ascontiguousarray(p.length_m, dtype=np.float64)
    v = np.zeros(1)
    gaps = np.zeros(length.shape)
    bad = ring_equilibrium_kernel(law.code, np.array([float(ring_length_m)]), kp, length, v, gaps)
    if bad >= 0:
        raise ValueError(
            f"ring_length_m={ring_length_m} is not longer than the vehicles' total length {float(length.sum()):.2f} m; "
            "use a longer ring or fewer vehicles"
        )
    return float(v[0]), gaps[0]
