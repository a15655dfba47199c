import numpy as np
import pytest

from gsom_env.macro import ARZPressure, ARZPressureBounds, calibrate_arz_pressure, fit_arz_pressure


def test_bounded_fit_recovers_a_pressure_inside_the_bounds():
    rng = np.random.default_rng(1)
    true = ARZPressure(22.0, 0.15, 1.5)
    rho = rng.uniform(0.01, 0.13, 400)
    v = 22.0 - true(rho) + rng.normal(0, 0.05, rho.size)
    pres, rep = fit_arz_pressure(rho, v)
    assert pres.v_ref_mps == pytest.approx(22.0, rel=0.02)
    assert pres.rho_m_vpm == pytest.approx(0.15, rel=0.05)
    assert pres.gamma == pytest.approx(1.5, rel=0.05)
    assert rep["active_bounds"] == [] and rep["rms_residual_mps"] < 0.06
    assert calibrate_arz_pressure(rho, v) == pres


def test_narrow_density_band_stays_physical_and_says_which_bound_holds_it():
    # a ring-like data set: densities in a narrow band, speeds hardly depending on them
    rng = np.random.default_rng(2)
    rho = rng.uniform(0.070, 0.080, 200)
    v = 3.0 - 5.0 * (rho - 0.075) + rng.normal(0, 0.3, rho.size)
    b = ARZPressureBounds()
    pres, rep = fit_arz_pressure(rho, v, b)
    assert 0.5 * v.max() <= pres.v_ref_mps <= b.v_ref_max_mps
    assert rho.max() < pres.rho_m_vpm <= b.rho_m_max_vpm
    assert b.gamma_min <= pres.gamma <= b.gamma_max
    assert rep["active_bounds"], "a flat speed-density cloud must put the fit on a bound"
    # the unbounded fit is reported beside it: it runs off to a huge v_ref or a tiny gamma
    wide = rep["unbounded"]
    assert wide["v_ref_mps"] > b.v_ref_max_mps or wide["gamma"] < b.gamma_min
    assert wide["rms_residual_mps"] <= rep["rms_residual_mps"] + 1e-9


def test_speeds_above_the_bound_are_refused():
    with pytest.raises(ValueError, match="v_ref_max_mps"):
        fit_arz_pressure([0.01, 0.02, 0.03], [45.0, 40.0, 35.0])
