import json

import numpy as np
import pandas as pd
import pytest

from gsom_env.cli import main
from gsom_env.macro import gsom_model
from gsom_env.macro.compare import CellFields, fields_from_cells_table, invert_omega, macro_errors, predict_fields
from gsom_env.micro.ring import simulate
from gsom_env.micro.scenarios import get_scenario
from gsom_env.micro.trajectory import trajectory_from_simulation, write_trajectory
from gsom_env.recon.edie import reconstruct
from gsom_env.recon.fd import GreenshieldsFD, ScaledFD


def test_cells_table_round_trip_and_uniform_grid_check():
    sc = get_scenario("hv")
    sim = simulate(sc.initial_state(20), sc.params(20).broadcast((1, 20)), 600.0, 0.1, 1200, record_every=5)
    cells = reconstruct(trajectory_from_simulation(sim), dx_m=30.0, dt_s=20.0)
    f = fields_from_cells_table(cells.to_frame(occupied_only=False))
    np.testing.assert_allclose(f.density_vpm, cells.density_vpm)
    assert f.ring_length_m == 600.0 and f.dx_m == 30.0
    bad = reconstruct(trajectory_from_simulation(sim), dx_m=35.0, dt_s=20.0).to_frame()
    with pytest.raises(ValueError, match="equal cells"):
        fields_from_cells_table(bad)


def test_uniform_data_is_predicted_exactly_and_omega_inversion():
    fd = ScaledFD(GreenshieldsFD(25.0, 0.15), 0.5, 1.5)
    model = gsom_model(fd)
    n_t, n_x = 6, 10
    rho = np.full((n_t, n_x), 0.05)
    v = fd(rho, 1.2)
    obs = CellFields(rho, v, rho * v, np.arange(n_t + 1) * 10.0, 200.0)
    pred = predict_fields(model, obs)
    e = macro_errors(obs, pred)
    assert e["density_pct"] < 1e-10 and e["speed_pct"] < 1e-8
    w = invert_omega(model, np.array([0.02, 0.08]), np.array([fd(0.02, 0.9), fd(0.08, 1.3)]))
    np.testing.assert_allclose(w, [0.9, 1.3], atol=1e-9)


def test_macro_command_writes_fields_errors_and_pictures(tmp_path, capsys):
    sc = get_scenario("hv_av1")
    sim = simulate(sc.initial_state(24), sc.params(24).broadcast((1, 24)), 600.0, 0.1, 3000, record_every=5)
    traj = write_trajectory(trajectory_from_simulation(sim), tmp_path / "t.parquet")
    cells = tmp_path / "cells.csv"
    assert main(["reconstruct", str(traj), "--dx-m", "60", "--dt-s", "30", "--out", str(cells)]) == 0
    capsys.readouterr()
    out = tmp_path / "arz"
    assert main(["macro", "--cells", str(cells), "--model", "arz", "--out", str(out)]) == 0
    errors = json.loads(capsys.readouterr().out)
    assert set(errors) >= {"density_pct", "speed_pct", "flow_pct"}
    assert 0 < errors["density_pct"] < 100
    assert (out / "space_time.png").stat().st_size > 10_000
    pred = pd.read_csv(out / "predicted_cells.csv")
    assert len(pred) == 10 * 10 and pred.density_vpm.min() >= 0
    assert main(["macro", "--cells", str(cells), "--model", "gsom", "--out", str(out)]) == 2
    assert "needs --fd" in capsys.readouterr().err


def test_prediction_starts_at_row_0_mid_time_and_conserves_vehicles():
    from gsom_env.macro import GSOMSolver

    fd = ScaledFD(GreenshieldsFD(25.0, 0.15), 0.5, 1.5)
    model = gsom_model(fd)
    n_t, n_x, sub = 5, 8, 2
    x = (np.arange(n_x) + 0.5) / n_x
    rho0 = 0.05 + 0.02 * np.sin(2 * np.pi * x)
    om0 = 1.0 + 0.3 * np.cos(2 * np.pi * x)
    rho = np.repeat(rho0[None], n_t, axis=0)
    v = fd(rho, om0)
    obs = CellFields(rho, v, rho * v, np.arange(n_t + 1) * 10.0, 400.0, np.repeat(om0[None], n_t, axis=0))
    pred = predict_fields(model, obs, sub=sub, omega_init="attribute")
    # the ring holds the same vehicles in every predicted row (the solver conserves N exactly)
    np.testing.assert_allclose(pred.density_vpm[1:].mean(axis=1), rho0.mean(), rtol=1e-12)
    # rows 1.. are the solver's averages over [t_j, t_j+1] of a run started at t = 5 s (row 0's mid-time)
    run = GSOMSolver(model, 400.0 / n_x / sub).run(
        np.repeat(rho0, sub), np.repeat(om0, sub), obs.t_edges_s[1:], t0_s=5.0
    )
    np.testing.assert_allclose(
        pred.density_vpm[1:], run.mean_rho_vpm[1:].reshape(n_t - 1, n_x, sub).mean(axis=2), rtol=1e-12
    )
