"""Fundamental diagrams in the form the compiled macro solver evaluates: V(rho, w), flow
Q = rho V, critical density rho_c(w) (argmax of Q(., w)), the inverse rho = V^-1(v; w) of the
(decreasing) speed in rho, and dQ/drho.

Families (``kind``) and their parameters p[0:3]:

| kind | name | V(rho, w) | p[0], p[1], p[2] |
|---|---|---|---|
| 0 | greenshields | v_f (1 - rho / rho_j)+ (w ignored: LWR) | v_f, rho_j |
| 1 | triangular | min(v_f, c (rho_j - rho) / rho) (LWR) | v_f, c, rho_j |
| 2 | arz | (w - p(rho))+, p = v_ref (rho / rho_m)^gamma | v_ref, rho_m, gamma |
| 3 | scaled_greenshields | w v_f (1 - rho / rho_j)+ (GSOM, w dimensionless) | v_f, rho_j |
| 9 | table | bilinear interpolation of V on a (rho, w) grid | - |

Two sets of compiled helpers: the closed forms take the family parameters as *scalars*
(``a_speed(kind, a, b, c, rho, w)`` ...), so they inline into the solver loop at a few ns per
call (a compiled helper that receives arrays is not inlined and pays ~50 ns of reference
counting per call: measured 80 vs 4.6 million cell updates/s); the table helpers
(``t_speed(p, rho, w)`` ...) read one packed float64 array. ``fd_*(kind, p, ...)`` dispatch
between them for Python callers and the comparison fluxes. Packed layout: p[0:4] family
parameters, p[4] n_rho, p[5] n_w, p[6], p[7] rho grid ends, p[8], p[9] w grid ends,
p[10] rho_max; for tables p[16 : 16 + n_rho n_w] holds V (rho-major) and the next n_w values
rho_c(w).

Closed forms give the Godunov intermediate state exactly; so does the table: at fixed w its
bilinear interpolant is piecewise linear in rho, inverted by a binary search over the rho nodes.
A table must be non-increasing in rho (a physical FD is: concave flow, Q(0) = 0). Densities veh/m, speeds m/s.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "GREENSHIELDS",
    "TRIANGULAR",
    "ARZ",
    "SCALED_GREENSHIELDS",
    "TABLE",
    "KIND_NAMES",
    "pack_params",
    "a_speed",
    "a_rho_c",
    "a_vinv",
    "a_dq",
    "t_speed",
    "t_rho_c",
    "t_vinv",
    "t_dq",
    "fd_speed",
    "fd_flow",
    "fd_rho_c",
    "fd_vinv",
    "fd_dq",
    "fd_max_char_speed",
    "fd_speed_array",
]

GREENSHIELDS, TRIANGULAR, ARZ, SCALED_GREENSHIELDS, TABLE = 0, 1, 2, 3, 9
KIND_NAMES = {
    GREENSHIELDS: "greenshields",
    TRIANGULAR: "triangular",
    ARZ: "arz",
    SCALED_GREENSHIELDS: "scaled_greenshields",
    TABLE: "table",
}
_HEADER = 16


def pack_params(kind: int, family=(), rho_max_vpm: float = 1.0, table=None) -> np.ndarray:
    """Packed parameter array. ``table`` = (rho_grid, w_grid, V (n_rho, n_w), rho_c (n_w,))."""
    head = np.zeros(_HEADER)
    head[: len(family)] = family
    head[10] = rho_max_vpm
    if table is None:
        head[4], head[5] = 2, 1
        return head
    tr, tw, tv, trc = table
    head[4], head[5] = tr.size, tw.size
    head[6], head[7] = tr[0], tr[-1]
    head[8], head[9] = (tw[0], tw[-1]) if tw.size > 1 else (0.0, 1.0)
    return np.concatenate([head, np.ascontiguousarray(tv, dtype=np.float64).ravel(), np.asarray(trc, float)])


# ---------------------------------------------------------------------------- closed forms (scalars)
@njit(cache=True, error_model="numpy")
def a_speed(kind, a, b, c, rho, w):  # pragma: no cover - compiled
    if kind == GREENSHIELDS:
        v = a * (1.0 - rho / b)
    elif kind == TRIANGULAR:
        v = a if rho <= 0.0 else min(a, b * (c - rho) / rho)
    elif kind == ARZ:
        v = w - a * (max(rho, 0.0) / b) ** c
    else:
        v = w * a * (1.0 - rho / b)
    return v if v > 0.0 else 0.0


@njit(cache=True, error_model="numpy")
def a_rho_c(kind, a, b, c, w):  # pragma: no cover - compiled
    if kind == GREENSHIELDS or kind == SCALED_GREENSHIELDS:
        return 0.5 * b
    if kind == TRIANGULAR:
        return b * c / (a + b)
    return b * (w / (a * (1.0 + c))) ** (1.0 / c) if w > 0.0 else 0.0


@njit(cache=True, error_model="numpy")
def a_vinv(kind, a, b, c, v, w):  # pragma: no cover - compiled
    if v >= a_speed(kind, a, b, c, 0.0, w):
        return 0.0
    if kind == GREENSHIELDS:
        return b * (1.0 - v / a)
    if kind == TRIANGULAR:
        return b * c / (v + b)
    if kind == ARZ:
        d = w - v
        return b * (d / a) ** (1.0 / c) if d > 0.0 else 0.0
    return b * (1.0 - v / (w * a))


@njit(cache=True, error_model="numpy")
def a_dq(kind, a, b, c, rho, w):  # pragma: no cover - compiled
    if kind == GREENSHIELDS:
        return a * (1.0 - 2.0 * rho / b) if rho < b else 0.0
    if kind == SCALED_GREENSHIELDS:
        return w * a * (1.0 - 2.0 * rho / b) if rho < b else 0.0
    if kind == TRIANGULAR:
        return a if rho <= b * c / (a + b) else -b
    return w - (1.0 + c) * a * (max(rho, 0.0) / b) ** c


# ----------------------------------------------------------------------------------- table (packed)
@njit(cache=True, error_model="numpy", inline="always")
def _w_index(p, w):  # pragma: no cover - compiled
    nw = int(p[5])
    if nw == 1:
        return 0, 0.0
    fw = (w - p[8]) / (p[9] - p[8]) * (nw - 1)
    fw = min(max(fw, 0.0), nw - 1.0)
    k = min(int(fw), nw - 2)
    return k, fw - k


@njit(cache=True, error_model="numpy", inline="always")
def t_speed(p, rho, w):  # pragma: no cover - compiled
    nr = int(p[4])
    nw = int(p[5])
    fr = (rho - p[6]) / (p[7] - p[6]) * (nr - 1)
    fr = min(max(fr, 0.0), nr - 1.0)
    i = min(int(fr), nr - 2)
    a = fr - i
    if nw == 1:
        v = (1 - a) * p[_HEADER + i] + a * p[_HEADER + i + 1]
    else:
        k, b = _w_index(p, w)
        r0 = _HEADER + i * nw + k
        r1 = r0 + nw
        v = (1 - a) * (1 - b) * p[r0] + a * (1 - b) * p[r1] + (1 - a) * b * p[r0 + 1] + a * b * p[r1 + 1]
    return v if v > 0.0 else 0.0


@njit(cache=True, error_model="numpy", inline="always")
def t_rho_c(p, w):  # pragma: no cover - compiled
    off = _HEADER + int(p[4]) * int(p[5])
    if int(p[5]) == 1:
        return p[off]
    k, b = _w_index(p, w)
    return (1 - b) * p[off + k] + b * p[off + k + 1]


@njit(cache=True, error_model="numpy", inline="always")
def _t_column(p, i, k, b):  # pragma: no cover - compiled
    """V at rho node i, interpolated between w columns k and k + 1 with weight b."""
    nw = int(p[5])
    if nw == 1:
        return p[_HEADER + i]
    r = _HEADER + i * nw + k
    return (1 - b) * p[r] + b * p[r + 1]


@njit(cache=True, error_model="numpy", inline="always")
def t_vinv(p, v, w):  # pragma: no cover - compiled
    """Exact inverse of the bilinear table in rho: at fixed w it is piecewise linear between rho
    nodes, so a binary search over nodes (V decreasing in rho) and one linear solve suffice."""
    nr = int(p[4])
    k, b = _w_index(p, w)
    v0 = _t_column(p, 0, k, b)
    if v >= v0:
        return 0.0
    if v <= _t_column(p, nr - 1, k, b):
        return p[10]
    lo = 0
    hi = nr - 1  # invariant: V(lo) > v >= V(hi)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if _t_column(p, mid, k, b) > v:
            lo = mid
        else:
            hi = mid
    v_lo = _t_column(p, lo, k, b)
    v_hi = _t_column(p, hi, k, b)
    drho = (p[7] - p[6]) / (nr - 1)
    return p[6] + drho * (lo + (v_lo - v) / (v_lo - v_hi))


@njit(cache=True, error_model="numpy", inline="always")
def t_dq(p, rho, w):  # pragma: no cover - compiled
    h = 1e-4 * p[10]
    r0 = max(rho - h, 0.0)
    r1 = min(rho + h, p[10])
    return (r1 * t_speed(p, r1, w) - r0 * t_speed(p, r0, w)) / (r1 - r0)


# ------------------------------------------------------------------------------------------ dispatch
@njit(cache=True, error_model="numpy")
def fd_speed(kind, p, rho, w):  # pragma: no cover - compiled
    return t_speed(p, rho, w) if kind == TABLE else a_speed(kind, p[0], p[1], p[2], rho, w)


@njit(cache=True, error_model="numpy")
def fd_flow(kind, p, rho, w):  # pragma: no cover - compiled
    return rho * fd_speed(kind, p, rho, w)


@njit(cache=True, error_model="numpy")
def fd_rho_c(kind, p, w):  # pragma: no cover - compiled
    """Critical density: argmax over rho of Q(rho, w)."""
    return t_rho_c(p, w) if kind == TABLE else a_rho_c(kind, p[0], p[1], p[2], w)


@njit(cache=True, error_model="numpy")
def fd_vinv(kind, p, v, w):  # pragma: no cover - compiled
    """rho* with V(rho*, w) = v: 0 if v >= V(0, w) (vacuum), rho_max if v <= V(rho_max, w)."""
    return t_vinv(p, v, w) if kind == TABLE else a_vinv(kind, p[0], p[1], p[2], v, w)


@njit(cache=True, error_model="numpy")
def fd_dq(kind, p, rho, w):  # pragma: no cover - compiled
    """dQ/drho at fixed w: the first characteristic speed of GSOM (the second is V)."""
    return t_dq(p, rho, w) if kind == TABLE else a_dq(kind, p[0], p[1], p[2], rho, w)


@njit(cache=True, error_model="numpy")
def fd_max_char_speed(kind, p, rho, w):  # pragma: no cover - compiled
    """max(|V|, |dQ/drho|) at (rho, w): the CFL speed of GSOM."""
    return max(abs(fd_speed(kind, p, rho, w)), abs(fd_dq(kind, p, rho, w)))


@njit(cache=True)
def _speed_array(kind, p, rho, w, out):  # pragma: no cover - compiled
    for i in range(rho.size):
        out[i] = fd_speed(kind, p, rho[i], w[i])


def fd_speed_array(kind, params, rho, w):
    """Vectorised V for Python callers (the solver's own code)."""
    rho, w = np.broadcast_arrays(np.asarray(rho, dtype=np.float64), np.asarray(w, dtype=np.float64))
    rho = np.ascontiguousarray(rho).ravel()
    w = np.ascontiguousarray(w).ravel()
    out = np.empty_like(rho)
    _speed_array(kind, np.ascontiguousarray(params, dtype=np.float64), rho, w, out)
    return out
