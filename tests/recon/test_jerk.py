import numpy as np
import pytest

from gsom_env.recon.jerk import attribute_from_segments, jerk_attribute, jerk_from_speed, jerk_window, segment_stats


def test_savgol_jerk_is_exact_for_cubic_speed():
    dt = 0.1
    t = np.arange(0, 20, dt)
    v = 5 + 0.3 * t + 0.02 * t**2 - 0.001 * t**3  # jerk = 0.04 - 0.006 t
    np.testing.assert_allclose(jerk_from_speed(v, dt), 0.04 - 0.006 * t, atol=1e-9)


def test_segment_statistics_of_a_known_jerk_signal():
    # jerk +-c alternating: mean |j| = c, std = c in every segment
    j = np.tile([0.5, -0.5], 500)
    c_abs, c_std = segment_stats(j, 100)
    np.testing.assert_allclose(c_abs, 0.5)
    np.testing.assert_allclose(c_std, 0.5)


def test_omega_and_constancy_error_follow_the_definition():
    c_abs = np.array([0.2, 0.4, 0.6, 0.8, 1.0])
    c_std = 0.05 + 1.2 * c_abs + np.array([0.01, -0.02, 0.015, 0.0, -0.005])
    att = attribute_from_segments(c_abs, c_std)
    b, a = np.polyfit(c_abs, c_std, 1)
    w_i = (c_std - a) / c_abs
    assert att.a == pytest.approx(a) and att.b == pytest.approx(b)
    np.testing.assert_allclose(att.omega_i, w_i)
    assert att.omega_L == pytest.approx(w_i.mean())
    assert att.CE_pct == pytest.approx(np.mean(((w_i - w_i.mean()) / w_i.mean()) ** 2) * 100)
    assert att.corr > 0.99
    # a perfectly linear C_std(C_absave) is perfectly constant: omega^L = b, CE = 0
    exact = attribute_from_segments(c_abs, 0.05 + 1.2 * c_abs)
    assert exact.omega_L == pytest.approx(1.2) and exact.CE_pct == pytest.approx(0, abs=1e-20)


def test_gaussian_jerk_gives_the_gaussian_ratio():
    # speed whose jerk is white Gaussian noise of varying level: std / mean|j| = sqrt(pi / 2)
    rng = np.random.default_rng(0)
    level = np.repeat(rng.uniform(0.2, 1.0, 40), 200)
    jerk = rng.normal(0, 1, level.size) * level
    # savgol smooths, so feed the statistics directly: the definition is about the jerk signal
    c_abs, c_std = segment_stats(jerk, 200)
    att = attribute_from_segments(c_abs, c_std)
    assert att.omega_L == pytest.approx(np.sqrt(np.pi / 2), rel=0.05)
    assert att.CE_pct < 2.0


def test_constant_speed_and_short_records_get_a_status():
    t = np.arange(0, 100, 0.1)
    assert jerk_attribute(t, np.full(t.size, 12.0)).status == "constant_speed"
    assert jerk_attribute(t[:150], 10 + np.sin(t[:150])).status == "too_short"
    v = 10 + np.sin(t)
    v[7] = np.nan
    assert jerk_attribute(t, v).status == "nan_samples"
    ok = jerk_attribute(t, 10 + np.sin(t) + 0.3 * np.sin(3.1 * t))
    assert ok.status == "ok" and np.isfinite(ok.omega_L)


def test_omega_is_scale_free_with_the_relative_jerk_floor():
    # a calmer driver (all speeds' variations x 1e-3) has the same stochasticity attribute
    t = np.arange(0, 200, 0.1)
    rng = np.random.default_rng(1)
    wiggle = np.convolve(rng.standard_normal(t.size), np.ones(15) / 15, mode="same")
    a = jerk_attribute(t, 15 + np.sin(t / 7) + wiggle)
    b = jerk_attribute(t, 15 + 1e-3 * (np.sin(t / 7) + wiggle))
    assert a.status == b.status == "ok"
    assert b.omega_L == pytest.approx(a.omega_L, rel=1e-6) and b.CE_pct == pytest.approx(a.CE_pct, rel=1e-5)
    assert a.n_quiet == b.n_quiet


def test_the_window_is_widened_at_coarse_sampling_and_reported():
    assert jerk_window(0.1, 1.0) == (11, pytest.approx(1.1))
    assert jerk_window(1.0, 1.0) == (5, 5.0)  # 1 Hz: a cubic fit needs 5 samples
    assert jerk_window(1 / 30, 1.0)[0] == 31
