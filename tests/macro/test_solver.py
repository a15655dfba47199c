import numpy as np
import pytest

from gsom_env.macro import (
    ARZPressure,
    CFLViolation,
    GSOMSolver,
    MacroModel,
    arz_model,
    calibrate_arz_pressure,
    gsom_model,
    lwr_model,
    tabulate,
)
from gsom_env.macro import fd_kernels as K
from gsom_env.recon.fd import GreenshieldsFD, ScaledFD, TriangularFD

from .reference import arz_direct, lwr_riemann_exact

L = 2000.0


def _smooth_state(n, w_jump=0.1):
    x = (np.arange(n) + 0.5) * L / n
    rho = 0.05 + 0.04 * np.sin(2 * np.pi * x / L)
    w = 1.0 + 0.3 * np.cos(4 * np.pi * x / L) + w_jump * (x > 0.7 * L)
    return rho, w


@pytest.mark.parametrize("tabulated", [False, True])
def test_totals_conserved_and_bounds_kept_over_10000_steps(tabulated):
    fd = ScaledFD(GreenshieldsFD(25.0, 0.15), 0.5, 1.5)
    model = gsom_model(fd)
    if tabulated:
        table, _ = tabulate(fd, 0.15, (0.5, 1.5), n_rho=301, n_w=51)
        model = MacroModel.make("gsom", K.TABLE, (), 0.15, (0.5, 1.5), table)
    n = 500
    rho0, w0 = _smooth_state(n)
    dx = L / n
    solver = GSOMSolver(model, dx)
    dt = 0.9 * dx / 25.0 / 1.5  # below the CFL limit for every state in range
    run = solver.run(rho0, w0, [10_000 * dt], dt_s=dt)
    assert run.steps == 10_000
    n0, i0 = rho0.sum() * dx, (rho0 * w0).sum() * dx
    assert abs(run.rho_vpm[-1].sum() * dx - n0) / n0 < 1e-12
    assert abs(run.y[-1].sum() * dx - i0) / i0 < 1e-12
    assert run.rho_vpm.min() >= 0.0
    om = run.omega[-1]
    assert om.min() >= w0.min() - 1e-12 and om.max() <= w0.max() + 1e-12


@pytest.mark.parametrize(
    "model",
    [
        gsom_model(ScaledFD(GreenshieldsFD(25.0, 0.15), 0.5, 1.5)),
        lwr_model(TriangularFD(30.0, 5.0, 0.15)),
        arz_model(ARZPressure(20.0, 0.15, 1.5), (10.0, 30.0)),
    ],
)
def test_uniform_state_is_a_fixed_point(model):
    n = 200
    w = 1.2 if model.name == "gsom" else 25.0
    run = GSOMSolver(model, 5.0).run(np.full(n, 0.06), np.full(n, w), [50.0, 100.0])
    np.testing.assert_allclose(run.rho_vpm, 0.06, rtol=0, atol=1e-15)
    if model.name != "lwr":  # LWR carries no attribute
        np.testing.assert_allclose(run.omega, w, rtol=1e-14)


GREEN = GreenshieldsFD(20.0, 0.16)
TRI = TriangularFD(25.0, 5.0, 0.15)


def _green_exact():
    vf, rj = GREEN.v_free_mps, GREEN.rho_jam_vpm
    return (lambda r: vf * r * (1 - r / rj), lambda r: vf * (1 - 2 * r / rj), lambda a: rj / 2 * (1 - a / vf))


def _tri_exact():
    rc = TRI.rho_crit_vpm
    flux = lambda r: np.minimum(TRI.v_free_mps * r, TRI.wave_speed_mps * (TRI.rho_jam_vpm - r))  # noqa: E731
    dflux = lambda r: TRI.v_free_mps if r <= rc else -TRI.wave_speed_mps  # noqa: E731
    return flux, dflux, (lambda a: np.full_like(np.asarray(a, float), rc))


