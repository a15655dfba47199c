"""Streaming reconstruction: Edie cells, the cell attribute omega and the FD errors, step by step.

The component the ring envs compose (``gsom_env.envs``): E rings, each with cells
[i dx, (i + 1) dx) (the last one [(n - 1) dx, L)) and rows of ``cell_dt`` (a whole number of
steps). Vehicles only move forward (speed >= 0), linear in time over a step exactly as offline
Edie interpolates between samples, and a step never crosses a row boundary.

**Per step** (:func:`stream_block`): each vehicle is in one cell *piece* since it entered the
cell (or since the row began) at row time ``t_in`` and unwrapped position ``x_in``. Only when its
new position passes the next cell edge does anything get written: the crossing time
t_c = t_step + dt (edge - x_prev) / (x - x_prev) closes the piece, adding T = t_c - t_in and
X = edge - x_in to the vehicle's own (T_ki, X_ki) of that cell, and a new piece starts at
(t_c, edge). A stopped vehicle costs nothing. So a step is one comparison per vehicle plus the
rare crossings (bounded: at most one lap per step). Optionally the sample sums of the
data-driven features (DESIGN 2.7) per vehicle and cell: count, speed, speed^2, accel, accel^2,
jerk, |jerk|, jerk^2 (each step's new state one sample; jerk the backward difference).

**When a row completes** (:func:`complete_row_env`): every open piece is closed at the row end;
the cell totals T_i = sum_k T_ki, X_i = sum_k X_ki give Edie density T / |A|, flow X / |A| and
speed X / T; then, per cell, three speed predictions, each scored by E_FD
(:mod:`gsom_env.recon.fd.error`, cells at >= 0.5 m/s):

- ``pred`` (the env's ``recon_error``): the macroscopic model's *prediction* from what does not
  contain the cell's speeds: its density rho and the drivers present with their time in it,

      v_pred = sum_k T_ki V_e,k(1 / rho - l_k) / sum_k T_ki,

  every human driver at its own equilibrium speed of its law at the cell's spacing (the
  drivers' attributes: their parameters), a controlled AV at the population FD V_pop(rho) (its
  behaviour is the policy, not an attribute). In the GSOM family V(rho, omega) = V_pop(rho) +
  omega - V_pop(0) this is omega_pred = V_pop(0) + v_pred - V_pop(rho) (``row_om_pred``). With
  identical drivers v_pred = V_pop(rho): no heterogeneity, no gain.
- ``fd1`` (``recon_error_1d``): V_pop(rho), the population's FD: the mean over the population's
  drivers of V_e,k(1 / rho - l_k), tabulated once per core (``pop_fd``, linear interpolation on
  a grid of densities; not the episode's drawn drivers).
- ``oracle`` (``recon_error_oracle``, a consistency check, DESIGN 2.5): the oracle cell
  attribute omega = mean_k V_f,k + sum_k w_k (V_k - V_e,k(1/rho - l_k)) / sum_k w_k (w_k =
  exp(-omega^L_k), V_k = X_ki / T_ki the vehicle's own speed in the cell) in the episode's FD,
  V_ep(rho) + (omega - mean V_f) with V_ep the FD of the episode drivers' mean parameters (or
  omega V_ep(rho) for data-driven omega). It contains the cell's own speeds.

Then (:func:`finish_row_env`) the row's statistics (:data:`ROW_FIELDS`: spatial std of the cell
speeds (wave amplitude) and of omega, the three row E_FDs, the FD deviation from V_pop), the
episode history (FD scatter) and the episode's E_FD sums (:data:`ERR_FIELDS`).

For a non-OVM law, V_f,k is the law's free speed and V_e,k its equilibrium speed at a gap
(:mod:`gsom_env.micro.laws`; ``docs/equations.md``). ``tests/recon/test_streaming.py`` shows the
cells equal offline Edie (:mod:`gsom_env.recon.edie`) of the recorded trajectory and the oracle
attribute equals :mod:`gsom_env.recon.attribute`.
"""

from __future__ import annotations

import collections
from typing import NamedTuple

import numpy as np
from numba import njit

from ..jitopts import NO_REFCOUNT
from ..micro.laws import equilibrium_speed, free_speed, kernel_params, law_of_params
from .fd.error import efd_accumulate

