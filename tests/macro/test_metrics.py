import numpy as np
import pytest

from gsom_env.macro.compare import CellFields, constant_prediction, macro_errors, persistence_prediction
from gsom_env.macro.metrics import field_errors, pointwise_relative_error_pct, rms_relative_error_pct, scored_cells
from gsom_env.recon.fd import relative_l2_pct


def _fields(rho, v, t_edges=None, L=100.0):
    rho, v = np.asarray(rho, float), np.asarray(v, float)
    t = np.arange(rho.shape[0] + 1) * 10.0 if t_edges is None else t_edges
    return CellFields(rho, v, rho * v, t, L)


def test_pointwise_relative_error_is_the_mean_of_cell_errors():
    assert pointwise_relative_error_pct([1.1, 1.8, 3.0], [1.0, 2.0, 3.0]) == pytest.approx(100 * (0.1 + 0.1 + 0) / 3)
    # a large error in one small cell weighs like any other cell (unlike the relative L2)
    p, o = np.array([2.0, 10.0]), np.array([1.0, 10.0])
    assert pointwise_relative_error_pct(p, o) == pytest.approx(50.0)
    assert relative_l2_pct(p, o) == pytest.approx(100 / np.sqrt(101))
    with pytest.raises(ValueError, match="non-zero"):
        pointwise_relative_error_pct([1.0], [0.0])
    assert np.isnan(pointwise_relative_error_pct([], []))


def test_the_papers_rms_e_y_beside_the_mean_absolute_one_on_hand_made_numbers():
    # relative errors +30 %, -10 %, 0 %, +20 %: mean |.| = 15 %, RMS = sqrt((0.09 + 0.01 + 0 + 0.04) / 4)
    p, o = [1.3, 1.8, 5.0, 12.0], [1.0, 2.0, 5.0, 10.0]
    assert pointwise_relative_error_pct(p, o) == pytest.approx(15.0)
    assert rms_relative_error_pct(p, o) == pytest.approx(100 * np.sqrt(0.14 / 4))
    # equal when every cell has the same relative error, the RMS larger otherwise
    assert rms_relative_error_pct([1.1, 2.2], [1.0, 2.0]) == pytest.approx(
        pointwise_relative_error_pct([1.1, 2.2], [1.0, 2.0])
    )
    assert rms_relative_error_pct(p, o) > pointwise_relative_error_pct(p, o)
    with pytest.raises(ValueError, match="non-zero"):
        rms_relative_error_pct([1.0], [0.0])
    assert np.isnan(rms_relative_error_pct([], []))


def test_scored_cells_leave_out_row_0_empty_and_slow_cells():
    rho = np.array([[0.05, 0.05, 0.05], [0.05, 0.0, 0.05], [0.05, 0.05, 0.05]])
    v = np.array([[10.0, 10.0, 10.0], [10.0, np.nan, 0.2], [10.0, 10.0, 10.0]])
    obs = _fields(rho, v)
    mask, slow = scored_cells(obs)
    assert mask.tolist() == [[True, False, False], [True, True, True]]
    assert slow == 1
    e = field_errors(obs, obs)
    assert e["cells"] == 4 and e["cells_below_speed_floor"] == 1
    for k in ("density", "speed", "flow"):
        assert e[k]["E_Y_pct"] == 0.0 and e[k]["mean_abs_pct"] == 0.0 and e[k]["rel_l2_pct"] == 0.0


def test_errors_of_a_known_prediction():
    obs = _fields(np.full((2, 2), 0.05), [[10.0, 10.0], [10.0, 20.0]])
    pred = _fields(np.full((2, 2), 0.05), [[10.0, 10.0], [12.0, 18.0]])
    e = macro_errors(obs, pred)
    assert e["speed_EY_pct"] == pytest.approx(100 * np.sqrt((0.2**2 + 0.1**2) / 2))  # the paper's RMS
    assert e["speed_mean_abs_pct"] == pytest.approx(100 * (0.2 + 0.1) / 2)
    assert e["speed_pct"] == pytest.approx(relative_l2_pct([12.0, 18.0], [10.0, 20.0]))
    assert e["density_pct"] == 0.0 and e["cells"] == 2
    # a cell the model leaves empty (NaN speed) counts as speed 0, not as a skipped cell
    pred2 = _fields(np.array([[0.05, 0.05], [0.05, 0.0]]), [[10.0, 10.0], [10.0, np.nan]])
    assert macro_errors(obs, pred2)["speed_mean_abs_pct"] == pytest.approx(50.0)
    assert macro_errors(obs, pred2)["speed_EY_pct"] == pytest.approx(100 * np.sqrt(0.5))


def test_constant_and_persistence_predictors_are_what_they_claim():
    rho = np.array([[0.04, 0.06, 0.05, 0.05], [0.05, 0.05, 0.06, 0.04]])
    v = np.array([[12.0, 8.0, 10.0, 10.0], [10.0, 10.0, 8.0, 12.0]])
    obs = CellFields(rho, v, rho * v, np.array([0.0, 20.0, 40.0]), 400.0, np.full((2, 4), 30.0))
    c = constant_prediction(obs)
    assert np.all(c.density_vpm == pytest.approx(rho[0].mean()))  # N / L of the ring at row 0
    assert np.all(c.flow_vps == pytest.approx((rho[0] * v[0]).mean()))
    assert np.all(c.speed_mps == pytest.approx((rho[0] * v[0]).mean() / rho[0].mean()))  # space-mean speed
    p = persistence_prediction(obs)
    for a, b in ((p.density_vpm, rho), (p.speed_mps, v), (p.omega, obs.omega)):
        np.testing.assert_array_equal(a, np.repeat(b[:1], 2, axis=0))
    # persistence is exact on a field that does not move, the constant on a uniform one
    still = CellFields(
        np.repeat(rho[:1], 3, axis=0),
        np.repeat(v[:1], 3, axis=0),
        np.repeat((rho * v)[:1], 3, axis=0),
        np.arange(4) * 20.0,
        400.0,
    )
    assert macro_errors(still, persistence_prediction(still))["speed_EY_pct"] == 0.0
    flat = _fields(np.full((3, 4), 0.05), np.full((3, 4), 9.0), L=400.0)
    e = macro_errors(flat, constant_prediction(flat))
    assert e["density_EY_pct"] == pytest.approx(0.0, abs=1e-12) and e["speed_EY_pct"] == pytest.approx(0.0, abs=1e-12)
