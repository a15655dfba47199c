"""Readable references for the env kernels (plain numpy / Python loops, from the definitions in
gsom_env.envs.reward, gsom_env.envs.observe and gsom_env.envs.actions)."""

import numpy as np

from gsom_env.envs.reward import REWARD_TERMS
from gsom_env.recon.streaming import ROW


def reward_terms_reference(core):
    """The weighted reward terms, from the core's state after a step."""
    n = core.N
    sp = core.spec
    r, av, rec = core.ring, core.av, core.recon
    mean_speed = r.step_distance_m / (n * core.dt)
    out = np.zeros((core.E, len(REWARD_TERMS)))
    for e in range(core.E):
        avs = [(q, j) for q, j in enumerate(av.av_idx[e]) if j >= 0]
        pen = np.mean([(r.accel_mps2[e, j] / sp.max_decel) ** 2 for _, j in avs]) if avs else 0.0
        fs = np.mean([abs(av.commanded[e, q] - av.ext_accel[e, j]) / sp.max_decel for q, j in avs]) if avs else 0.0
        fs = fs if sp.external else 0.0
        act2 = np.mean([abs(np.clip(av.actions[e, q], -1, 1)) for q, _ in avs]) if avs else 0.0
        target = np.full(n, core.episode.v_eq[e])
        uni = max(np.linalg.norm(target) - np.linalg.norm(r.speed_mps[e] - target), 0) / np.linalg.norm(target)
        vn = core.episode.v_eq[e] if sp.norm_by_equilibrium and core.episode.v_eq[e] > 0 else sp.v_scale
        short = []  # the time_gap term: shortfall below 0.8 s at v > 1 m/s, 0 otherwise
        for _, j in avs:
            v = r.speed_mps[e, j]
            short.append(max(0.0, 0.8 - r.gap_m[e, j] / v) / 0.8 if v > 1.0 else 0.0)
        ref = {
            "speed": mean_speed[e] / vn,
            "wave": -rec.row_stats[e, ROW.wave_std_mps] / vn,
            "heterogeneity": -rec.row_stats[e, ROW.omega_std] / sp.om_scale,
            "accel": -pen,
            "collision": -float(core.terminated[e]),
            "uniformity": uni,
            "failsafe": -fs,
            "recon": -rec.row_stats[e, ROW.recon_pct] / 100.0,
            "fd_spread": -rec.row_stats[e, ROW.fd_dev_mps] / vn,
            "speed_std": -r.speed_mps[e].std() / vn,
            "action": -act2,
            "time_gap": -float(np.mean(short)) if short else 0.0,
        }
        out[e] = [ref[t] for t in REWARD_TERMS]  # a registered term without a reference here fails
    return out * sp.weights


def observe_reference(core):
    """The observation of every env from the core's state (gsom_env.envs.observe, per slot)."""
    sp, r, av, rec = core.spec, core.ring, core.av, core.recon
    E, slots = av.av_idx.shape
    per = core.slot_dim
    out = np.zeros((E, slots * per), dtype=np.float32)
    K = sp.macro_cells
    for e in range(E):
        L, nc = r.ring_length_m[e], rec.n_cells[e]
        for s in range(slots):
            j = av.av_idx[e, s]
            if j < 0:
                continue
            vals = []
            if sp.obs_mode != 1:  # local
                v = r.speed_mps[e, j]
                vl = r.speed_mps[e, (j + 1) % core.N]
                vals += [
                    np.clip(v / sp.v_scale, 0, 1),
                    np.clip((vl - v) / sp.v_scale, -1, 1),
                    np.clip(r.gap_m[e, j] / sp.gap_scale, 0, 1),
                ]
            if sp.obs_mode != 0:
                c = min(int((r.position_m[e, j] % L) / core.dx), nc - 1)
                if sp.obs_mode == 3:
                    cells = [(c + m) % nc if m < nc else None for m in range(core.nx_max)]
                else:
                    cells = [(c + m) % nc for m in range(K)] + [(c - m - 1) % nc for m in range(K)]
                for cell in cells:
                    if cell is not None and rec.row_ok[e, cell]:
                        vals += [
                            np.clip(rec.row_rho[e, cell] / sp.rho_jam, 0, 1),
                            np.clip(rec.row_v[e, cell] / sp.v_scale, 0, 1),
                            np.clip(rec.row_om[e, cell] / sp.om_scale, -1, 1),
                        ]
                    else:
                        vals += [0.0, 1.0, 0.0]
            if sp.use_mean_speed:
                vals.append(np.clip(av.mem_mean[e, s] / sp.v_scale, 0, 1))
            if sp.present_flag:
                vals.append(1.0)
            out[e, s * per : (s + 1) * per] = vals
    return out