__all__ = [
    "N_FEATURE_SUMS",
    "ERR_FIELDS",
    "ROW_FIELDS",
    "EP_ROW_FIELDS",
    "ERR",
    "ROW",
    "EP_ROW",
    "ReconArrays",
    "ReconSpec",
    "new_recon_arrays",
    "start_stream_env",
    "start_streams",
    "stream_block",
    "complete_row_env",
    "finish_row_env",
    "clear_row_env",
    "row_features",
    "population_fd",
    "StreamingRecon",
]

N_FEATURE_SUMS = 8


def _index(name: str, names: tuple[str, ...]):
    """A named tuple of column indices (numba freezes a global one: a named index costs nothing)."""
    return collections.namedtuple(name, names)(*range(len(names)))


# E_FD running sums of the episode, per env: (sum of squared relative errors, cells) per model
ERR_FIELDS = ("pred_sq", "pred_n", "fd1_sq", "fd1_n", "oracle_sq", "oracle_n")
ERR = _index("ErrIndex", ERR_FIELDS)
# the latest completed row's statistics, per env
ROW_FIELDS = ("wave_std_mps", "omega_std", "recon_pct", "fd_dev_mps", "recon_oracle_pct", "recon_1d_pct")
ROW = _index("RowIndex", ROW_FIELDS)
# the episode's row counters, per env
EP_ROW_FIELDS = ("rows", "omega_std_sum")
EP_ROW = _index("EpRowIndex", EP_ROW_FIELDS)


class ReconArrays(NamedTuple):
    """Accumulators and results of E rings (per-vehicle (E, N) arrays in Fortran order, the ring
    step's; per-cell arrays row-major: an env's block stays in cache)."""

    cell_g: np.ndarray  # (E, N) int64: lap x n_cells + cell of each vehicle's current piece
    edge_m: np.ndarray  # (E, N) unwrapped position of the edge ahead (m)
    t_in_s: np.ndarray  # (E, N) row time at which the current piece began (s)
    x_in_m: np.ndarray  # (E, N) unwrapped position at which it began (m)
    veh_t: np.ndarray  # (E, N, n_x) each vehicle's time in each cell this row (s)
    veh_x: np.ndarray  # (E, N, n_x) and distance (m)
    tot_t: np.ndarray  # (E, n_x) scratch: cell totals at row completion
    tot_x: np.ndarray  # (E, n_x)
    cell_acc: np.ndarray  # (E, 6, n_x) scratch: per-cell sums over the drivers at row completion
    row_err_acc: np.ndarray  # (E, len(ERR_FIELDS)) scratch: the row's E_FD sums
    feat: np.ndarray  # (E, N, n_x, 8) sums, or (1, 1, 1, 8) when features are off
    accel_prev: np.ndarray  # (E, N) last step's accelerations (features only; else (1, 1))
    n_cells: np.ndarray  # (E,) int64
    step_in_row: np.ndarray  # (E,) int64
    row_rho: np.ndarray  # (E, n_x) veh/m (latest completed row)
    row_q: np.ndarray  # (E, n_x) veh/s
    row_v: np.ndarray  # (E, n_x) m/s
    row_om: np.ndarray  # (E, n_x) the cell attribute omega the env observes (oracle or data-driven)
    row_om_pred: np.ndarray  # (E, n_x) the predictive attribute omega_pred (module doc)
    row_ok: np.ndarray  # (E, n_x) bool: cell visited
    hist: np.ndarray  # (E, rows_max, n_x, 4): rho, q, v, omega of the episode's rows
    hist_ok: np.ndarray  # (E, rows_max, n_x) bool
    hist_rows: np.ndarray  # (E,) int64
    err: np.ndarray  # (E, len(ERR_FIELDS)) E_FD sums of the episode
    row_stats: np.ndarray  # (E, len(ROW_FIELDS)) the latest row's statistics
    ep_rows: np.ndarray  # (E, len(EP_ROW_FIELDS))
    w_l: np.ndarray  # (E, N) exp(-omega^L)
    ep_kp: np.ndarray  # (1, KERNEL_SLOTS, E) kernel parameters of the episode drivers' mean (the oracle FD)
    ep_length_m: np.ndarray  # (E,) their mean length
    pop_fd: np.ndarray  # (G,) V_pop on the density grid [0, pop_rho_max] (m/s)


