import math

import numpy as np
import pandas as pd
import pytest

from gsom_env.micro.ring import simulate
from gsom_env.micro.scenarios import get_scenario
from gsom_env.micro.trajectory import trajectory_from_simulation
from gsom_env.recon.edie import EdieGrid, edie_cells, reconstruct, unwrap_ring_positions

from .reference import edie_reference


def random_trajectories(rng, n_veh=6, n_samples=80, ring=None, backwards=True):
    veh, t, x = [], [], []
    for k in range(n_veh):
        tk = np.cumsum(rng.uniform(0.05, 1.3, n_samples)) + rng.uniform(-3, 3)
        v = rng.uniform(-2 if backwards else 0, 15, n_samples)
        xk = rng.uniform(-20, 80) + np.concatenate([[0.0], np.cumsum(v[:-1] * np.diff(tk))])
        veh.append(np.full(n_samples, k))
        t.append(tk)
        x.append(xk)
    return np.concatenate(veh), np.concatenate(t), np.concatenate(x)


def compare_with_reference(veh, t, x, grid, max_gap=math.inf):
    cells = edie_cells(veh, t, x, grid, per_vehicle=True, max_gap_s=None if max_gap == math.inf else max_gap)
    samples = {}
    for k in np.unique(veh):
        m = veh == k
        samples[int(k)] = list(zip(t[m].tolist(), x[m].tolist()))
    T, X, PV = edie_reference(samples, grid.t_edges_s.tolist(), grid.x_edges_m.tolist(), grid.ring_length_m, max_gap)
    ref_t = np.zeros(grid.shape)
    ref_x = np.zeros(grid.shape)
    for (j, i), v in T.items():
        ref_t[j, i] = v
    for (j, i), v in X.items():
        ref_x[j, i] = v
    np.testing.assert_allclose(cells.total_time_s, ref_t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(cells.total_distance_m, ref_x, rtol=0, atol=1e-9)
    pv = cells.per_vehicle
    got = {
        (int(j), int(i), int(k)): (a, b)
        for j, i, k, a, b in zip(pv.t_index, pv.x_index, pv.vehicle, pv.time_s, pv.distance_m)
    }
    ref = {key: val for key, val in PV.items() if val[0] > 0}
    assert set(got) == set(ref)
    for key in ref:
        assert got[key][0] == pytest.approx(ref[key][0], abs=1e-9)
        assert got[key][1] == pytest.approx(ref[key][1], abs=1e-9)
    n_ref = np.zeros(grid.shape, dtype=int)
    for j, i, _k in ref:
        n_ref[j, i] += 1
    np.testing.assert_array_equal(cells.n_vehicles, n_ref)
    return cells


def test_matches_reference_on_open_road(rng):
    veh, t, x = random_trajectories(rng)
    grid = EdieGrid.regular(dx_m=17.0, dt_s=4.0, t0_s=0.0, t1_s=50.0, x0_m=0.0, x1_m=300.0)
    compare_with_reference(veh, t, x, grid)
    compare_with_reference(veh, t, x, grid, max_gap=1.0)


def test_matches_reference_on_ring_with_uneven_last_cell(rng):
    veh, t, x = random_trajectories(rng, ring=110.0)
    grid = EdieGrid.regular(dx_m=30.0, dt_s=3.0, t0_s=-2.0, t1_s=45.0, ring_length_m=110.0)
    assert np.diff(grid.x_edges_m)[-1] == pytest.approx(20.0)
    compare_with_reference(veh, t, x, grid)


def test_constant_speed_platoon_is_exact():
    # N vehicles equally spaced on a ring of L, all at v. The ring-wide cell sees exactly N/L, v, N v / L;
    # so does any cell whose duration is a multiple of the headway (L / N) / v.
    L, N, v = 240.0, 8, 6.0
    t = np.arange(0.0, 80.0 + 1e-9, 0.1)
    veh = np.repeat(np.arange(N), t.size)
    tt = np.tile(t, N)
    x = np.repeat(np.arange(N) * L / N, t.size) + v * tt
    whole = edie_cells(veh, tt, x, EdieGrid.regular(dx_m=L, dt_s=7.3, t0_s=0.0, t1_s=80.0, ring_length_m=L))
    np.testing.assert_allclose(whole.density_vpm, N / L, rtol=1e-12)
    np.testing.assert_allclose(whole.speed_mps, v, rtol=1e-12)
    np.testing.assert_allclose(whole.flow_vps, N * v / L, rtol=1e-12)
    headway_s = (L / N) / v  # 5 s
    cells = edie_cells(
        veh, tt, x, EdieGrid.regular(dx_m=25.0, dt_s=2 * headway_s, t0_s=0.0, t1_s=80.0, ring_length_m=L)
    )
    assert cells.grid.shape == (8, 10)
    np.testing.assert_allclose(cells.density_vpm, N / L, rtol=1e-12)
    np.testing.assert_allclose(cells.speed_mps, v, rtol=1e-12)
    np.testing.assert_allclose(cells.flow_vps, N * v / L, rtol=1e-12)


def test_total_time_is_conserved(rng):
    veh, t, x = random_trajectories(rng, backwards=False)
    grid = EdieGrid.regular(dx_m=13.0, dt_s=2.5, t0_s=float(t.min()), t1_s=float(t.max()), ring_length_m=97.0)
    cells = edie_cells(veh, t, x, grid)
    observed = sum(np.ptp(t[veh == k]) for k in np.unique(veh))
    assert (cells.density_vpm * grid.area).sum() == pytest.approx(observed, rel=1e-12)
    distance = sum(x[veh == k][-1] - x[veh == k][0] for k in np.unique(veh))
    assert (cells.flow_vps * grid.area).sum() == pytest.approx(distance, rel=1e-12)


def test_crossing_the_wrap_around_counts_in_the_right_cells():
    L = 100.0
    grid = EdieGrid.regular(dx_m=30.0, dt_s=10.0, t0_s=0.0, t1_s=10.0, ring_length_m=L)  # cells 30,30,30,10 m
    # from x = 95 to 115 in 2 s (v = 10): 0.5 s in [90, 100), 1.5 s in [0, 30)
    for x in (np.array([95.0, 115.0]), np.array([95.0, 15.0])):  # unwrapped and wrapped input
        xx = unwrap_ring_positions(np.zeros(2, int), x, L)
        cells = edie_cells(np.zeros(2, int), np.array([0.0, 2.0]), xx, grid)
        np.testing.assert_allclose(cells.total_time_s[0], [1.5, 0.0, 0.0, 0.5], atol=1e-12)
        np.testing.assert_allclose(cells.total_distance_m[0], [15.0, 0.0, 0.0, 5.0], atol=1e-12)
        assert cells.density_vpm[0, 3] == pytest.approx(0.5 / (10.0 * 10.0))  # short last cell's own area


def test_reconstruct_simulation_table_wrapped_equals_unwrapped():
    sc = get_scenario("hv_av1")
    sim = simulate(sc.initial_state(20), sc.params(20).broadcast((1, 20)), 600.0, 0.1, 3000, record_every=5)
    a = reconstruct(trajectory_from_simulation(sim), dx_m=30.0, dt_s=30.0, per_vehicle=True)
    b = reconstruct(trajectory_from_simulation(sim, wrap=True), dx_m=30.0, dt_s=30.0, per_vehicle=True)
    np.testing.assert_allclose(a.total_time_s, b.total_time_s, atol=1e-9)
    np.testing.assert_allclose(a.total_distance_m, b.total_distance_m, atol=1e-9)
    assert a.n_vehicles.max() >= 1
    # per-vehicle entries add up to the cell totals
    pv = a.per_vehicle
    tot = np.zeros(a.grid.shape)
    np.add.at(tot, (pv.t_index, pv.x_index), pv.time_s)
    np.testing.assert_allclose(tot, a.total_time_s, atol=1e-9)
    df = a.to_frame()
    assert list(df.columns[:8]) == [
        "t0_s",
        "t1_s",
        "x0_m",
        "x1_m",
        "density_vpm",
        "flow_vps",
        "speed_mps",
        "n_vehicles",
    ]
    assert np.all(df["density_vpm"] > 0)


def test_max_gap_skips_unobserved_intervals():
    grid = EdieGrid.regular(dx_m=100.0, dt_s=100.0, t0_s=0.0, t1_s=100.0, x0_m=0.0, x1_m=100.0)
    veh = np.zeros(4, int)
    t = np.array([0.0, 1.0, 20.0, 21.0])
    x = np.array([0.0, 1.0, 20.0, 21.0])
    assert edie_cells(veh, t, x, grid).total_time_s[0, 0] == pytest.approx(21.0)
    assert edie_cells(veh, t, x, grid, max_gap_s=5.0).total_time_s[0, 0] == pytest.approx(2.0)


def test_grid_rejects_bad_cells():
    with pytest.raises(ValueError, match="dx_m must be in"):
        EdieGrid.regular(dx_m=0.0, dt_s=1.0, t0_s=0, t1_s=1, x1_m=1)
    with pytest.raises(ValueError, match="ring"):
        EdieGrid(np.array([0.0, 1.0]), np.array([5.0, 10.0]), ring_length_m=10.0)


def test_cells_frame_units(rng):
    df = pd.DataFrame(
        {"vehicle_id": [1, 1], "time_s": [0.0, 10.0], "position_m": [0.0, 100.0], "speed_mps": [10.0, 10.0]}
    )
    cells = reconstruct(df, dx_m=100.0, dt_s=10.0, x0_m=0.0, x1_m=100.0)
    row = cells.to_frame().iloc[0]
    assert row["density_vpm"] == pytest.approx(10.0 / 1000.0)
    assert row["flow_vps"] == pytest.approx(100.0 / 1000.0)
    assert row["speed_mps"] == pytest.approx(10.0)
