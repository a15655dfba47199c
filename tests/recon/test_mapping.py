import numpy as np
import torch

from gsom_env.micro.population import DriverDistribution
from gsom_env.micro.ring import RingState, simulate
from gsom_env.micro.trajectory import trajectory_from_simulation
from gsom_env.recon.mapping import (
    FEATURE_NAMES,
    FEATURE_SETS,
    MappingConfig,
    OmegaMapping,
    build_cell_dataset,
    fit_mapping,
    split_cells,
)


def _small_ring():
    rng = np.random.default_rng(2)
    n, L = 20, 400.0
    drv = DriverDistribution().sample((1, n), rng)
    pos = np.arange(n) * L / n
    sim = simulate(
        RingState(pos[None], np.full((1, n), 8.0), np.zeros((1, n))),
        drv.params,
        L,
        0.1,
        3000,
        record_every=1,
        noise_std_mps2=drv.accel_noise_mps2,
        seed=3,
    )
    return trajectory_from_simulation(sim)


def test_features_come_from_each_vehicles_own_samples_in_the_cell():
    df = _small_ring()
    data = build_cell_dataset(df, dx_m=50.0, dt_s=10.0)
    assert data.features.shape[1] == len(FEATURE_NAMES) == 8
    # the density feature is the cell's Edie density
    np.testing.assert_allclose(data.features[:, 0], data.density_vpm[data.cell])
    # speed_mean of the entries of a cell brackets the cell's space-mean speed
    c = 5
    e = data.cell == c
    assert data.features[e, 1].min() - 1e-9 <= data.speed_mps[c] <= data.features[e, 1].max() + 1e-9
    assert np.all(data.features[:, 2] >= 0) and np.all(data.features[:, 6] >= np.abs(data.features[:, 5]) - 1e-12)
    assert set(FEATURE_SETS) == {
        "MACRO",
        "MICRO-v",
        "MICRO-a",
        "MICRO-j",
        "MICRO",
        "MACRO-v",
        "MACRO-a",
        "MACRO-j",
        "ALL",
    }


def test_mapping_learns_a_sum_over_vehicles(tmp_path):
    torch.set_num_threads(1)
    df = _small_ring()
    data = build_cell_dataset(df, dx_m=50.0, dt_s=10.0)
    # a target that is exactly a sum of per-vehicle terms: sum_k speed_mean_k / 10
    target = np.bincount(data.cell, weights=data.features[:, 1] / 10.0, minlength=len(data))
    train = split_cells("random", data, ratio=0.7, seed=0)
    m = fit_mapping(data, target, train, MappingConfig(features="MICRO-v", hidden_layers=2, width=20, epochs=600))
    pred = m.predict(data.features, data.cell, len(data))
    rel = np.abs(pred[~train] - target[~train]) / target[~train]
    assert np.median(rel) < 0.03
    back = OmegaMapping.load(m.save(tmp_path / "map.pt"))
    np.testing.assert_array_equal(back.predict(data.features, data.cell, len(data)), pred)


def test_splits_partition_as_documented():
    df = _small_ring()
    data = build_cell_dataset(df, dx_m=50.0, dt_s=10.0)
    omega = np.linspace(0.5, 1.5, len(data))
    assert split_cells("random", data, ratio=0.25).sum() == round(0.25 * len(data))
    assert np.array_equal(split_cells("omega", data, omega), omega < 1.0)
    t = split_cells("time", data)
    assert data.t0_s[t].max() < data.t0_s[~t].min()
    d = split_cells("density", data, density_range_vpkm=(40, 60))
    assert np.all((data.density_vpm[d] >= 0.04) & (data.density_vpm[d] <= 0.06))


def test_mean_aggregation_learns_a_cell_mean_that_a_sum_cannot(tmp_path):
    """A target that is the mean of per-vehicle terms (speed_mean / 10) over cells holding different
    numbers of vehicles: aggregate="mean" learns it, the paper's sum cannot (the count is no feature)."""
    torch.set_num_threads(1)
    df = _small_ring()
    data = build_cell_dataset(df, dx_m=20.0, dt_s=2.0)  # small cells: 1 to 3 vehicles each
    n = np.bincount(data.cell, minlength=len(data))
    assert n.min() < n.max()  # the counts do vary
    target = np.bincount(data.cell, weights=data.features[:, 1] / 10.0, minlength=len(data)) / n
    train = split_cells("random", data, ratio=0.7, seed=0)
    err = {}
    for agg in ("mean", "sum"):
        m = fit_mapping(
            data, target, train, MappingConfig(features="MICRO-v", hidden_layers=2, width=20, epochs=600, aggregate=agg)
        )
        pred = m.predict(data.features, data.cell, len(data))
        err[agg] = np.median(np.abs(pred[~train] - target[~train]) / target[~train])
    assert err["mean"] < 0.04 and err["sum"] > 0.1, err  # measured: 0.021 and 0.180
    back = OmegaMapping.load(m.save(tmp_path / "map.pt"))  # the setting survives save / load
    assert back.config.aggregate == "sum"
    with np.testing.assert_raises_regex(ValueError, "aggregate must be 'sum'"):
        fit_mapping(data, target, train, MappingConfig(aggregate="median"))