class ReconSpec(NamedTuple):
    dx_m: float
    cell_dt_s: float
    dt_s: float
    use_feat: bool
    oracle: bool
    data_driven: bool
    min_speed_mps: float
    law: int
    pop_rho_max: float


def new_recon_arrays(
    n_env: int, n_veh: int, n_x: int, rows_max: int, use_feat: bool, n_grid: int = 1024
) -> ReconArrays:
    z = np.zeros
    f = lambda dtype=np.float64: np.zeros((n_env, n_veh), dtype=dtype, order="F")  # noqa: E731
    from ..micro.laws import KERNEL_SLOTS

    return ReconArrays(
        f(np.int64),
        f(),
        f(),
        f(),
        z((n_env, n_veh, n_x)),
        z((n_env, n_veh, n_x)),
        z((n_env, n_x)),
        z((n_env, n_x)),
        z((n_env, 6, n_x)),
        z((n_env, len(ERR_FIELDS))),
        z((n_env, n_veh, n_x, N_FEATURE_SUMS) if use_feat else (1, 1, 1, N_FEATURE_SUMS)),
        f() if use_feat else z((1, 1), order="F"),
        z(n_env, dtype=np.int64),
        z(n_env, dtype=np.int64),
        z((n_env, n_x)),
        z((n_env, n_x)),
        z((n_env, n_x)),
        z((n_env, n_x)),
        z((n_env, n_x)),
        z((n_env, n_x), dtype=np.bool_),
        z((n_env, rows_max, n_x, 4)),
        z((n_env, rows_max, n_x), dtype=np.bool_),
        z(n_env, dtype=np.int64),
        z((n_env, len(ERR_FIELDS))),
        z((n_env, len(ROW_FIELDS))),
        z((n_env, len(EP_ROW_FIELDS))),
        np.ones((n_env, n_veh), order="F"),
        z((1, KERNEL_SLOTS, n_env)),
        np.full(n_env, 5.0),
        z(n_grid),
    )


def population_fd(sample_params, rho_max_vpm: float, n_grid: int) -> np.ndarray:
    """V_pop on ``n_grid`` densities in [0, rho_max]: the mean over a sample of the population's
    drivers (parameters of any law, 1-D) of their equilibrium speed at the gap 1/rho - l (m/s)."""
    from ..micro.laws import equilibrium_speed_np

    rho = np.linspace(0.0, rho_max_vpm, n_grid)
    with np.errstate(divide="ignore"):
        gap = (
            np.where(rho[:, None] > 0, 1.0 / np.where(rho[:, None] > 0, rho[:, None], 1.0), np.inf)
            - sample_params.length_m[None, :]
        )
    p = sample_params.broadcast((n_grid, sample_params.shape[-1]))
    return equilibrium_speed_np(np.where(np.isfinite(gap), gap, 1e9), p).mean(axis=1)


@njit(cache=True, inline="always")
def _pop_fd(rho, pop_fd, rho_max):  # pragma: no cover - compiled
    """V_pop(rho) by linear interpolation of the table (0 above rho_max)."""
    g = pop_fd.size - 1
    u = rho / rho_max * g
    if not u > 0.0:
        return pop_fd[0]
    if u >= g:
        return pop_fd[g] if u == g else 0.0
    i = int(u)
    w = u - i
    return (1.0 - w) * pop_fd[i] + w * pop_fd[i + 1]


@njit(cache=True, inline="always")
def _edge(g, nc, ring, dx):  # pragma: no cover - compiled
    """Unwrapped position of the far edge of global cell ``g`` (lap g // nc, cell g % nc)."""
    lap = g // nc
    c = g - lap * nc
    return lap * ring + ((c + 1) * dx if c < nc - 1 else ring)


