import numpy as np
import pytest

from gsom_env.micro.ovm import OVMParams, ring_equilibrium
from gsom_env.micro.ring import RingState, simulate
from gsom_env.micro.trajectory import trajectory_from_simulation
from gsom_env.recon.attribute import DriverTable, cell_omega
from gsom_env.recon.edie import reconstruct


def _ring(params, L=400.0, steps=600):
    n = params.shape[-1]
    v, gaps = ring_equilibrium(L, params.take(0))
    pos = np.concatenate([[0.0], np.cumsum(gaps[:-1] + params.length_m[0, 1:])])
    sim = simulate(RingState(pos[None], np.full((1, n), v), np.zeros((1, n))), params, L, 0.1, steps, record_every=5)
    return trajectory_from_simulation(sim), v


def test_identical_vehicles_in_equilibrium_give_omega_equal_vf():
    n = 16
    p = OVMParams.of(
        tau_s=1.2, beta_per_s=0.6, s0_m=3.0, time_gap_s=1.1, v_free_mps=24.0, length_m=np.full((1, n), 5.0)
    )
    df, v = _ring(p)
    cells = reconstruct(df, dx_m=400.0, dt_s=30.0, per_vehicle=True)  # whole-ring cells: rho = N / L exactly
    drivers = DriverTable(np.full(n, 24.0), np.full(n, 0.8), np.full(n, 3.0), np.full(n, 1.1), np.full(n, 5.0))
    om = cell_omega(cells, drivers)
    np.testing.assert_allclose(om.omega, 24.0, atol=1e-9)
    assert not om.overfull.any()


def test_omega_weights_low_stochasticity_drivers_and_handles_edge_cells():
    n = 12
    vf = np.where(np.arange(n) % 2 == 0, 20.0, 30.0)
    p = OVMParams.of(
        tau_s=1.0, beta_per_s=0.6, s0_m=3.0, time_gap_s=1.0, v_free_mps=vf[None, :], length_m=np.full((1, n), 5.0)
    )
    df, v = _ring(p, L=300.0)
    cells = reconstruct(df, dx_m=300.0, dt_s=30.0, per_vehicle=True)
    wl = np.full(n, 1.0)
    base = cell_omega(cells, DriverTable(vf, wl, np.full(n, 3.0), np.full(n, 1.0), np.full(n, 5.0))).omega
    # equilibrium: every V_ijk equals V_desired, so omega is the plain mean of V_f whatever the weights
    np.testing.assert_allclose(base, 25.0, atol=1e-9)
    # with a wrong (larger) believed s0 the desired speed drops, so omega rises by the weighted deviation
    s0_believed = np.where(np.arange(n) % 2 == 0, 4.0, 3.0)
    wl2 = np.where(np.arange(n) % 2 == 0, 0.0, 5.0)  # the s0-deviant drivers are the consistent ones
    om = cell_omega(cells, DriverTable(vf, wl2, s0_believed, np.full(n, 1.0), np.full(n, 5.0))).omega
    w = np.exp(-wl2)
    expected = 25.0 + np.sum(w * np.where(np.arange(n) % 2 == 0, 1.0, 0.0)) / w.sum()
    np.testing.assert_allclose(om, expected, atol=1e-9)
    # unknown drivers are left out; a cell of unknown drivers has no omega
    nan = np.full(n, np.nan)
    assert np.isnan(cell_omega(cells, DriverTable(nan, wl, nan, nan, np.full(n, 5.0))).omega).all()


def test_cell_omega_needs_per_vehicle_cells():
    n = 6
    p = OVMParams.of(
        tau_s=1.0, beta_per_s=0.6, s0_m=3.0, time_gap_s=1.0, v_free_mps=20.0, length_m=np.full((1, n), 5.0)
    )
    df, _ = _ring(p, L=200.0, steps=100)
    with pytest.raises(ValueError, match="per_vehicle"):
        cell_omega(reconstruct(df, dx_m=50.0, dt_s=5.0), DriverTable(*(np.ones(n),) * 5))
