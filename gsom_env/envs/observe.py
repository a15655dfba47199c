"""Observation kernel of the ring env (compiled, all envs and AV slots in one pass).

Per AV slot (fixed slot count; absent slots are zero):

- ``local`` (3, Flow's ring PO env): v / v_max in [0, 1]; (v_leader - v) / v_max in [-1, 1];
  gap / L_max in [0, 1] (v_max: the task's speed scale ``EnvConfig.speed_scale``, which the
  failsafe also caps the AV speed at; L_max: config ``gap_scale_m``, default the longest ring).
- ``macro`` (6K): for the AV's own cell and K - 1 cells downstream, then K cells upstream, of the
  latest completed cell row: density / rho_jam in [0, 1] (rho_jam = 1 / vehicle length),
  speed / v_max in [0, 1], omega / omega_scale in [-1, 1]. A cell no vehicle visited reads
  (0, 1, 0): empty, free speed, no attribute.
- ``local+macro``: both (3 + 6K).
- ``global``: local (3) plus the whole latest row (3 n_x_max values, rotated so it starts at the
  AV's cell, padded with (0, 1, 0) beyond the ring's cells).
- with ``obs_mean_speed_s`` > 0, one more value per slot: the AV's own mean speed over that
  window / v_max in [0, 1] (the memory PI with saturation keeps: over the speeds seen since the
  episode started until the window is full; off by default);
- when the AV count varies per episode, one more value per slot: 1 if the slot holds an AV.

Every value is clipped to its bounds, so the Box is honest.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..jitopts import NO_REFCOUNT

__all__ = ["OBS_MODES", "observe_block", "slot_size", "obs_bounds"]

OBS_MODES = {"local": 0, "macro": 1, "local+macro": 2, "global": 3}


def slot_size(mode: str, k: int, n_x_max: int, present_flag: bool, mean_speed: bool = False) -> int:
    base = {"local": 3, "macro": 6 * k, "local+macro": 3 + 6 * k, "global": 3 + 3 * n_x_max}[mode]
    return base + int(mean_speed) + int(present_flag)


def obs_bounds(
    mode: str, k: int, n_x_max: int, present_flag: bool, mean_speed: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of one AV slot."""
    lo, hi = [], []
    if mode in ("local", "local+macro", "global"):
        lo += [0.0, -1.0, 0.0]
        hi += [1.0, 1.0, 1.0]
    cells = 2 * k if mode in ("macro", "local+macro") else (n_x_max if mode == "global" else 0)
    lo += [0.0, 0.0, -1.0] * cells
    hi += [1.0, 1.0, 1.0] * cells
    if mean_speed:
        lo.append(0.0)
        hi.append(1.0)
    if present_flag:
        lo.append(0.0)
        hi.append(1.0)
    return np.array(lo, dtype=np.float32), np.array(hi, dtype=np.float32)


@njit(cache=True, inline="always")
def _clip(x, lo, hi):  # pragma: no cover - compiled
    return lo if x < lo else (hi if x > hi else x)


@njit(cache=True, error_model="numpy", **NO_REFCOUNT)
def observe_block(ids, lo, hi, mask, r, av, rec, out, sp, dx):  # pragma: no cover - compiled
    """Write the observation rows ``out[e]`` of the envs ``ids[lo:hi]`` with ``mask[e]`` (module
    doc); ``dx`` the cell length (m)."""
    pos, speed, gap = r.position_m, r.speed_mps, r.gap_m
    av_idx, mem_mean = av.av_idx, av.mem_mean
    row_rho, row_v, row_om, row_ok, n_cells = rec.row_rho, rec.row_v, rec.row_om, rec.row_ok, rec.n_cells
    ring_length = r.ring_length_m
    n_slot = av_idx.shape[1]
    n_veh = pos.shape[1]
    n_x_max = row_rho.shape[1]
    per = out.shape[1] // n_slot
    inv_dx = 1.0 / dx
    for tt in range(lo, hi):
        e = ids[tt]
        if not mask[e]:
            continue
        L = ring_length[e]
        nc = n_cells[e]
        mode = sp.obs_mode
        k = sp.macro_cells
        v_max = sp.v_scale
        for s in range(n_slot):
            base = s * per
            j = av_idx[e, s]
            if j < 0:
                for q in range(per):
                    out[e, base + q] = 0.0
                continue
            o = base
            if mode != 1:
                ld = j + 1 if j + 1 < n_veh else 0
                v = speed[e, j]
                out[e, o] = _clip(v / v_max, 0.0, 1.0)
                out[e, o + 1] = _clip((speed[e, ld] - v) / v_max, -1.0, 1.0)
                out[e, o + 2] = _clip(gap[e, j] / sp.gap_scale, 0.0, 1.0)
                o += 3
            if mode != 0:
                x = pos[e, j]
                xr = x - np.floor(x / L) * L
                c = int(xr * inv_dx) if xr == xr else 0
                if c >= nc:
                    c = nc - 1
                if c < 0:
                    c = 0
                count = n_x_max if mode == 3 else 2 * k
                for m in range(count):
                    valid_slot = True
                    if mode == 3:
                        cell = c + m
                        valid_slot = m < nc
                    elif m < k:
                        cell = c + m
                    else:
                        cell = c - (m - k + 1)
                    while cell >= nc:  # cell mod nc (within a lap or two: cheaper than an integer division)
                        cell -= nc
                    while cell < 0:
                        cell += nc
                    if valid_slot and row_ok[e, cell]:
                        out[e, o] = _clip(row_rho[e, cell] / sp.rho_jam, 0.0, 1.0)
                        out[e, o + 1] = _clip(row_v[e, cell] / v_max, 0.0, 1.0)
                        out[e, o + 2] = _clip(row_om[e, cell] / sp.om_scale, -1.0, 1.0)
                    else:
                        out[e, o] = 0.0
                        out[e, o + 1] = 1.0
                        out[e, o + 2] = 0.0
                    o += 3
            if sp.use_mean_speed:
                out[e, o] = _clip(mem_mean[e, s] / v_max, 0.0, 1.0)
                o += 1
            if sp.present_flag:
                out[e, o] = 1.0