@njit(cache=True, **NO_REFCOUNT)
def start_stream_env(e, rec, pos, accel, ring_length, sp):  # pragma: no cover - compiled
    """Start env ``e``'s first row of streaming at the vehicles' positions ``pos[e]`` (row time 0);
    ``accel[e]`` the accelerations before its first step (the first jerk sample's)."""
    cell_g, edge, t_in, x_in = rec.cell_g, rec.edge_m, rec.t_in_s, rec.x_in_m
    nc = rec.n_cells[e]
    L = ring_length[e]
    dx = sp.dx_m
    for k in range(pos.shape[1]):
        x = pos[e, k]
        lap = np.floor(x / L) if x == x else 0.0
        xr = x - lap * L
        c = int(xr / dx) if xr == xr else 0
        c = min(max(c, 0), nc - 1)
        g = int(lap) * nc + c
        cell_g[e, k] = g
        edge[e, k] = _edge(g, nc, L, dx)
        t_in[e, k] = 0.0
        x_in[e, k] = x
        if sp.use_feat:
            rec.accel_prev[e, k] = accel[e, k]
    clear_row_env(e, rec, sp.use_feat)


@njit(cache=True, inline="always", error_model="numpy")
def _cross_edges(e, k, x, t_step, dt, pos_prev, ring_length, rec, dx):  # pragma: no cover - compiled
    """Close vehicle k of env e's pieces at every cell edge it passed in this step (module doc):
    it moved from ``pos_prev[e, k]`` to ``x`` over the row times [t_step, t_step + dt]."""
    cell_g, edge, t_in, x_in, veh_t, veh_x = rec.cell_g, rec.edge_m, rec.t_in_s, rec.x_in_m, rec.veh_t, rec.veh_x
    nc = rec.n_cells[e]
    L = ring_length[e]
    x0 = pos_prev[e, k]
    rate = dt / (x - x0)
    g = cell_g[e, k]
    ed = edge[e, k]
    ti = t_in[e, k]
    xi = x_in[e, k]
    for _ in range(nc + 1):  # at most one lap: bounded work
        if not x >= ed:
            break
        tc = t_step + (ed - x0) * rate
        c = g % nc
        veh_t[e, k, c] += tc - ti
        veh_x[e, k, c] += ed - xi
        ti = tc
        xi = ed
        g += 1
        ed = _edge(g, nc, L, dx)
    cell_g[e, k] = g
    edge[e, k] = ed
    t_in[e, k] = ti
    x_in[e, k] = xi


@njit(cache=True, error_model="numpy", **NO_REFCOUNT)
def stream_block(ids, lo, hi, live, pos_prev, pos, speed, accel, ring_length, rec, sp):  # pragma: no cover - compiled
    """Add one step of every vehicle of the envs ``ids[lo:hi]`` (ascending) with ``live[e]`` to
    their current rows (module doc), and count the step in ``rec.step_in_row``.

    The edge test runs column by column over the contiguous env range ids[lo] .. ids[hi - 1]
    (as the ring step: envs of the range that are not in ``ids[lo:hi]`` must have ``live`` False):
    one comparison per vehicle on contiguous views, the rare crossings handled one by one."""
    # arrays taken out of the tuple once per block: LLVM does not hoist loads through a tuple
    edge, f, acc_prev, step_in_row = rec.edge_m, rec.feat, rec.accel_prev, rec.step_in_row
    cell_g, n_cells = rec.cell_g, rec.n_cells
    use_feat = sp.use_feat
    n_veh = pos.shape[1]
    dx = sp.dx_m
    dt = sp.dt_s
    if hi <= lo:
        return
    start, stop = ids[lo], ids[hi - 1] + 1
    m = stop - start
    LV = live[start:stop]
    for k in range(n_veh):
        X, ED = pos[start:stop, k], edge[start:stop, k]
        for i in range(m):  # views indexed from 0: no wrap-around selects
            if X[i] >= ED[i] and LV[i]:  # crossed at least one edge in this step (rare)
                e = start + i
                _cross_edges(e, k, X[i], step_in_row[e] * dt, dt, pos_prev, ring_length, rec, dx)
    for t in range(lo, hi):
        e = ids[t]
        if not live[e]:
            continue
        if use_feat:
            nc = n_cells[e]
            for k in range(n_veh):
                c = cell_g[e, k] % nc
                v = speed[e, k]
                a = accel[e, k]
                j = (a - acc_prev[e, k]) / dt
                acc_prev[e, k] = a
                f[e, k, c, 0] += 1.0
                f[e, k, c, 1] += v
                f[e, k, c, 2] += v * v
                f[e, k, c, 3] += a
                f[e, k, c, 4] += a * a
                f[e, k, c, 5] += j
                f[e, k, c, 6] += abs(j)
                f[e, k, c, 7] += j * j
        step_in_row[e] += 1


