"""Real-data loaders; skipped with a clear reason where ../shared/data is absent."""

import numpy as np
import pytest

from gsom_env.datasets import load_arizona_ring, load_cats, load_ngsim_pairs, load_openacc
from gsom_env.recon.edie import reconstruct
from gsom_env.recon.pairing import extract_pairs

from ..conftest import DATA_DIR, data_path


def _consistent_speed(df, max_dt=0.15, tol=0.2):
    errs = []
    for _, g in df.groupby("vehicle_id"):
        dx, dt = np.diff(g.position_m.to_numpy()), np.diff(g.time_s.to_numpy())
        m = dt < max_dt
        errs.append(np.abs(dx[m] / dt[m] - 0.5 * (g.speed_mps.to_numpy()[1:] + g.speed_mps.to_numpy()[:-1])[m]))
    return np.median(np.concatenate(errs)) < tol


def test_arizona_ring_length_and_gaps():
    data_path("ring_stern2018_arizona_expA")
    d = load_arizona_ring(DATA_DIR, resample_hz=10)
    L = d.meta["ring_length_m"]
    assert 255 < L < 265
    assert d.table["vehicle_id"].nunique() == 20
    pairs = extract_pairs(d.table, min_duration_s=60)
    assert len(pairs) == 20
    gaps = np.where(pairs.mask, pairs.gap_m, np.nan)
    assert 1.0 < np.nanmin(gaps) and np.nanmax(gaps) < 40.0  # no -252 m gap: the ring closes
    cells = reconstruct(d.table, dx_m=26.0, dt_s=30.0)
    assert (cells.density_vpm * cells.grid.area).sum() == pytest.approx(20 * np.ptp(d.table.time_s), rel=1e-9)


def test_openacc_platoons_chain_through_spacing():
    data_path("openacc_astazero_pairs")
    d = load_openacc(DATA_DIR)
    assert d.table["vehicle_id"].nunique() == 20  # 4 runs x 5 cars
    pairs = extract_pairs(d.table, min_duration_s=60)
    assert len(pairs) == 16
    assert set(d.table.loc[d.table.vehicle_id.str.startswith("040719_platoon7/"), "vehicle_type"]) >= {"AV"}
    assert set(d.table.loc[d.table.vehicle_id == "040719_platoon3/3", "vehicle_type"]) == {"HV"}
    assert np.nanmin(np.where(pairs.mask, pairs.gap_m, np.nan)) > 1.0


def test_ngsim_pairs_in_si():
    data_path("ngsim_i80_cf_pairs")
    d = load_ngsim_pairs(DATA_DIR, periods=["0400pm"])
    pairs = extract_pairs(d.table, min_duration_s=40)
    assert len(pairs) >= 30
    assert pairs.follower_v_mps.max() < 20  # congested I-80: < 16 m/s
    assert _consistent_speed(d.table)


def test_cats_gps_to_distance_and_outliers():
    data_path("cats_acc_tampa")
    d = load_cats(DATA_DIR, tests=["test1118/test1"])
    assert d.dropped.get("outlier time stamp", 0) > 0  # veh 5 of this test has day-off stamps
    assert _consistent_speed(d.table)
    assert set(d.table.vehicle_type) == {"HV", "AV"}
    strict = extract_pairs(d.table, min_duration_s=30)
    filled = extract_pairs(d.table, min_duration_s=30, fill_gaps_s=2.0)
    assert len(filled) == 4 > len(strict)  # veh 4 and 5 have recording gaps of up to ~1.6 s
    np.testing.assert_allclose(np.diff(filled.time_s[0, : filled.n[0]]), 0.1, atol=1e-6)
