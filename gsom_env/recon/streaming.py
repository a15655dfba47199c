"""Streaming reconstruction: Edie cells, the cell attribute omega and E_FD, one step at a time.

The component the ring envs compose (``gsom_env.envs``): E rings, each with cells
[i dx, (i + 1) dx) (the last one [(n - 1) dx, L)) and rows of ``cell_dt`` (a whole number of
steps). Per env and step (:func:`stream_block`, for a block of envs at once):

- Edie totals: between two steps each vehicle moves forward (speed >= 0) from x to x + d,
  linear in time over the step exactly as offline Edie interpolates between samples. A step
  never crosses a row boundary, so only space boundaries split it: the piece inside cell i adds
  its distance and its time (dt x distance / d) to the cell totals T_i, X_i and to the vehicle's
  own T_ki, X_ki (needed for omega). A stopped vehicle adds dt to its cell. O(vehicles) per step.
- optionally the sample sums of the data-driven features (DESIGN 2.7) per vehicle and cell:
  count, speed, speed^2, accel, accel^2, jerk, |jerk|, jerk^2 (each step's new state one
  sample; jerk the backward difference of acceleration).

When a row completes (:func:`complete_row_env`): Edie density T / |A|, flow X / |A| and speed
X / T per cell; the oracle cell attribute (DESIGN 2.5)

    omega = mean_k V_f,k + sum_k w_k (V_k - V_opt,k(1/rho - l_k)) / sum_k w_k,   w_k = exp(-omega^L_k)

(V_k = X_k / T_k the vehicle's own speed in the cell); then (:func:`finish_row_env`) the row's
spatial std of cell speed (wave amplitude) and of omega, its FD deviation from the population FD,
the episode history (FD scatter), and E_FD sums (:mod:`gsom_env.recon.fd.error`) of the analytic
population FDs V(rho) = V_opt(1/rho - l) of the drivers' mean s0, T, V_f, l and V(rho, omega) =
V(rho) + (omega - mean V_f) (oracle omega) or omega V(rho) (data-driven omega).

``tests/recon/test_streaming.py`` shows the cells equal offline Edie (:mod:`gsom_env.recon.edie`)
of the recorded trajectory and the attribute equals :mod:`gsom_env.recon.attribute`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from ..micro.ovm import density_speed_scalar, v_opt_scalar
from .fd.error import efd_accumulate

__all__ = [
    "N_FEATURE_SUMS",
    "ReconArrays",
    "ReconSpec",
    "new_recon_arrays",
    "stream_block",
    "complete_row_env",
    "finish_row_env",
    "clear_row_env",
    "row_features",
    "StreamingRecon",
]

N_FEATURE_SUMS = 8


class ReconArrays(NamedTuple):
    """Accumulators and results of E rings (row-major: an env's block stays in cache)."""

    tot_t: np.ndarray  # (E, n_x) s
    tot_x: np.ndarray  # (E, n_x) m
    veh_t: np.ndarray  # (E, N, n_x)
    veh_x: np.ndarray  # (E, N, n_x)
    feat: np.ndarray  # (E, N, n_x, 8) sums, or (1, 1, 1, 8) when features are off
    n_cells: np.ndarray  # (E,) int64
    step_in_row: np.ndarray  # (E,) int64
    row_rho: np.ndarray  # (E, n_x) veh/m (latest completed row)
    row_q: np.ndarray  # (E, n_x) veh/s
    row_v: np.ndarray  # (E, n_x) m/s
    row_om: np.ndarray  # (E, n_x)
    row_ok: np.ndarray  # (E, n_x) bool: cell visited
    hist: np.ndarray  # (E, rows_max, n_x, 4): rho, q, v, omega of the episode's rows
    hist_ok: np.ndarray  # (E, rows_max, n_x) bool
    hist_rows: np.ndarray  # (E,) int64
    err: np.ndarray  # (E, 4): E_FD sums of V(rho, omega) (sq, n) and of V(rho) (sq, n)
    row_stats: np.ndarray  # (E, 4): latest row's wave std, omega std, E_FD 2D (%), FD deviation (m/s)
    ep_rows: np.ndarray  # (E, 2): rows completed this episode, sum of their omega std
    w_l: np.ndarray  # (E, N) exp(-omega^L)
    pop: np.ndarray  # (E, 4) mean s0, T, V_f, l of the env's drivers (population FD)
    step_distance: np.ndarray  # (E,) distance driven in the last step (m)


class ReconSpec(NamedTuple):
    dx_m: float
    cell_dt_s: float
    dt_s: float
    use_feat: bool
    oracle: bool
    data_driven: bool
    min_speed_mps: float


def new_recon_arrays(n_env: int, n_veh: int, n_x: int, rows_max: int, use_feat: bool) -> ReconArrays:
    z = np.zeros
    return ReconArrays(
        z((n_env, n_x)),
        z((n_env, n_x)),
        z((n_env, n_veh, n_x)),
        z((n_env, n_veh, n_x)),
        z((n_env, n_veh, n_x, N_FEATURE_SUMS) if use_feat else (1, 1, 1, N_FEATURE_SUMS)),
        z(n_env, dtype=np.int64),
        z(n_env, dtype=np.int64),
        z((n_env, n_x)),
        z((n_env, n_x)),
        z((n_env, n_x)),
        z((n_env, n_x)),
        z((n_env, n_x), dtype=np.bool_),
        z((n_env, rows_max, n_x, 4)),
        z((n_env, rows_max, n_x), dtype=np.bool_),
        z(n_env, dtype=np.int64),
        z((n_env, 4)),
        z((n_env, 4)),
        z((n_env, 2)),
        np.ones((n_env, n_veh)),
        z((n_env, 4)),
        z(n_env),
    )


@njit(cache=True, error_model="numpy")
def stream_block(
    ids, lo, hi, live, pos_prev, pos, speed, accel, accel_prev, ring_length, rec, sp
):  # pragma: no cover - compiled
    """Add one step of every vehicle of the envs ``ids[lo:hi]`` with ``live[e]`` to their current
    rows (module doc), and count the step in ``rec.step_in_row``."""
    # arrays taken out of the tuple once per block: LLVM does not hoist loads through a tuple, and
    # every array handed to a call costs reference counting
    tot_t, tot_x, veh_t, veh_x, f = rec.tot_t, rec.tot_x, rec.veh_t, rec.veh_x, rec.feat
    n_cells, step_distance, step_in_row = rec.n_cells, rec.step_distance, rec.step_in_row
    use_feat = sp.use_feat
    n_veh = pos.shape[1]
    dx = sp.dx_m
    dt = sp.dt_s
    inv_dx = 1.0 / dx
    for t in range(lo, hi):
        e = ids[t]
        if not live[e]:
            continue
        L = ring_length[e]
        inv_L = 1.0 / L
        nc = n_cells[e]
        dist = 0.0
        for k in range(n_veh):
            x0 = pos_prev[e, k]
            d = pos[e, k] - x0
            if not d > 0.0:  # also NaN: a bad step adds nothing instead of looping
                d = 0.0
            elif d > L:  # more than a lap in one step: count it as one lap (bounded work)
                d = L
            dist += d
            xr = x0 - np.floor(x0 * inv_L) * L
            i = int(xr * inv_dx) if xr == xr else 0
            if i >= nc:
                i = nc - 1
            if i < 0:
                i = 0
            if d == 0.0:
                tot_t[e, i] += dt
                veh_t[e, k, i] += dt
            else:
                rem = d
                p = xr
                rate = dt / d
                for _ in range(nc + 1):  # at most one lap: nc + 1 pieces
                    edge = (i + 1) * dx if i < nc - 1 else L
                    room = edge - p
                    if rem <= room:
                        tp = rate * rem
                        tot_t[e, i] += tp
                        tot_x[e, i] += rem
                        veh_t[e, k, i] += tp
                        veh_x[e, k, i] += rem
                        break
                    tp = rate * room
                    tot_t[e, i] += tp
                    tot_x[e, i] += room
                    veh_t[e, k, i] += tp
                    veh_x[e, k, i] += room
                    rem -= room
                    p = edge
                    i += 1
                    if i == nc:
                        i = 0
                        p = 0.0
            if use_feat:
                xn = pos[e, k] - np.floor(pos[e, k] * inv_L) * L
                c = int(xn * inv_dx) if xn == xn else 0
                if c >= nc:
                    c = nc - 1
                if c < 0:
                    c = 0
                v = speed[e, k]
                a = accel[e, k]
                j = (a - accel_prev[e, k]) / dt
                f[e, k, c, 0] += 1.0
                f[e, k, c, 1] += v
                f[e, k, c, 2] += v * v
                f[e, k, c, 3] += a
                f[e, k, c, 4] += a * a
                f[e, k, c, 5] += j
                f[e, k, c, 6] += abs(j)
                f[e, k, c, 7] += j * j
        step_distance[e] = dist
        step_in_row[e] += 1


@njit(cache=True, error_model="numpy")
def complete_row_env(e, rec, ring_length, s0, inv_tg, vf, length, sp):  # pragma: no cover - compiled
    """Edie density, flow, speed of env ``e``'s finished row and (oracle) omega (module doc)."""
    tot_t, tot_x, veh_t, veh_x, w_l = rec.tot_t, rec.tot_x, rec.veh_t, rec.veh_x, rec.w_l
    row_rho, row_q, row_v, row_om, row_ok = rec.row_rho, rec.row_q, rec.row_v, rec.row_om, rec.row_ok
    oracle = sp.oracle
    n_veh = veh_t.shape[1]
    nc = rec.n_cells[e]
    dx = sp.dx_m
    for i in range(row_rho.shape[1]):
        width = dx if i < nc - 1 else (ring_length[e] - (nc - 1) * dx if i == nc - 1 else 0.0)
        T = tot_t[e, i]
        ok = T > 0.0 and width > 0.0
        row_ok[e, i] = ok
        if not ok:
            row_rho[e, i] = 0.0
            row_q[e, i] = 0.0
            row_v[e, i] = 0.0
            row_om[e, i] = 0.0
            continue
        area = width * sp.cell_dt_s
        rho = T / area
        row_rho[e, i] = rho
        row_q[e, i] = tot_x[e, i] / area
        row_v[e, i] = tot_x[e, i] / T
        if oracle:
            cnt = 0.0
            s_vf = 0.0
            s_w = 0.0
            s_dev = 0.0
            for k in range(n_veh):
                t = veh_t[e, k, i]
                if t > 0.0:
                    vk = veh_x[e, k, i] / t
                    vd = v_opt_scalar(1.0 / rho - length[e, k], s0[e, k], inv_tg[e, k], vf[e, k])
                    w = w_l[e, k]
                    cnt += 1.0
                    s_vf += vf[e, k]
                    s_w += w
                    s_dev += w * (vk - vd)
            row_om[e, i] = s_vf / cnt + s_dev / s_w if cnt > 0 else 0.0


@njit(cache=True, error_model="numpy")
def finish_row_env(e, rec, record, analytic_err, sp):  # pragma: no cover - compiled
    """Row statistics, the episode history and the analytic E_FD sums of env ``e`` (module doc)."""
    row_rho, row_q, row_v, row_om, row_ok = rec.row_rho, rec.row_q, rec.row_v, rec.row_om, rec.row_ok
    hist, hist_ok, row_stats = rec.hist, rec.hist_ok, rec.row_stats
    data_driven = sp.data_driven
    min_speed = sp.min_speed_mps
    n_x = row_rho.shape[1]
    rows_max = hist.shape[1]
    s0, tg, vfm, lm = rec.pop[e, 0], rec.pop[e, 1], rec.pop[e, 2], rec.pop[e, 3]
    inv_tg = 1.0 / tg
    n = 0.0
    sv = 0.0
    sv2 = 0.0
    so = 0.0
    so2 = 0.0
    dev2 = 0.0
    row_err = np.zeros(2)
    for i in range(n_x):
        if row_ok[e, i]:
            n += 1.0
            v = row_v[e, i]
            o = row_om[e, i]
            sv += v
            sv2 += v * v
            so += o
            so2 += o * o
            v1 = density_speed_scalar(row_rho[e, i], s0, inv_tg, vfm, lm)
            dev2 += (v - v1) * (v - v1)
            v2 = o * v1 if data_driven else max(v1 + o - vfm, 0.0)
            efd_accumulate(v2, v, min_speed, row_err, 0)
            if record and analytic_err:
                efd_accumulate(v2, v, min_speed, rec.err[e], 0)
                efd_accumulate(v1, v, min_speed, rec.err[e], 2)
    if n > 0:
        mv = sv / n
        mo = so / n
        row_stats[e, 0] = np.sqrt(max(sv2 / n - mv * mv, 0.0))
        row_stats[e, 1] = np.sqrt(max(so2 / n - mo * mo, 0.0))
        row_stats[e, 3] = np.sqrt(dev2 / n)
    else:
        row_stats[e, 0] = 0.0
        row_stats[e, 1] = 0.0
        row_stats[e, 3] = 0.0
    row_stats[e, 2] = np.sqrt(row_err[0] / row_err[1]) * 100.0 if row_err[1] > 0 else 0.0
    if not record:
        return
    rec.ep_rows[e, 0] += 1.0
    rec.ep_rows[e, 1] += row_stats[e, 1]
    r = rec.hist_rows[e]
    if r < rows_max:
        for i in range(n_x):
            hist[e, r, i, 0] = row_rho[e, i]
            hist[e, r, i, 1] = row_q[e, i]
            hist[e, r, i, 2] = row_v[e, i]
            hist[e, r, i, 3] = row_om[e, i]
            hist_ok[e, r, i] = row_ok[e, i]
        rec.hist_rows[e] = r + 1


@njit(cache=True)
def clear_row_env(e, rec, use_feat):  # pragma: no cover - compiled
    """Zero env ``e``'s accumulators: its next row starts."""
    rec.tot_t[e, :] = 0.0
    rec.tot_x[e, :] = 0.0
    rec.veh_t[e, :, :] = 0.0
    rec.veh_x[e, :, :] = 0.0
    if use_feat:
        rec.feat[e, :, :, :] = 0.0
    rec.step_in_row[e] = 0


def row_features(rec: ReconArrays, ids, rho=None):
    """DESIGN 2.7 features of every (env, vehicle, cell) with samples in the current row of envs
    ``ids``: density; mean, std of speed and accel; mean, mean |.|, std of jerk. Returns
    (features (M, 8), flat cell index j * n_x + i over ``ids`` order)."""
    ids = np.asarray(ids, dtype=np.int64)
    n_x = rec.row_rho.shape[1]
    f = rec.feat[ids]
    rho = rec.row_rho[ids] if rho is None else rho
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
    return feats, e_i * n_x + c_i


@njit(cache=True)
def _stream_all(
    pos_prev, pos, speed, accel, accel_prev, ring_length, rec, sp, s0, inv_tg, vf, length, steps_per_row
):  # pragma: no cover - compiled
    ids = np.arange(pos.shape[0])
    live = np.ones(pos.shape[0], dtype=np.bool_)
    stream_block(ids, 0, ids.size, live, pos_prev, pos, speed, accel, accel_prev, ring_length, rec, sp)
    for e in range(pos.shape[0]):
        if rec.step_in_row[e] >= steps_per_row:
            complete_row_env(e, rec, ring_length, s0, inv_tg, vf, length, sp)
            finish_row_env(e, rec, True, True, sp)
            clear_row_env(e, rec, sp.use_feat)


class StreamingRecon:
    """The streaming reconstruction on its own, for any batch of ring trajectories (tests, tools).

    ``StreamingRecon(ring_length_m (E,), params, dx_m=, cell_dt_s=, dt_s=, rows_max=)`` then
    ``push(pos_prev, pos, speed, accel, accel_prev)`` once per step; completed rows are in
    :attr:`rec` (``hist``, ``row_*``). Oracle omega from ``params`` (an (E, N) OVMParams) and
    ``omega_L`` (E, N)."""

    def __init__(
        self,
        ring_length_m,
        params,
        *,
        dx_m: float,
        cell_dt_s: float,
        dt_s: float,
        rows_max: int,
        omega_L=1.0,
        features: bool = False,
    ):
        ring = np.asarray(ring_length_m, dtype=np.float64).reshape(-1)
        E, N = params.shape
        self.ring = ring
        self.steps_per_row = int(round(cell_dt_s / dt_s))
        n_x = int(np.ceil(ring.max() / dx_m - 1e-9))
        self.rec = new_recon_arrays(E, N, n_x, rows_max, features)
        self.rec.n_cells[:] = np.ceil(ring / dx_m - 1e-9).astype(np.int64)
        self.rec.w_l[:] = np.exp(-np.broadcast_to(omega_L, (E, N)))
        self.rec.pop[:] = np.column_stack(
            [params.s0_m.mean(1), params.time_gap_s.mean(1), params.v_free_mps.mean(1), params.length_m.mean(1)]
        )
        self.sp = ReconSpec(float(dx_m), float(cell_dt_s), float(dt_s), bool(features), True, False, 0.5)
        c = np.ascontiguousarray
        self._p = (c(params.s0_m), c(1.0 / params.time_gap_s), c(params.v_free_mps), c(params.length_m))

    def push(self, pos_prev, pos, speed, accel, accel_prev) -> None:
        c = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
        _stream_all(
            c(pos_prev),
            c(pos),
            c(speed),
            c(accel),
            c(accel_prev),
            self.ring,
            self.rec,
            self.sp,
            *self._p,
            self.steps_per_row,
        )