@njit(cache=True, error_model="numpy", **NO_REFCOUNT)
def complete_row_env(e, rec, pos, ring_length, kp, length, controlled, sp):  # pragma: no cover - compiled
    """Close env ``e``'s row: Edie density, flow, speed per cell, the oracle omega and the
    predictive omega (module doc). ``kp`` / ``length`` the drivers' law parameters, ``controlled``
    (E, N) the AVs."""
    cell_g, t_in, x_in, veh_t, veh_x = rec.cell_g, rec.t_in_s, rec.x_in_m, rec.veh_t, rec.veh_x
    tot_t, tot_x, w_l, step_in_row = rec.tot_t, rec.tot_x, rec.w_l, rec.step_in_row
    row_rho, row_q, row_v, row_om, row_pred, row_ok = (
        rec.row_rho,
        rec.row_q,
        rec.row_v,
        rec.row_om,
        rec.row_om_pred,
        rec.row_ok,
    )
    law = sp.law
    oracle = sp.oracle
    n_veh = pos.shape[1]
    n_x = row_rho.shape[1]
    nc = rec.n_cells[e]
    dx = sp.dx_m
    T_row = sp.cell_dt_s
    pop_fd, rho_max, w_l = rec.pop_fd, sp.pop_rho_max, rec.w_l
    VT, VX = veh_t[e], veh_x[e]  # (N, n_x) of this env: one contiguous block, read vehicle by vehicle
    TT, TX = tot_t[e], tot_x[e]
    for i in range(n_x):
        TT[i] = 0.0
        TX[i] = 0.0
    for k in range(n_veh):  # close the open pieces at the row end (the next row starts here); cell totals
        c = cell_g[e, k] % nc
        VT[k, c] += T_row - t_in[e, k]
        VX[k, c] += pos[e, k] - x_in[e, k]
        t_in[e, k] = 0.0
        x_in[e, k] = pos[e, k]
        for i in range(nc):
            TT[i] += VT[k, i]
            TX[i] += VX[k, i]
    step_in_row[e] = 0
    vf_pop = pop_fd[0]
    # per cell: Edie's fields and V_pop(rho) (acc row 5), then the sums over the drivers present
    # (acc rows 0-4: time-weighted predicted speed, drivers, their free speeds, weights, weighted deviations)
    acc = rec.cell_acc[e]
    for j in range(6):
        for i in range(n_x):
            acc[j, i] = 0.0
    for i in range(n_x):
        width = dx if i < nc - 1 else (ring_length[e] - (nc - 1) * dx if i == nc - 1 else 0.0)
        T = TT[i]
        ok = T > 0.0 and width > 0.0
        row_ok[e, i] = ok
        if not ok:
            row_rho[e, i] = 0.0
            row_q[e, i] = 0.0
            row_v[e, i] = 0.0
            continue
        area = width * T_row
        rho = T / area
        row_rho[e, i] = rho
        row_q[e, i] = TX[i] / area
        row_v[e, i] = TX[i] / T
        acc[5, i] = _pop_fd(rho, pop_fd, rho_max)
    for k in range(n_veh):  # vehicle by vehicle (its parameters once), the cells it was in (in k order per cell)
        kpk = kp[k]
        l_k = length[e, k]
        ctrl = controlled[e, k]
        w = w_l[e, k]
        vf = free_speed(law, kpk, e) if oracle else 0.0
        for i in range(nc):
            t = VT[k, i]
            if t > 0.0 and row_ok[e, i]:
                ve = equilibrium_speed(law, 1.0 / row_rho[e, i] - l_k, kpk, e)
                acc[0, i] += t * (acc[5, i] if ctrl else ve)
                if oracle:
                    acc[1, i] += 1.0
                    acc[2, i] += vf
                    acc[3, i] += w
                    acc[4, i] += w * (VX[k, i] / t - ve)
            VT[k, i] = 0.0  # consumed: the next row's sums start at zero
            VX[k, i] = 0.0
    for i in range(n_x):
        if not row_ok[e, i]:
            row_om[e, i] = 0.0
            row_pred[e, i] = 0.0
            continue
        row_pred[e, i] = vf_pop + acc[0, i] / TT[i] - acc[5, i]
        if oracle:
            row_om[e, i] = acc[2, i] / acc[1, i] + acc[4, i] / acc[3, i] if acc[1, i] > 0 else 0.0


