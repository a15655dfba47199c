import numpy as np
import pytest

from gsom_env.macro.arz_calibration import fit_arz_by_simulation, fit_arz_fixed_effects, within_vehicle_profile


def _arz_entries(c, gamma, w, rho_ref=0.1, cells=12, seed=0):
    """(vehicle, cell) entries of exact ARZ equilibria: v = w_k - c (rho / rho_ref)^gamma."""
    rng = np.random.default_rng(seed)
    veh = np.repeat(np.arange(len(w)), cells)
    rho = rng.uniform(0.03, 0.09, veh.size)
    rho[np.argmax(rho)] = rho_ref  # the densest cell sets rho_ref
    v = np.asarray(w)[veh] - c * (rho / rho_ref) ** gamma
    return rho, v, veh, rng.uniform(0.5, 5.0, veh.size)


def test_w_is_constant_along_each_trajectory_and_the_pressure_is_recovered():
    w_true = np.array([18.0, 21.0, 24.0, 15.0])
    rho, v, veh, t = _arz_entries(8.0, 1.5, w_true)
    fit = fit_arz_fixed_effects(rho, v, veh, t)
    assert fit.report["c_mps"] == pytest.approx(8.0, rel=1e-4)
    assert fit.report["gamma"] == pytest.approx(1.5, rel=1e-4)
    np.testing.assert_allclose(fit.w_per_vehicle, w_true, rtol=1e-5)
    # along each vehicle's trajectory w = v + p(rho) is one number
    w_along = v + fit.pressure(rho)
    for k in range(len(w_true)):
        assert np.ptp(w_along[veh == k]) < 1e-4
    assert fit.report["active_bounds"] == [] and fit.report["within_vehicle_r2"] == pytest.approx(1.0)
    assert fit.report["rms_residual_mps"] < 1e-4


def test_differences_between_vehicles_do_not_move_the_pressure():
    rho, v, veh, t = _arz_entries(8.0, 1.5, [18.0, 21.0, 24.0, 15.0])
    shifted = v + np.array([0.0, 5.0, -3.0, 9.0])[veh]  # other w per vehicle, same dynamics
    a, b = fit_arz_fixed_effects(rho, v, veh, t), fit_arz_fixed_effects(rho, shifted, veh, t)
    assert a.report["gamma"] == pytest.approx(b.report["gamma"], rel=1e-9)
    assert a.report["c_mps"] == pytest.approx(b.report["c_mps"], rel=1e-9)
    np.testing.assert_allclose(b.w_per_vehicle - a.w_per_vehicle, [0.0, 5.0, -3.0, 9.0], atol=1e-9)


def test_a_binding_bound_is_reported_with_the_unbounded_fit():
    rho, v, veh, t = _arz_entries(30.0, 0.02, [40.0, 45.0, 50.0])  # gamma below the bounds' 0.05
    fit = fit_arz_fixed_effects(rho, v, veh, t, gamma_bounds=(0.05, 5.0), wide_gamma=(0.005, 20.0))
    assert "gamma lower" in fit.report["active_bounds"]
    wide = fit.report["unbounded"]
    assert wide["gamma"] == pytest.approx(0.02, rel=1e-3)
    assert wide["rms_residual_mps"] <= fit.report["rms_residual_mps"]
    lo, hi = fit.report["admissible_gamma_unbounded"]
    assert lo <= 0.02 * (1 + 1e-4) and hi >= 0.02 * (1 - 1e-4)


def test_speeds_that_rise_with_density_give_no_pressure():
    rho, v, veh, t = _arz_entries(-5.0, 1.0, [10.0, 12.0])  # "negative pressure": unphysical
    fit = fit_arz_fixed_effects(rho, v, veh, t)
    assert fit.report["c_mps"] == 0.0 and "c lower (no pressure)" in fit.report["active_bounds"]
    cs, rss = within_vehicle_profile(rho, v, veh, t, [0.5, 1.0, 2.0], 0.1)
    assert np.all(cs == 0.0) and np.all(rss > 0)


def test_simulation_error_fit_finds_the_minimum_and_reports_bounds():
    calls = []

    def objective(p):
        calls.append(p)
        return (np.log(p.v_ref_mps) - np.log(3.0)) ** 2 + (np.log(p.gamma) - np.log(0.7)) ** 2

    pres, rep = fit_arz_by_simulation(objective, rho_ref_vpm=0.1)
    assert pres.v_ref_mps == pytest.approx(3.0, rel=0.02) and pres.gamma == pytest.approx(0.7, rel=0.02)
    assert rep["active_bounds"] == [] and rep["evaluations"] == len({(p.v_ref_mps, p.gamma) for p in calls})
    _, rep2 = fit_arz_by_simulation(objective, rho_ref_vpm=0.1, gamma_bounds=(1.0, 5.0))
    assert rep2["active_bounds"] == ["gamma lower"]
