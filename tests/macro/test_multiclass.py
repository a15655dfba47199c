import numpy as np
import pytest

from gsom_env.macro import GSOMSolver, lwr_model
from gsom_env.macro.compare import CellFields
from gsom_env.macro.multiclass import (
    MulticlassLWR,
    fit_multiclass_lwr,
    predict_multiclass_fields,
    run_multiclass,
)
from gsom_env.recon.fd import TriangularFD

from .reference import multiclass_direct


def _model(a=(20.0, 10.0), t=(1.5, 0.8), vmax=15.0):
    return MulticlassLWR(("HV", "AV"), np.array(a), np.array(t), vmax)


def test_one_class_is_lwr_with_a_triangular_fd():
    a, T, vmax = 12.0, 1.2, 14.0
    model = MulticlassLWR(("HV",), np.array([a]), np.array([T]), vmax)
    x = np.arange(60)
    rho0 = 0.045 + 0.02 * np.sin(2 * np.pi * x / 60)
    times = np.array([20.0, 40.0, 60.0])
    mr, mq, _ = run_multiclass(model, rho0[None, :], 10.0, times)
    tri = TriangularFD(v_free_mps=vmax, wave_speed_mps=a / T, rho_jam_vpm=1.0 / a)
    run = GSOMSolver(lwr_model(tri), 10.0).run(rho0, 0.0, times)
    np.testing.assert_allclose(mr, run.mean_rho_vpm, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(mq, run.mean_flow_vps, rtol=1e-10, atol=1e-12)


def test_compiled_scheme_equals_the_reference_and_conserves_every_class():
    model = _model()
    x = np.arange(40)
    rc = np.stack([0.03 + 0.01 * np.sin(2 * np.pi * x / 40), 0.02 + 0.015 * (x < 15)])
    _, _, out = run_multiclass(model, rc, 25.0, [50.0])
    ref = multiclass_direct(rc, model.spacing_m, model.time_gap_s, model.v_max_mps, 25.0, 50.0)
    np.testing.assert_allclose(out, ref, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(out.sum(axis=1), rc.sum(axis=1), rtol=1e-12)  # each class's count
    assert np.all(out >= -1e-15)


def test_the_composition_rides_with_the_vehicles_in_free_flow():
    model = _model(vmax=10.0)
    n, dx = 50, 10.0
    rc = np.zeros((2, n))
    rc[0] = 0.01  # a light load: everyone at v_max
    rc[1, 10:20] = 0.005
    rc[0, 10:20] -= 0.005
    _, _, out = run_multiclass(model, rc, dx, [50.0], cfl=1.0)
    centre = lambda r: np.sum(np.arange(n) * r) / np.sum(r)  # noqa: E731
    # the AV block moved v_max * 50 s = 500 m = 50 cells = once round the ring
    assert centre(out[1]) == pytest.approx(centre(rc[1]), abs=0.05)
    np.testing.assert_allclose(out.sum(axis=0), 0.01, rtol=1e-9)


def test_fit_recovers_the_class_laws_from_equilibrium_cells():
    rng = np.random.default_rng(0)
    true = _model(a=(22.0, 9.0), t=(1.4, 0.9), vmax=30.0)
    f_av = rng.uniform(0, 1, 300)
    fr = np.stack([1 - f_av, f_av])
    v = rng.uniform(3.0, 12.0, 300)
    spacing = fr[0] * (22.0 + 1.4 * v) + fr[1] * (9.0 + 0.9 * v)
    fit = fit_multiclass_lwr(1.0 / spacing, v, fr, ("HV", "AV"), v_max_factor=2.0)
    np.testing.assert_allclose(fit.spacing_m, true.spacing_m, rtol=1e-6)
    np.testing.assert_allclose(fit.time_gap_s, true.time_gap_s, rtol=1e-6)
    assert fit.report["rms_speed_residual_mps"] < 1e-6
    # every cell is congested, so nothing bounds the free speed from above: it sits on its bound, reported
    assert fit.report["active_bounds"] == ["v_max_mps upper"] and fit.v_max_mps == pytest.approx(2.0 * v.max())
    # predicting a uniform field in its equilibrium keeps it
    n_x = 8
    rho = np.full((3, n_x), 1.0 / (0.5 * (22 + 1.4 * 6) + 0.5 * (9 + 0.9 * 6)))
    f = CellFields(rho, np.full((3, n_x), 6.0), rho * 6.0, np.array([0.0, 10.0, 20.0, 30.0]), n_x * 50.0)
    pred = predict_multiclass_fields(fit, f, np.full((2, n_x), 0.5))
    np.testing.assert_allclose(pred.speed_mps, 6.0, rtol=1e-9)