@njit(cache=True, error_model="numpy", **NO_REFCOUNT)
def finish_row_env(e, rec, record, sp):  # pragma: no cover - compiled
    """Row statistics, the episode history and the E_FD sums of env ``e`` (module doc)."""
    row_rho, row_q, row_v, row_om, row_pred, row_ok = (
        rec.row_rho,
        rec.row_q,
        rec.row_v,
        rec.row_om,
        rec.row_om_pred,
        rec.row_ok,
    )
    hist, hist_ok, row_stats, err = rec.hist, rec.hist_ok, rec.row_stats, rec.err
    law = sp.law
    min_speed = sp.min_speed_mps
    n_x = row_rho.shape[1]
    rows_max = hist.shape[1]
    vf_pop = rec.pop_fd[0]
    ep_kp = rec.ep_kp[0]
    vf_ep = free_speed(law, ep_kp, e)
    l_ep = rec.ep_length_m[e]
    n = 0.0
    sv = 0.0
    sv2 = 0.0
    so = 0.0
    so2 = 0.0
    dev2 = 0.0
    row_err = rec.row_err_acc[e]
    for j in range(row_err.size):
        row_err[j] = 0.0
    for i in range(n_x):
        if row_ok[e, i]:
            n += 1.0
            rho = row_rho[e, i]
            v = row_v[e, i]
            o = row_om[e, i]
            sv += v
            sv2 += v * v
            so += o
            so2 += o * o
            v1 = _pop_fd(rho, rec.pop_fd, sp.pop_rho_max)
            dev2 += (v - v1) * (v - v1)
            v_pred = max(v1 + row_pred[e, i] - vf_pop, 0.0)
            v_ep = equilibrium_speed(law, 1.0 / rho - l_ep, ep_kp, e)
            v_or = o * v_ep if sp.data_driven else max(v_ep + o - vf_ep, 0.0)
            efd_accumulate(v_pred, v, min_speed, row_err, ERR.pred_sq)
            efd_accumulate(v1, v, min_speed, row_err, ERR.fd1_sq)
            efd_accumulate(v_or, v, min_speed, row_err, ERR.oracle_sq)
    if record:
        for j in range(row_err.size):
            err[e, j] += row_err[j]
    if n > 0:
        mv = sv / n
        mo = so / n
        row_stats[e, ROW.wave_std_mps] = np.sqrt(max(sv2 / n - mv * mv, 0.0))
        row_stats[e, ROW.omega_std] = np.sqrt(max(so2 / n - mo * mo, 0.0))
        row_stats[e, ROW.fd_dev_mps] = np.sqrt(dev2 / n)
    else:
        row_stats[e, ROW.wave_std_mps] = 0.0
        row_stats[e, ROW.omega_std] = 0.0
        row_stats[e, ROW.fd_dev_mps] = 0.0
    for col, s in ((ROW.recon_pct, ERR.pred_sq), (ROW.recon_1d_pct, ERR.fd1_sq), (ROW.recon_oracle_pct, ERR.oracle_sq)):
        row_stats[e, col] = np.sqrt(row_err[s] / row_err[s + 1]) * 100.0 if row_err[s + 1] > 0 else 0.0
    if not record:
        return
    rec.ep_rows[e, EP_ROW.rows] += 1.0
    rec.ep_rows[e, EP_ROW.omega_std_sum] += row_stats[e, ROW.omega_std]
    r = rec.hist_rows[e]
    if r < rows_max:
        for i in range(n_x):
            hist[e, r, i, 0] = row_rho[e, i]
            hist[e, r, i, 1] = row_q[e, i]
            hist[e, r, i, 2] = row_v[e, i]
            hist[e, r, i, 3] = row_om[e, i]
            hist_ok[e, r, i] = row_ok[e, i]
        rec.hist_rows[e] = r + 1


