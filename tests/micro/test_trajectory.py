import numpy as np
import pandas as pd
import pytest

from gsom_env.micro.ngsim import FT_TO_M, import_ngsim
from gsom_env.micro.ring import simulate
from gsom_env.micro.scenarios import get_scenario
from gsom_env.micro.trajectory import (TrajectoryError, read_trajectory, trajectory_from_simulation,
                                       validate_trajectory, write_trajectory)

from ..conftest import data_path


def small_table():
    return pd.DataFrame({
        "vehicle_id": [1, 1, 1, 2, 2, 2],
        "time_s": [0.0, 0.1, 0.2, 0.0, 0.1, 0.2],
        "position_m": [0.0, 1.0, 2.0, 10.0, 11.0, 12.0],
        "speed_mps": [10.0] * 6,
    })


def test_valid_table_passes_and_gets_default_length():
    df, rep = validate_trajectory(small_table())
    assert rep.n_rows_out == 6 and rep.n_vehicles == 2
    assert (df["length_m"] == 5.0).all()


@pytest.mark.parametrize("mutate, match", [
    (lambda d: d.drop(columns="speed_mps"), r"missing required column\(s\) \['speed_mps'\]"),
    (lambda d: d.rename(columns={"position_m": "position_ft"}), r"'position_ft' has unknown units 'ft'.*0\.3048"),
    (lambda d: d.assign(speed_mps=[10, 10, np.nan, 10, 10, 10]), r"row 2 \(vehicle_id=1, time_s=0\.2\): column "
                                                                  r"'speed_mps' is nan"),
    (lambda d: d.assign(time_s=[0.0, 0.2, 0.1, 0.0, 0.1, 0.2]), r"row 2 \(vehicle_id=1\): time_s=0\.1 goes backwards"),
    (lambda d: d.assign(time_s=[0.0, 0.1, 0.1, 0.0, 0.1, 0.2]), r"row 2 .*duplicate sample"),
    (lambda d: d.assign(position_m=["0", "1", "x", "10", "11", "12"]), r"row 2 .*'position_m' is not a number"),
    (lambda d: d.assign(vehicle_type=["HV", "HV", "HV", "AV", "AV", "robot"]), r"row 5 .*vehicle_type 'robot'"),
    (lambda d: d.iloc[:0], r"no rows"),
])
def test_bad_tables_give_documented_errors(mutate, match):
    with pytest.raises(TrajectoryError, match=match):
        validate_trajectory(mutate(small_table()))


def test_drop_bad_counts_each_reason():
    d = small_table()
    d = pd.concat([d, d.iloc[[4]]], ignore_index=True)  # a duplicate
    d.loc[1, "speed_mps"] = np.inf
    df, rep = validate_trajectory(d, drop_bad=True)
    assert rep.dropped == {"NaN/inf speed_mps": 1, "duplicate (vehicle_id, time_s)": 1}
    assert len(df) == 5
    assert "dropped 1 (NaN/inf speed_mps)" in rep.summary()


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_round_trip_keeps_columns_and_ring_length(tmp_path, suffix):
    sc = get_scenario("hv_av1")
    sim = simulate(sc.initial_state(18), sc.params(18).broadcast((1, 18)), 600.0, 0.1, 100, record_every=10)
    df = trajectory_from_simulation(sim, vehicle_types=sc.vehicle_types(18), wrap=True)
    path = write_trajectory(df, tmp_path / f"traj{suffix}")
    back, rep = read_trajectory(path)
    assert back.attrs["ring_length_m"] == 600.0
    pd.testing.assert_frame_equal(back[df.columns].reset_index(drop=True), df, check_dtype=False, check_exact=False,
                                  rtol=1e-15)
    assert set(back["vehicle_type"]) == {"HV", "AV"}


def test_recording_rate_must_divide():
    sc = get_scenario("hv")
    sim = simulate(sc.initial_state(18), sc.params(18).broadcast((1, 18)), 600.0, 0.1, 100, record_every=2)
    assert trajectory_from_simulation(sim, sample_dt_s=1.0)["time_s"].nunique() == 11
    with pytest.raises(ValueError, match="multiple"):
        trajectory_from_simulation(sim, sample_dt_s=0.25)


def test_ngsim_import_speeds_match_position_differences():
    path = data_path("ngsim_i80_coifman_li_2017", "CoifmanAndLi2017.mat")
    df, rep = import_ngsim(path)
    assert rep.n_vehicles == 2283
    assert df["time_s"].diff().dropna()[df["vehicle_id"].diff().dropna() == 0].round(6).eq(0.1).all()
    # finite-difference speed from positions vs the recorded speed (both now m/s)
    g = df.groupby("vehicle_id")
    fd = g["position_m"].diff() / g["time_s"].diff()
    centred = 0.5 * (df["speed_mps"] + g["speed_mps"].shift(1))
    err = (fd - centred).abs().dropna()
    assert err.median() < 0.1  # m/s
    assert 0.5 * FT_TO_M * 1242 < df["position_m"].min() < df["position_m"].max() < 1519 * FT_TO_M
    assert df["speed_mps"].max() < 30
    assert any("v_Length" in n for n in rep.notes)
