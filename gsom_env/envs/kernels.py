"""Compiled per-step and per-row work of the ring core (see :mod:`gsom_env.envs.core` for the
definitions these implement): cell-row completion with the oracle cell omega (DESIGN 2.5),
row statistics and the analytic-FD reconstruction errors, and the per-step reward terms and
episode statistics. All loops are over arrays; nothing per vehicle runs in Python."""

from __future__ import annotations

import numpy as np
from numba import njit

from ..micro.ring import _step_kernel
from ..recon.streaming import stream_step

__all__ = ["row_fields", "row_finish", "step_stats", "warmup", "clear_rows"]


@njit(cache=True)
def clear_rows(ids, tot_t, tot_x, veh_t, veh_x, feat, use_feat, step_in_row):  # pragma: no cover - compiled
    """Zero the cell accumulators of envs ``ids`` (start their next row)."""
    for e in ids:
        tot_t[e, :] = 0.0
        tot_x[e, :] = 0.0
        veh_t[e, :, :] = 0.0
        veh_x[e, :, :] = 0.0
        if use_feat:
            feat[e, :, :, :] = 0.0
        step_in_row[e] = 0


@njit(cache=True, error_model="numpy")
def row_fields(ids, tot_t, tot_x, veh_t, veh_x, vf, s0, tg, ln, w_l, ring, n_cells, dx, cell_dt, oracle,
               row_rho, row_q, row_v, row_om, row_ok):  # pragma: no cover - compiled
    """Edie density, flow, speed of the finished row of envs ``ids``, and (``oracle``) omega:
    mean V_f of the cell's vehicles + sum w_k (V_k - V_opt,k(1/rho - l_k)) / sum w_k, w = exp(-omega^L)."""
    n_veh = veh_t.shape[1]
    for e in ids:
        nc = n_cells[e]
        for i in range(row_rho.shape[1]):
            width = dx if i < nc - 1 else (ring[e] - (nc - 1) * dx if i == nc - 1 else 0.0)
            T = tot_t[e, i]
            ok = T > 0.0 and width > 0.0
            row_ok[e, i] = ok
            if not ok:
                row_rho[e, i] = 0.0
                row_q[e, i] = 0.0
                row_v[e, i] = 0.0
                row_om[e, i] = 0.0
                continue
            area = width * cell_dt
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
                        gap = 1.0 / rho - ln[e, k]
                        vd = min(max((gap - s0[e, k]) / tg[e, k], 0.0), vf[e, k])
                        w = w_l[e, k]
                        cnt += 1.0
                        s_vf += vf[e, k]
                        s_w += w
                        s_dev += w * (vk - vd)
                row_om[e, i] = s_vf / cnt + s_dev / s_w if cnt > 0 else 0.0


@njit(cache=True, error_model="numpy")
def row_finish(ids, row_rho, row_q, row_v, row_om, row_ok, n_cells, pop, hist, hist_ok, hist_rows, record,
               analytic_err, data_driven, wave_std, omega_spread, err, min_speed):  # pragma: no cover - compiled
    """Row statistics (std of cell speeds, of omega), the episode history, and E_FD sums of the
    analytic population FDs: V1 = V_opt(1/rho - l) of the mean s0, T, V_f, l; V2 = V1 + (omega -
    mean V_f) (oracle omega) or omega V1 (data-driven omega)."""
    n_x = row_rho.shape[1]
    rows_max = hist.shape[1]
    for e in ids:
        n = 0.0
        sv = 0.0
        sv2 = 0.0
        so = 0.0
        so2 = 0.0
        for i in range(n_x):
            if row_ok[e, i]:
                n += 1.0
                v = row_v[e, i]
                o = row_om[e, i]
                sv += v
                sv2 += v * v
                so += o
                so2 += o * o
        if n > 0:
            mv = sv / n
            mo = so / n
            wave_std[e] = np.sqrt(max(sv2 / n - mv * mv, 0.0))
            omega_spread[e] = np.sqrt(max(so2 / n - mo * mo, 0.0))
        else:
            wave_std[e] = 0.0
            omega_spread[e] = 0.0
        if not record:
            continue
        r = hist_rows[e]
        if r < rows_max:
            for i in range(n_x):
                hist[e, r, i, 0] = row_rho[e, i]
                hist[e, r, i, 1] = row_q[e, i]
                hist[e, r, i, 2] = row_v[e, i]
                hist[e, r, i, 3] = row_om[e, i]
                hist_ok[e, r, i] = row_ok[e, i]
            hist_rows[e] = r + 1
        if analytic_err:
            s0, tg, vfm, lm = pop[e, 0], pop[e, 1], pop[e, 2], pop[e, 3]
            for i in range(n_x):
                v = row_v[e, i]
                if row_ok[e, i] and v >= min_speed:
                    rho = row_rho[e, i]
                    v1 = min(max((1.0 / rho - lm - s0) / tg, 0.0), vfm)
                    if data_driven:
                        v2 = row_om[e, i] * v1
                    else:
                        v2 = max(v1 + row_om[e, i] - vfm, 0.0)
                    d2 = (v2 - v) / v
                    d1 = (v1 - v) / v
                    err[e, 0] += d2 * d2
                    err[e, 1] += 1.0
                    err[e, 2] += d1 * d1
                    err[e, 3] += 1.0


