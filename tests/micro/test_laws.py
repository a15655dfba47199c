"""The laws written once: OVM (compiled scalar = numpy), ring equilibrium (batched = scalar,
positive gaps even when jammed), the safe-velocity law (scalar = numpy, and it keeps a
follower off any leader that brakes at its limit), counter-based noise."""

import numpy as np
import pytest
from numba import njit

from gsom_env.micro.noise import normal_draws
from gsom_env.micro.ovm import (
    OVMParams,
    density_speed,
    density_speed_scalar,
    ovm_accel,
    ovm_accel_scalar,
    ring_equilibrium,
    ring_equilibrium_batch,
    v_opt,
    v_opt_scalar,
)
from gsom_env.micro.safety import safe_speed, safe_speed_scalar


@njit
def _scalar_laws(gap, v, vl, s0, T, vf, tau, beta, rho, l):  # noqa: E741
    out = np.empty((gap.size, 3))
    for i in range(gap.size):
        out[i, 0] = v_opt_scalar(gap[i], s0[i], 1.0 / T[i], vf[i])
        out[i, 1] = ovm_accel_scalar(gap[i], v[i], vl[i], s0[i], 1.0 / T[i], vf[i], 1.0 / tau[i], beta[i])
        out[i, 2] = density_speed_scalar(rho[i], s0[i], 1.0 / T[i], vf[i], l[i])
    return out


def test_compiled_and_numpy_ovm_laws_agree(rng):
    n = 500
    gap, v, vl = rng.uniform(-2, 60, n), rng.uniform(0, 30, n), rng.uniform(0, 30, n)
    s0, T, vf = rng.uniform(1, 15, n), rng.uniform(0.3, 2, n), rng.uniform(10, 40, n)
    tau, beta, l = rng.uniform(0.5, 2, n), rng.uniform(0, 1.5, n), np.full(n, 5.0)  # noqa: E741
    rho = np.concatenate([[0.0], rng.uniform(0, 0.2, n - 1)])
    p = OVMParams.of(tau_s=tau, beta_per_s=beta, s0_m=s0, time_gap_s=T, v_free_mps=vf, length_m=l)
    s = _scalar_laws(gap, v, vl, s0, T, vf, tau, beta, rho, l)
    np.testing.assert_allclose(s[:, 0], v_opt(gap, s0, T, vf), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(s[:, 1], ovm_accel(gap, v, vl, p), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(s[:, 2], density_speed(rho, s0, T, vf, l), rtol=1e-12, atol=1e-12)


def test_ring_equilibrium_batched_equals_scalar_and_jammed_gaps_stay_positive(rng):
    E, N = 6, 22
    s0, T = rng.uniform(2, 5, (E, N)), rng.uniform(0.4, 1.2, (E, N))
    vf, ln = rng.uniform(15, 30, (E, N)), np.full((E, N), 5.0)
    L = np.array([120.0, 180.0, 230.0, 260.0, 400.0, 1000.0])
    v, gaps = np.zeros(E), np.zeros((E, N))
    assert ring_equilibrium_batch(L, s0, T, vf, ln, v, gaps) == -1
    for e in range(E):
        p = OVMParams.of(tau_s=1.0, beta_per_s=1.0, s0_m=s0[e], time_gap_s=T[e], v_free_mps=vf[e], length_m=ln[e])
        v1, g1 = ring_equilibrium(L[e], p)
        assert v1 == pytest.approx(v[e]) and np.allclose(g1, gaps[e])
        assert (gaps[e] > 0).all() and gaps[e].sum() + ln[e].sum() == pytest.approx(L[e])
    assert v[0] == 0.0  # 120 m for 22 vehicles: jammed, but no overlap


def test_safe_speed_numpy_equals_compiled_and_keeps_the_follower_safe(rng):
    @njit
    def scalar(g, v, vl, b, bl, smin, dt, cap):
        out = np.empty(g.size)
        for i in range(g.size):
            out[i] = safe_speed_scalar(g[i], v[i], vl[i], b, bl, smin, dt, cap)
        return out

    g, v, vl = rng.uniform(-1, 60, 400), rng.uniform(0, 30, 400), rng.uniform(0, 30, 400)
    np.testing.assert_allclose(
        scalar(g, v, vl, 6.0, 9.0, 2.0, 0.1, 25.0),
        safe_speed(g, v, vl, 6.0, 9.0, 2.0, 0.1, 25.0),
        rtol=1e-12,
        atol=1e-12,
    )
    # a follower that always takes min(wanted, safe) never hits a leader braking at up to 9 m/s^2
    dt, b = 0.1, 9.0
    for trial in range(200):
        x, v, xl, vlead = 0.0, rng.uniform(0, 30), rng.uniform(20, 80), rng.uniform(0, 30)
        x, v = 0.0, min(v, float(safe_speed(xl - x - 5.0, v, vlead, b, b, 2.0, dt)))  # a safe start
        for _ in range(400):
            al = -b if rng.random() < 0.3 else rng.uniform(-b, 3.0)
            u = min(v + 4.0 * dt, float(safe_speed(xl - x - 5.0, v, vlead, b, b, 2.0, dt)))
            x += 0.5 * (v + u) * dt
            v = u
            vn = max(vlead + al * dt, 0.0)
            xl += 0.5 * (vlead + vn) * dt if vlead + al * dt >= 0 else vlead**2 / (2 * -al)
            vlead = vn
            assert xl - x - 5.0 > 0.0, trial


def test_counter_based_noise_is_standard_normal_and_independent():
    z = np.stack([normal_draws(123, 1, t, 64) for t in range(2000)])
    assert abs(z.mean()) < 0.01 and abs(z.std() - 1) < 0.01
    assert abs(np.corrcoef(z[:-1].ravel(), z[1:].ravel())[0, 1]) < 0.01  # step t vs t + 1
    assert abs(np.corrcoef(z[:, :-1].ravel(), z[:, 1:].ravel())[0, 1]) < 0.01  # vehicle k vs k + 1
    np.testing.assert_array_equal(normal_draws(123, 1, 5, 8), normal_draws(123, 1, 5, 8))
    assert not np.allclose(normal_draws(123, 1, 5, 8), normal_draws(124, 1, 5, 8))
    assert not np.allclose(normal_draws(123, 1, 5, 8), normal_draws(123, 2, 5, 8))
