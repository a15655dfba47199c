import json

import numpy as np
import pytest

from gsom_env.experiments import fd_table
from gsom_env.experiments.fd_table import DatasetSpec, FDTableConfig, mean_speed_baseline, run_fd_table
from gsom_env.recon.mapping import FEATURE_NAMES, CellDataset

from ..conftest import data_path


def _dataset(speeds_per_cell):
    """A CellDataset whose vehicles have the given own mean speeds, cell by cell."""
    cell = np.concatenate([np.full(len(s), i) for i, s in enumerate(speeds_per_cell)])
    feats = np.zeros((cell.size, len(FEATURE_NAMES)))
    feats[:, FEATURE_NAMES.index("speed_mean")] = np.concatenate(speeds_per_cell)
    n = len(speeds_per_cell)
    z = np.zeros(n)
    return CellDataset(
        z + 0.05, z + 5.0, z + 0.25, z, z, z - 1, np.array([len(s) for s in speeds_per_cell]), cell, feats
    )


def test_mean_speed_baseline_is_the_plain_mean_of_the_vehicles_own_speeds():
    data = _dataset([[4.0, 6.0, 11.0], [2.0], [3.0, 5.0]])
    np.testing.assert_allclose(mean_speed_baseline(data), [7.0, 2.0, 4.0])


def test_run_fd_table_writes_the_contract_keys_and_reports(tmp_path, tiny_road_cells, monkeypatch):
    tiny_cells = tiny_road_cells
    spec = DatasetSpec(
        lambda data_dir, cfg: tiny_cells,
        0.8,
        ("sum", "mean"),
        "mean",
        "tiny",
        splits=("time_blocked", "random", "vehicle"),
        scarce_data=True,
    )
    monkeypatch.setitem(fd_table.DATASETS, "tiny", spec)
    cfg = FDTableConfig(fd_epochs=40, mapping_epochs=20, datasets=("tiny",), scarce_draws=2, n_boot=200)
    res = run_fd_table(tmp_path, cfg, json_out=tmp_path / "out.json", progress=False)
    saved = json.loads((tmp_path / "out.json").read_text())
    assert saved.keys() == res.keys() == {"tiny"}
    r = saved["tiny"]
    for k in (
        "V_rho_pct",
        "V_rho_omega_pct",
        "mean_speed_baseline_pct",
        "cells",
        "slow_cells",
        "V_rho_omega_sum_pct",
        "V_rho_omega_mean_pct",
        "V_rho_rel_l2_pct",
        "mean_speed_baseline_rel_l2_pct",
        "persistence_pct",
        "in_cell_mean_pct",
        "constant_pct",
        "rms_pct",
        "mean_abs_pct",
        "random_split",
        "vehicle_split",
        "scarce_data",
    ):
        assert k in r, k
    assert r["split"] == "time_blocked" and r["split_report"]["shared_vehicle_share"] == 0.0
    for name in ("V_rho", "V_rho_omega", "persistence", "in_cell_mean", "constant", "mean_speed_baseline"):
        assert r[f"{name}_rms_pct"] == r[f"{name}_pct"] == r["rms_pct"][name]  # E_FD is the RMS form
        assert 0 <= r[f"{name}_mean_abs_pct"] <= r[f"{name}_pct"] + 1e-9
        lo, hi = r[f"{name}_ci95_pct"]
        assert lo <= r[f"{name}_pct"] <= hi
    assert r["V_rho_omega_pct"] == r["V_rho_omega_mean_pct"] and r["aggregation"] == "mean"
    assert r["cells"] == len(tiny_cells)
    assert r["slow_cells"] == int((tiny_cells.speed_mps < 3.0).sum())
    assert r["in_cell_mean_pct"] < 1.0  # every vehicle observed: the cell's own speed, up to sampling
    assert r["random_split"]["shared_vehicle_share"] > 0.5 and r["vehicle_split"]["shared_vehicle_share"] == 0.0
    fr = [it["fraction"] for it in r["scarce_data"]]
    assert fr == [0.05, 0.1, 0.2]
    for it in r["scarce_data"]:
        assert {"fraction", "V_rho_omega_pct", "observed_mean_pct", "V_rho_pct", "draws"} <= set(it)
        assert len(it["draws"]) == 2 and np.isfinite(it["observed_mean_pct"])
    for f in ("fd_table.md", "fd_table.png", "fd_table_config.json"):
        assert (tmp_path / f).stat().st_size > 0
    md = (tmp_path / "fd_table.md").read_text()
    assert "in-cell mean" in md and "scarce data" in md and "FD constraints" in md
    with pytest.raises(ValueError, match="unknown dataset"):
        run_fd_table(tmp_path, FDTableConfig(datasets=("nope",)), progress=False)


def test_ngsim_all_lanes_cells_are_the_papers_layout():
    root = data_path("ngsim_i80_coifman_li_2017").parent
    data = fd_table.dataset_cells("ngsim_all_lanes", root)
    assert len(data) == 201  # 1003 s in 5 s rows, one 84 m cell per row
    assert np.ptp(data.x0_m) == 0.0
    assert data.density_vpm.min() * 1000 > 150  # summed over 6 lanes
    assert np.median(data.n_vehicles) >= 25
    assert int((data.speed_mps < 3.0).sum()) == 0
    with pytest.raises(FileNotFoundError):
        fd_table.dataset_cells("ngsim_all_lanes", root / "nowhere")
