import numpy as np
import pytest
import torch

from gsom_env.recon import fd as fdm


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def test_neural_fd_learns_a_known_fd_within_2_percent(tmp_path):
    rng = np.random.default_rng(0)
    true = fdm.GreenshieldsFD(v_free_mps=25.0, rho_jam_vpm=0.14)
    rho = rng.uniform(0.0, 0.1, 600)
    fd = fdm.fit_neural_fd(rho, true(rho), cfg=fdm.NeuralFDConfig(inputs=1, epochs=2000), progress=False)
    grid = np.linspace(0.0, 0.1, 101)
    err, n = fdm.fd_error_pct(fd, grid, true(grid))
    assert err < 2.0 and n == 101
    assert fd.report.ok and fd.report.neg_speed_fraction == 0.0 and fd.report.nonconcave_fraction < 0.01
    # save/load round-trips bit for bit
    path = fd.save(tmp_path / "fd.pt")
    back = fdm.load(path)
    np.testing.assert_array_equal(back(grid), fd(grid))
    assert back.report.ok and back.config.epochs == 2000


def test_two_input_fd_uses_omega():
    rng = np.random.default_rng(1)
    base = fdm.GreenshieldsFD(20.0, 0.15)
    rho, om = rng.uniform(0.0, 0.12, 800), rng.uniform(0.7, 1.3, 800)
    v = om * base(rho)
    fd2 = fdm.fit_neural_fd(rho, v, om, fdm.NeuralFDConfig(inputs=2, epochs=3000), progress=False)
    fd1 = fdm.fit_neural_fd(rho, v, None, fdm.NeuralFDConfig(inputs=1, epochs=1500), progress=False)
    assert fd2.report.test_error_pct < 0.5 * fd1.report.test_error_pct
    assert fd2(0.05, 1.2) > fd2(0.05, 0.8)


def test_penalties_zero_for_concave_flow_positive_for_convex():
    x = torch.linspace(0.01, 1.0, 50, dtype=torch.float64)[:, None]
    concave = lambda z: 1.0 - z  # Greenshields: q = rho (1 - rho) is concave  # noqa: E731
    convex = lambda z: 1.0 + z**2  # q = rho + rho^3: convex  # noqa: E731
    negative = lambda z: z - 2.0  # noqa: E731
    assert fdm.constraint_penalties(concave, x) == (0.0, 0.0)
    neg, cc = fdm.constraint_penalties(convex, x)
    assert neg == 0.0 and cc > 0.0
    neg, _ = fdm.constraint_penalties(negative, x)
    assert neg > 0.0


def test_analytic_fds_and_their_file():
    tri = fdm.TriangularFD(v_free_mps=30.0, wave_speed_mps=5.0, rho_jam_vpm=0.15)
    rc = tri.rho_crit_vpm
    assert tri(rc / 2) == pytest.approx(30.0)
    assert tri.flow(rc) == pytest.approx(30.0 * rc)
    assert tri(0.15) == pytest.approx(0.0)
    ovm = fdm.OVMEquilibriumFD(s0_m=2.0, time_gap_s=1.0, v_free_mps=25.0)
    assert ovm(1.0 / 17.0) == pytest.approx(10.0)  # gap 12 m -> (12 - 2) / 1
    sc = fdm.ScaledFD(ovm)
    assert sc(1.0 / 17.0, 0.5) == pytest.approx(5.0)


def test_analytic_fd_file_round_trip(tmp_path):
    tri = fdm.TriangularFD(30.0, 5.0, 0.15)
    back = fdm.load(fdm.save_analytic(tri, tmp_path / "tri.pt"))
    assert back == tri


@pytest.mark.parametrize(
    "rho, v, omega, inputs, match",
    [
        ([], [], None, 1, "empty cells table"),
        ([0.01, np.nan], [10.0, 9.0], None, 1, "NaN"),
        ([0.02, 0.02, 0.02], [10.0, 9.0, 8.0], None, 1, "single density value"),
        ([0.01, 0.02], [10.0, 9.0], [1.0, 1.0], 2, "range of zero width"),
        ([0.01, 0.02], [10.0, 9.0], None, 2, "needs omega"),
    ],
)
def test_bad_fd_data_gives_clear_errors(rho, v, omega, inputs, match):
    with pytest.raises(ValueError, match=match):
        fdm.validate_fd_data(rho, v, omega, inputs=inputs)
    with pytest.raises(ValueError, match=match):
        fdm.fit_neural_fd(rho, v, omega, fdm.NeuralFDConfig(inputs=inputs, epochs=1), progress=False)