# Expected L1 convergence of a first-order monotone scheme: ~1 for shocks and smooth fans; 1/2
# where the solution has contact discontinuities (the triangular FD's linear branches: its
# "rarefaction" is two contacts, at x/t = -c and x/t = v_f, around the critical state).
@pytest.mark.parametrize(
    "fd, exact, rho_l, rho_r, kind, rate",
    [
        (GREEN, _green_exact, 0.02, 0.12, "shock", 1.0),
        (GREEN, _green_exact, 0.14, 0.02, "rarefaction", 0.8),  # fan corners: O(dx log dx), ~0.75-0.8 here
        (TRI, _tri_exact, 0.02, 0.10, "shock", 1.0),
        (TRI, _tri_exact, 0.12, 0.01, "contacts", 0.5),
    ],
)
def test_lwr_riemann_problems_converge_to_the_exact_solution(fd, exact, rho_l, rho_r, kind, rate):
    flux, dflux, dflux_inv = exact()
    t_end, length = 30.0, 4000.0
    errors = []
    for n in (400, 800, 1600):
        dx = length / n
        x = (np.arange(n) + 0.5) * dx - length / 2  # discontinuity at 0; the ring's other one at +-2 km
        rho0 = np.where(x < 0, rho_l, rho_r)
        run = GSOMSolver(lwr_model(fd), dx).run(rho0, 0.0, [t_end])
        ref = lwr_riemann_exact(x / t_end, rho_l, rho_r, flux, dflux, dflux_inv)
        window = np.abs(x) < 800.0  # waves from the other discontinuity travel < 750 m in 30 s
        errors.append(np.sum(np.abs(run.rho_vpm[-1] - ref)[window]) * dx)
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert errors[-1] < errors[0]
    assert np.all(rates > 0.8 * rate), (kind, errors, rates)
    assert errors[-1] < 0.02 * abs(rho_l - rho_r) * 1600.0  # small against the jump times the window


def test_arz_through_gsom_equals_direct_arz():
    pres = ARZPressure(v_ref_mps=22.0, rho_m_vpm=0.16, gamma=1.7)
    n = 300
    x = (np.arange(n) + 0.5) * L / n
    rho0 = 0.05 + 0.03 * np.sin(2 * np.pi * x / L)
    w0 = 18.0 + 4.0 * np.cos(2 * np.pi * x / L)
    ref_rho, ref_y = arz_direct(rho0, w0, L / n, 120.0, 22.0, 0.16, 1.7)
    closed = GSOMSolver(arz_model(pres, (14.0, 22.0)), L / n).run(rho0, w0, [120.0])
    np.testing.assert_allclose(closed.rho_vpm[-1], ref_rho, rtol=0, atol=1e-12)
    np.testing.assert_allclose(closed.y[-1], ref_y, rtol=0, atol=1e-11)
    # the same ARZ FD tabulated like a neural one runs through the generic table path
    fd = lambda r, w: np.maximum(w - pres(r), 0.0)  # noqa: E731
    fd.inputs = 2
    table, rep = tabulate(fd, 0.16, (14.0, 22.0), n_rho=1601, n_w=161)
    tab = GSOMSolver(MacroModel.make("arz", K.TABLE, (), 0.16, (14.0, 22.0), table), L / n).run(rho0, w0, [120.0])
    assert np.max(np.abs(tab.rho_vpm[-1] - ref_rho)) < 2e-3 * rho0.max()
    assert rep["max_rel_error"] < 1e-3


def test_explicit_cfl_violation_raises():
    solver = GSOMSolver(lwr_model(GREEN), 10.0)
    with pytest.raises(CFLViolation, match="CFL"):
        solver.run(np.full(50, 0.02), 0.0, [10.0], dt_s=1.0)  # 20 m/s x 1 s > 10 m
    solver.run(np.full(50, 0.02), 0.0, [10.0], dt_s=0.4)


def test_fluxes_agree_on_smooth_data_and_interval_averages():
    n = 400
    rho0, w0 = _smooth_state(n, w_jump=0.0)
    model = gsom_model(ScaledFD(GreenshieldsFD(25.0, 0.15), 0.5, 1.5))
    # before characteristics cross (~35 s here) the solution is smooth and all consistent fluxes agree
    runs = {f: GSOMSolver(model, L / n, flux=f).run(rho0, w0, [5.0, 10.0]) for f in ("godunov", "hll", "rusanov")}
    for f in ("hll", "rusanov"):
        assert np.max(np.abs(runs[f].rho_vpm[-1] - runs["godunov"].rho_vpm[-1])) < 0.05 * rho0.max()
    g = runs["godunov"]
    # interval averages lie between the snapshots' extremes and conserve the mean density
    assert g.mean_rho_vpm.mean() == pytest.approx(rho0.mean(), rel=1e-12)
    assert np.all(g.mean_speed_mps > 0)


def test_arz_pressure_calibration_recovers_a_known_pressure():
    rng = np.random.default_rng(0)
    true = ARZPressure(20.0, 0.15, 1.5)
    rho = rng.uniform(0.01, 0.12, 300)
    v = 20.0 - true(rho) + rng.normal(0, 0.05, rho.size)
    fit = calibrate_arz_pressure(rho, v)
    assert fit.v_ref_mps == pytest.approx(20.0, rel=0.02)
    assert fit.gamma == pytest.approx(1.5, rel=0.1)
    with pytest.raises(ValueError, match="3 cells"):
        calibrate_arz_pressure([0.01, 0.01], [3.0, 3.0])
