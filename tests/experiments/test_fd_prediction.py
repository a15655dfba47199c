import numpy as np
import pytest

from gsom_env.experiments.fd_prediction import (
    bootstrap_ci,
    in_cell_mean_speed,
    observed_vehicles,
    persistence_speed,
    shared_vehicle_share,
    speed_errors,
    time_blocked_split,
    vehicle_split,
)
from gsom_env.recon.mapping import FEATURE_NAMES, CellDataset


def _cells(t0, vehicles, speeds, samples, x0=None, dt=5.0):
    """A CellDataset with given per-cell vehicles, their mean speeds and sample counts."""
    cell = np.concatenate([np.full(len(v), i) for i, v in enumerate(vehicles)])
    feats = np.zeros((cell.size, len(FEATURE_NAMES)))
    feats[:, FEATURE_NAMES.index("speed_mean")] = np.concatenate(speeds)
    n = len(vehicles)
    z = np.zeros(n)
    return CellDataset(
        z + 0.05,
        np.arange(n) + 5.0,
        z + 0.25,
        np.asarray(t0, float),
        z if x0 is None else np.asarray(x0, float),
        z - 1,
        np.array([len(v) for v in vehicles]),
        cell,
        feats,
        {"dt_s": dt},
        vehicle=np.concatenate(vehicles).astype(int),
        n_samples=np.concatenate(samples).astype(int),
    )


def test_in_cell_mean_is_time_weighted_and_follows_the_observed_vehicles():
    d = _cells([0, 5], [[0, 1], [1, 2]], [[4.0, 10.0], [6.0, 9.0]], [[30, 10], [10, 40]])
    np.testing.assert_allclose(in_cell_mean_speed(d), [(4 * 30 + 10 * 10) / 40, (6 * 10 + 9 * 40) / 50])
    keep = d.vehicle != 1
    np.testing.assert_allclose(in_cell_mean_speed(d, keep), [4.0, 9.0])
    assert np.isnan(in_cell_mean_speed(d, np.zeros(4, bool))).all()


def test_persistence_is_the_same_place_one_row_earlier():
    d = _cells([0, 0, 5, 10], [[0], [1], [0], [1]], [[1.0]] * 4, [[1]] * 4, x0=[0, 84, 0, 84])
    p = persistence_speed(d)
    assert np.isnan(p[0]) and np.isnan(p[1]) and p[2] == d.speed_mps[0] and np.isnan(p[3])  # x=84 at t=5 missing


def test_time_blocked_split_purges_training_cells_that_share_a_test_vehicle():
    # vehicle 3 is in cell t=15 (train) and t=20 (test): that training cell goes
    d = _cells(
        [0, 5, 10, 15, 20], [[0], [1], [2], [3], [3, 4]], [[1.0]] + [[1.0]] * 3 + [[1.0, 1.0]], [[1]] * 4 + [[1, 1]]
    )
    train, test, rep = time_blocked_split(d, 0.8)
    assert test.tolist() == [False, False, False, False, True]
    assert train.tolist() == [True, True, True, False, False]
    assert rep["purged_cells"] == 1 and rep["shared_vehicle_share"] == 0.0
    assert shared_vehicle_share(d, np.array([1, 1, 1, 1, 0], bool), test) == 0.5


def test_vehicle_split_keeps_test_vehicles_out_of_training_features():
    rng = np.random.default_rng(0)
    veh = [rng.choice(40, 6, replace=False) for _ in range(50)]
    d = _cells(np.arange(50) * 5.0, veh, [np.ones(6)] * 50, [np.ones(6)] * 50)
    train, test, keep, rep = vehicle_split(d, 0.8, seed=1)
    seen = set(d.vehicle[keep & train[d.cell]])
    used = set(d.vehicle[keep & test[d.cell]])
    assert seen and used and not (seen & used)
    assert rep["training_vehicles"] + rep["test_vehicles"] == len(np.unique(d.vehicle))
    sub = d.select_entries(keep)
    assert shared_vehicle_share(sub, train, test) == 0.0
    obs = observed_vehicles(d, 0.1, seed=0)
    assert len(np.unique(d.vehicle[obs])) == 4


def test_errors_are_rms_and_mean_abs_of_relative_errors():
    e = speed_errors([11.0, 9.0, 13.0, 5.0], [10.0, 10.0, 10.0, 0.2])  # the 0.2 m/s cell is below the floor
    assert e["cells"] == 3
    assert e["rms_pct"] == pytest.approx(100 * np.sqrt((0.01 + 0.01 + 0.09) / 3))
    assert e["mean_abs_pct"] == pytest.approx(100 * (0.1 + 0.1 + 0.3) / 3)
    lo, hi = bootstrap_ci(np.array([11.0, 9.0, 13.0]), np.array([10.0, 10.0, 10.0]), n_boot=500)["rms_pct"]
    assert 10.0 <= lo <= e["rms_pct"] <= hi <= 30.0 + 1e-9
