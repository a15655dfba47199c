"""Synthetic car-following data with known OVM or IDM parameters (for recovery tests and benchmarks).

The leader drives a rich speed profile: two superposed oscillations (periods 60 s and 23 s)
around 12 m/s, a fast cruise at 26 m/s (the follower falls back beyond its critical gap and
reaches V_f), and a full stop (the follower closes to near s0), smoothed over 3 s. Followers
with the given parameters of the given law are simulated behind it
(:func:`gsom_env.micro.follow.follow_leader`) from equilibrium (at the leader's first speed,
below 0.95 of v0 for IDM, whose equilibrium gap at v0 is infinite). Optional Gaussian measurement noise is added to the followers' recorded
positions and speeds (not to the dynamics).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .follow import follow_leader

__all__ = ["leader_profile", "synthetic_pairs_table"]


def leader_profile(duration_s: float = 300.0, dt_s: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """(time_s, speed_mps) of the leader."""
    t = np.arange(0.0, duration_s + 1e-9, dt_s)
    v = 12 + 8 * np.sin(2 * np.pi * t / 60) + 6 * np.sin(2 * np.pi * t / 23 + 1.0)
    frac = t / duration_s
    v = np.where((frac > 0.40) & (frac < 0.50), 26.0, v)
    v = np.where((frac > 0.667) & (frac < 0.717), 0.0, v)
    w = max(1, int(round(3.0 / dt_s)))
    v = np.convolve(np.pad(v, (w // 2, w - 1 - w // 2), mode="edge"), np.ones(w) / w, mode="valid")
    return t, np.clip(v, 0.0, None)


def synthetic_pairs_table(
    params,
    *,
    duration_s: float = 300.0,
    dt_s: float = 0.1,
    position_noise_m: float = 0.0,
    speed_noise_mps: float = 0.0,
    seed: int = 0,
    length_m: float = 5.0,
    law: str = "ovm",
) -> pd.DataFrame:
    """Trajectory table with one (leader ``l{m}``, follower ``f{m}``) pair per parameter row.

    ``params`` is (M, F): the law's fields in its order (``gsom_env.micro.laws.LAWS[law].fields``;
    OVM: tau_s, beta_per_s, s0_m, time_gap_s, v_free_mps; IDM: v_free_mps, time_gap_s, s0_m,
    a_mps2, b_mps2, delta).
    """
    from .laws import equilibrium_gap_np, law_by_name

    spec = law_by_name(law)
    params = np.atleast_2d(np.asarray(params, dtype=np.float64))
    if params.ndim != 2 or params.shape[1] != len(spec.fields):
        raise ValueError(f"params must be (M, {len(spec.fields)}: {', '.join(spec.fields)}), got {params.shape}")
    rng = np.random.default_rng(seed)
    t, vl = leader_profile(duration_s, dt_s)
    xl = 200.0 + np.concatenate([[0.0], np.cumsum(0.5 * (vl[1:] + vl[:-1]) * dt_s)])
    M = params.shape[0]
    if law == "ovm":
        v0 = np.minimum(vl[0], params[:, 4])
        x0 = xl[0] - length_m - (params[:, 2] + params[:, 3] * v0)
    else:
        p = spec.make_params({f: params[:, i] for i, f in enumerate(spec.fields)}, length_m)
        v0 = np.minimum(vl[0], 0.95 * p.v_free_mps)
        x0 = xl[0] - length_m - equilibrium_gap_np(v0, p)
    xf, vf = follow_leader(params, x0, v0, np.tile(xl, (M, 1)), np.tile(vl, (M, 1)), length_m, dt_s=dt_s, law=law)
    frames = []
    for m in range(M):
        frames.append(
            pd.DataFrame(
                {
                    "vehicle_id": f"f{m}",
                    "time_s": t,
                    "position_m": xf[m] + rng.normal(0, position_noise_m, t.size),
                    "speed_mps": vf[m] + rng.normal(0, speed_noise_mps, t.size),
                    "length_m": length_m,
                    "leader_id": f"l{m}",
                    "vehicle_type": "HV",
                }
            )
        )
        frames.append(
            pd.DataFrame(
                {
                    "vehicle_id": f"l{m}",
                    "time_s": t,
                    "position_m": xl,
                    "speed_mps": vl,
                    "length_m": length_m,
                    "leader_id": None,
                    "vehicle_type": "HV",
                }
            )
        )
    return pd.concat(frames, ignore_index=True)