@njit(cache=True, error_model="numpy")
def step_stats(speed, accel, accel_prev, av_idx, step_distance, terminated, wave_std, omega_spread, min_gap,
               weights, dt, v_max, om_scale, max_decel, v_eq, terms, reward, ep_steps, ep_speed, ep_std, ep_min_gap,
               ep_abs_acc, ep_abs_jerk):  # pragma: no cover - compiled
    """Reward terms and the running episode statistics of every env."""
    n_env, n_veh = speed.shape
    n_slot = av_idx.shape[1]
    for e in range(n_env):
        s = 0.0
        s2 = 0.0
        dev2 = 0.0
        ve = v_eq[e]
        for k in range(n_veh):
            v = speed[e, k]
            s += v
            s2 += v * v
            dev2 += (v - ve) * (v - ve)
        m = s / n_veh
        std = np.sqrt(max(s2 / n_veh - m * m, 0.0))
        mean_speed = step_distance[e] / (n_veh * dt)
        na = 0
        pen = 0.0
        aa = 0.0
        jj = 0.0
        for q in range(n_slot):
            j = av_idx[e, q]
            if j >= 0:
                a = accel[e, j]
                na += 1
                pen += (a / max_decel) ** 2
                aa += abs(a)
                jj += abs(a - accel_prev[e, j]) / dt
        if na > 0:
            pen /= na
            aa /= na
            jj /= na
        terms[e, 0] = weights[0] * mean_speed / v_max
        terms[e, 1] = -weights[1] * wave_std[e] / v_max
        terms[e, 2] = -weights[2] * omega_spread[e] / om_scale
        terms[e, 3] = -weights[3] * pen
        terms[e, 4] = -weights[4] * (1.0 if terminated[e] else 0.0)
        norm = np.sqrt(n_veh) * ve
        terms[e, 5] = weights[5] * max(norm - np.sqrt(dev2), 0.0) / norm if norm > 0 else 0.0
        reward[e] = terms[e, 0] + terms[e, 1] + terms[e, 2] + terms[e, 3] + terms[e, 4] + terms[e, 5]
        ep_steps[e] += 1.0
        ep_speed[e] += mean_speed
        ep_std[e] += std
        if min_gap[e] < ep_min_gap[e]:
            ep_min_gap[e] = min_gap[e]
        ep_abs_acc[e] += aa
        ep_abs_jerk[e] += jj


@njit(cache=True, error_model="numpy")
def warmup(pos, speed, accel, gap, inv_tau, beta, s0, inv_tg, vf, length, ring, controlled, ext, noise_seq,
           use_noise, amin, amax, dt, n_plain, n_stream, collided, min_gap, lead_x, lead_v, n_cells, dx, tot_t,
           tot_x, veh_t, veh_x, feat, use_feat, dist, pos_prev, accel_prev):  # pragma: no cover - compiled
    """``n_plain`` ring steps, then ``n_stream`` steps streamed into the cell accumulators."""
    for s in range(n_plain + n_stream):
        noise = noise_seq[s] if use_noise else noise_seq[0]
        if s >= n_plain:
            pos_prev[:] = pos
            accel_prev[:] = accel
        _step_kernel(pos, speed, accel, gap, inv_tau, beta, s0, inv_tg, vf, length, ring, controlled, ext, noise,
                     amin, amax, dt, collided, min_gap, lead_x, lead_v, use_noise, False)
        if s >= n_plain:
            stream_step(pos_prev, pos, speed, accel, accel_prev, ring, n_cells, dx, dt, tot_t, tot_x, veh_t, veh_x,
                        feat, use_feat, dist)
