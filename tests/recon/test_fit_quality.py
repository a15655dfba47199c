"""Bound flags, sensitivities and variance-normalised errors of calibrated fits."""

import numpy as np
import pytest

from gsom_env.micro.synthetic import synthetic_pairs_table
from gsom_env.recon.calibrate import errors_pct, objectives, rollout
from gsom_env.recon.fit_quality import fit_quality
from gsom_env.recon.pairing import extract_pairs


def _pair(params, **kw):
    return extract_pairs(synthetic_pairs_table(np.atleast_2d(params), **kw))


def test_errors_follow_their_definitions():
    p = np.array([[1.2, 0.4, 3.0, 1.2, 20.0]])
    pairs = _pair(p, position_noise_m=0.3, speed_noise_mps=0.2, seed=1)
    q = fit_quality(pairs, p, objectives(pairs, p[:, None, :])[:, 0]).iloc[0]
    x, v = rollout(pairs, p)
    n = pairs.n[0]
    s = pairs.gap_m[0, 1:n]
    s_hat = (pairs.leader_x_m - x - pairs.leader_length_m[:, None])[0, 1:n]
    vv, v_hat = pairs.follower_v_mps[0, 1:n], v[0, 1:n]
    assert q["E_s_var_pct"] == pytest.approx(np.sum((s_hat - s) ** 2) / np.sum((s - s.mean()) ** 2) * 100, rel=1e-9)
    assert q["E_v_var_pct"] == pytest.approx(np.sum((v_hat - vv) ** 2) / np.sum((vv - vv.mean()) ** 2) * 100, rel=1e-9)
    assert q["rmse_s_m"] == pytest.approx(np.sqrt(np.mean((s_hat - s) ** 2)), rel=1e-9)
    e_s, _ = errors_pct(pairs, p)
    assert q["E_s_var_pct"] > e_s[0]  # sum of squares about the mean < sum of squares


def test_bound_flags_name_the_parameter_and_side():
    p = np.array([[20.0, 0.0, 3.0, 1.2, 20.0]])  # tau on its upper, beta on its lower bound
    pairs = _pair(p)
    q = fit_quality(pairs, p, objectives(pairs, p[:, None, :])[:, 0]).iloc[0]
    assert q["at_bound"] == "tau_s:upper,beta_per_s:lower" and q["n_at_bound"] == 2
    assert np.isfinite(q["sens_tau_s"])  # one side of the bound is still in the box


def test_sensitivity_tells_identified_from_unidentified_parameters():
    # V_f = 45 m/s is never reached behind a leader that never exceeds 26 m/s: J does not see it
    p = np.array([[1.2, 0.4, 3.0, 1.2, 45.0]])
    pairs = _pair(p, position_noise_m=0.2, speed_noise_mps=0.1, seed=2)
    q = fit_quality(pairs, p, objectives(pairs, p[:, None, :])[:, 0]).iloc[0]
    assert abs(q["sens_v_free_mps"]) < 1e-9
    assert q["sens_s0_m"] > 1e-2 and q["sens_T_s"] > 1e-2