@njit(cache=True, **NO_REFCOUNT)
def clear_row_env(e, rec, use_feat):  # pragma: no cover - compiled
    """Zero env ``e``'s per-vehicle cell sums and feature sums: its next row starts (after a
    completed row has been finished; :func:`complete_row_env` already consumed the cell sums)."""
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
def _stream_all(pos_prev, pos, speed, accel, ring_length, rec, sp, kp, length, controlled, steps_per_row):
    # pragma: no cover - compiled
    ids = np.arange(pos.shape[0])
    live = np.ones(pos.shape[0], dtype=np.bool_)
    stream_block(ids, 0, ids.size, live, pos_prev, pos, speed, accel, ring_length, rec, sp)
    for e in range(pos.shape[0]):
        if rec.step_in_row[e] >= steps_per_row:
            complete_row_env(e, rec, pos, ring_length, kp, length, controlled, sp)
            finish_row_env(e, rec, True, sp)
            clear_row_env(e, rec, sp.use_feat)


@njit(cache=True)
def start_streams(ids, rec, pos, accel, ring_length, sp):  # pragma: no cover - compiled
    """:func:`start_stream_env` for every env of ``ids``."""
    for e in ids:
        start_stream_env(e, rec, pos, accel, ring_length, sp)


class StreamingRecon:
    """The streaming reconstruction on its own, for any batch of ring trajectories (tests, tools).

    ``StreamingRecon(ring_length_m (E,), params, dx_m=, cell_dt_s=, dt_s=, rows_max=)`` then
    ``push(pos_prev, pos, speed, accel, accel_prev)`` once per step (rows start at the first
    push's ``pos_prev``); completed rows are in :attr:`rec` (``hist``, ``row_*``). Oracle omega
    from ``params`` (an (E, N) parameter object of any law, also the population of ``pop_fd``)
    and ``omega_L`` (E, N)."""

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
        law = law_of_params(params)
        self.ring = ring
        self.steps_per_row = int(round(cell_dt_s / dt_s))
        n_x = int(np.ceil(ring.max() / dx_m - 1e-9))
        self.rec = new_recon_arrays(E, N, n_x, rows_max, features)
        self.rec.n_cells[:] = np.ceil(ring / dx_m - 1e-9).astype(np.int64)
        self.rec.w_l[:] = np.exp(-np.broadcast_to(omega_L, (E, N)))
        mean = {f: getattr(params, f).mean(axis=1, keepdims=True) for f in law.fields}
        self.rec.ep_kp[:] = kernel_params(law.make_params(mean, params.length_m.mean(axis=1, keepdims=True)))
        self.rec.ep_length_m[:] = params.length_m.mean(axis=1)
        rho_max = 1.0 / float(params.length_m.min())
        self.rec.pop_fd[:] = population_fd(_flat(params), rho_max, self.rec.pop_fd.size)
        self.sp = ReconSpec(
            float(dx_m), float(cell_dt_s), float(dt_s), bool(features), True, False, 0.5, law.code, rho_max
        )
        self._kp = kernel_params(params)
        self._length = np.asfortranarray(params.length_m)
        self._controlled = np.zeros((E, N), dtype=np.bool_, order="F")
        self._started = False

    def push(self, pos_prev, pos, speed, accel, accel_prev) -> None:
        c = lambda a: np.asfortranarray(a, dtype=np.float64)  # noqa: E731
        if not self._started:
            start_streams(np.arange(self.ring.size), self.rec, c(pos_prev), c(accel_prev), self.ring, self.sp)
            self._started = True
        _stream_all(
            c(pos_prev),
            c(pos),
            c(speed),
            c(accel),
            self.ring,
            self.rec,
            self.sp,
            self._kp,
            self._length,
            self._controlled,
            self.steps_per_row,
        )


def _flat(params):
    """The drivers of all envs of an (E, N) parameter object as one 1-D population sample."""
    law = law_of_params(params)
    return law.make_params({f: getattr(params, f).ravel() for f in law.fields}, params.length_m.ravel())
