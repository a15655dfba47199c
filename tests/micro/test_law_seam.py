"""The car-following law seam (gsom_env.micro.laws): OVM's compiled forms equal gsom_env.micro.ovm,
IDM's equal its definition (Treiber et al. 2000 / Flow's IDMController), and both equilibria
solve their defining equations."""

import numpy as np
import pytest
from scipy.optimize import brentq

from gsom_env.micro.laws import (
    LAWS,
    IDMParams,
    equilibrium_gap_np,
    equilibrium_speed_np,
    law_accel_np,
    law_of_params,
    ring_equilibrium_law,
)
from gsom_env.micro.ovm import OVMParams, ovm_accel, ring_equilibrium, v_opt


def idm_reference(gap, v, vl, v0, T, s0, a, b, delta):
    """Flow's IDMController.get_accel, written out."""
    h = max(gap, 1e-3)
    s_star = s0 + max(0.0, v * T + v * (v - vl) / (2 * np.sqrt(a * b)))
    return a * (1 - (v / v0) ** delta - (s_star / h) ** 2)


def test_ovm_through_the_seam_equals_the_ovm_module(rng):
    shape = (3, 7)
    p = OVMParams.of(
        tau_s=rng.uniform(0.5, 2, shape),
        beta_per_s=rng.uniform(0, 1, shape),
        s0_m=rng.uniform(1, 8, shape),
        time_gap_s=rng.uniform(0.4, 1.6, shape),
        v_free_mps=rng.uniform(10, 30, shape),
    )
    gap, v, vl = rng.uniform(-2, 60, shape), rng.uniform(0, 30, shape), rng.uniform(0, 30, shape)
    assert law_of_params(p).name == "ovm"
    np.testing.assert_allclose(law_accel_np(gap, v, vl, p), ovm_accel(gap, v, vl, p), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(equilibrium_speed_np(gap, p), v_opt(gap, p.s0_m, p.time_gap_s, p.v_free_mps), atol=1e-12)
    speed = rng.uniform(0, 1, shape) * p.v_free_mps * 0.99
    np.testing.assert_allclose(equilibrium_gap_np(speed, p), p.s0_m + p.time_gap_s * speed, rtol=1e-12)


@pytest.mark.parametrize("delta", [4.0, 3.0])
def test_idm_accel_and_equilibrium_follow_the_definition(rng, delta):
    n = 40
    p = IDMParams.of(
        v_free_mps=rng.uniform(15, 35, n),
        time_gap_s=rng.uniform(0.8, 2, n),
        s0_m=rng.uniform(1, 4, n),
        a_mps2=rng.uniform(0.5, 2, n),
        b_mps2=rng.uniform(1, 3, n),
        delta=delta,
    )
    gap, v, vl = rng.uniform(0, 80, n), rng.uniform(0, 30, n), rng.uniform(0, 30, n)
    got = law_accel_np(gap, v, vl, p)
    for k in range(n):
        ref = idm_reference(
            gap[k], v[k], vl[k], p.v_free_mps[k], p.time_gap_s[k], p.s0_m[k], p.a_mps2[k], p.b_mps2[k], delta
        )
        assert got[k] == pytest.approx(ref, rel=1e-10, abs=1e-10)
    # the equilibrium speed at a gap has zero acceleration behind a leader at the same speed
    ve = equilibrium_speed_np(gap, p)
    assert np.all(ve >= 0) and np.all(ve < p.v_free_mps)
    moving = gap > p.s0_m + 0.1
    np.testing.assert_allclose(law_accel_np(gap, ve, ve, p)[moving], 0.0, atol=1e-9)
    np.testing.assert_array_equal(ve[gap <= p.s0_m], 0.0)
    np.testing.assert_allclose(equilibrium_gap_np(ve, p)[moving], gap[moving], rtol=1e-9)


def test_ring_equilibrium_of_both_laws():
    flow = IDMParams.of(v_free_mps=30, time_gap_s=1, s0_m=2, a_mps2=1, b_mps2=1.5, delta=4, length_m=np.full(22, 5.0))
    for L in (200.0, 220.0, 245.0, 270.0, 300.0):
        v, gaps = ring_equilibrium_law(L, flow)
        s = L / 22 - 5.0
        ref = brentq(lambda u, s=s: (2 + u) / np.sqrt(1 - (u / 30) ** 4) - s, 0, 29.999999, xtol=1e-15)
        assert v == pytest.approx(ref, abs=1e-9)
        np.testing.assert_allclose(gaps, s, atol=1e-9)
    ovm = OVMParams.of(tau_s=1.7, beta_per_s=0.9, s0_m=15, time_gap_s=0.5, v_free_mps=40, length_m=np.full(24, 5.0))
    assert ring_equilibrium_law(600.0, ovm)[0] == pytest.approx(ring_equilibrium(600.0, ovm)[0], abs=1e-12)
    assert set(LAWS) == {"ovm", "idm"} and LAWS["idm"].table_columns["time_gap_s"] == "T_s"


def test_kernel_slots_hold_each_vehicles_fields_and_derived_values(rng):
    """kernel_params (through the compiled set_kernel_slots, the form the calibration's populations
    use) puts vehicle k of env e at kp[k, slot, e]: the fields and their reciprocals."""
    from gsom_env.micro import laws

    shape = (2, 3)
    idm = IDMParams.of(
        v_free_mps=rng.uniform(20, 30, shape),
        time_gap_s=rng.uniform(0.8, 2, shape),
        s0_m=rng.uniform(1, 3, shape),
        a_mps2=rng.uniform(0.5, 2, shape),
        b_mps2=rng.uniform(1, 3, shape),
        delta=np.full(shape, 4.0),
    )
    kp = laws.kernel_params(idm)
    assert kp.shape == (3, laws.KERNEL_SLOTS, 2) and kp.flags.c_contiguous
    for e in range(2):
        for k in range(3):
            np.testing.assert_array_equal(
                kp[k, : len(laws.IDM_SLOTS), e],
                [
                    idm.v_free_mps[e, k],
                    1 / idm.v_free_mps[e, k],
                    idm.time_gap_s[e, k],
                    idm.s0_m[e, k],
                    idm.a_mps2[e, k],
                    0.5 / np.sqrt(idm.a_mps2[e, k] * idm.b_mps2[e, k]),
                    4.0,
                ],
            )
    ovm = OVMParams.of(tau_s=2.0, beta_per_s=0.5, s0_m=2.0, time_gap_s=1.25, v_free_mps=30.0)
    kp = laws.kernel_params(ovm.broadcast((1, 2)))
    np.testing.assert_array_equal(kp[1, : len(laws.OVM_SLOTS), 0], [0.5, 0.5, 2.0, 0.8, 30.0])
