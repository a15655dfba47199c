import numpy as np
import pandas as pd
import pytest

from gsom_env.micro.ngsim import FT_TO_M, import_ngsim
from gsom_env.micro.ring import simulate
from gsom_env.micro.scenarios import get_scenario
from gsom_env.micro.trajectory import (
    TrajectoryError,
    read_trajectory,
    trajectory_from_simulation,
    validate_trajectory,
    write_trajectory,
)

from ..conftest import data_path


def small_table():
    return pd.DataFrame(
        {
            "vehicle_id": [1, 1, 1, 2, 2, 2],
            "time_s": [0.0, 0.1, 0.2, 0.0, 0.1, 0.2],
            "position_m": [0.0, 1.0, 2.0, 10.0, 11.0, 12.0],
            "speed_mps": [10.0] * 6,
        }
    )


def test_valid_table_passes_and_gets_default_length():
    df, rep = validate_trajectory(small_table())
    assert rep.n_rows_out == 6 and rep.n_vehicles == 2
    assert (df["length_m"] == 5.0).all()


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda d: d.drop(columns="speed_mps"), r"missing required column\(s\) \['speed_mps'\]"),
        (lambda d: d.rename(columns={"position_m": "position_ft"}), r"'position_ft' has unknown units 'ft'.*0\.3048"),
        (
            lambda d: d.assign(speed_mps=[10, 10, np.nan, 10, 10, 10]),
            r"row 2 \(vehicle_id=1, time_s=0\.2\): column "
            r"'speed_mps' is nan",
        ),
        (
            lambda d: d.assign(time_s=[0.0, 0.2, 0.1, 0.0, 0.1, 0.2]),
            r"row 2 \(vehicle_id=1\): time_s=0\.1 goes backwards",
        ),
        (lambda d: d.assign(time_s=[0.0, 0.1, 0.1, 0.0, 0.1, 0.2]), r"row 2 .*duplicate sample"),
        (lambda d: d.assign(position_m=["0", "1", "x", "10", "11", "12"]), r"row 2 .*'position_m' is not a number"),
        (lambda d: d.assign(vehicle_type=["HV", "HV", "HV", "AV", "AV", "robot"]), r"row 5 .*vehicle_type 'robot'"),
        (lambda d: d.iloc[:0], r"no rows"),
    ],
)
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
    pd.testing.assert_frame_equal(
        back[df.columns].reset_index(drop=True), df, check_dtype=False, check_exact=False, rtol=1e-15
    )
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


# ----------------------------------------------------------------------------------- plausibility
def platoon(n_veh=3, duration_s=60.0, dt=0.1, gap_m=20.0, length_m=5.0):
    """Vehicles in one lane, speeds varying, positions the exact integral of the speeds."""
    t = np.arange(0.0, duration_s + 1e-9, dt)
    rows = []
    for k in range(n_veh):
        v = 12 + 3 * np.sin(2 * np.pi * t / 20) - 0.01 * k  # followers slightly slower: gaps open slowly
        x = (n_veh - k) * (gap_m + length_m) + np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
        rows.append(
            pd.DataFrame(
                {
                    "vehicle_id": k,
                    "time_s": t,
                    "position_m": x,
                    "speed_mps": v,
                    "length_m": length_m,
                    "leader_id": k - 1 if k else None,
                }
            )
        )
    return pd.concat(rows, ignore_index=True)


def test_consistent_table_passes_the_plausibility_checks():
    df, rep = validate_trajectory(platoon())
    assert rep.n_rows_out == len(df)


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda d: d.assign(speed_mps=d.speed_mps * 3.6), r"speed_mps .* 3\.6 .*km/h: divide it by 3\.6"),
        (lambda d: d.assign(speed_mps=d.speed_mps / 0.3048), r"ft/s while position_m is in metres"),
        (lambda d: d.assign(position_m=d.position_m / 0.3048, length_m=5.0), r"position_m looks like feet"),
        (lambda d: d.assign(time_s=d.time_s * 10), r"0\.1-s frames"),
        (lambda d: d.assign(speed_mps=0.0), r"zero or of the opposite sign"),
    ],
)
def test_wrong_units_are_caught_naming_the_column_and_the_likely_unit(mutate, match):
    with pytest.raises(TrajectoryError, match=match):
        validate_trajectory(mutate(platoon()))
    validate_trajectory(mutate(platoon()), check_units=False, allow_overlap=True)  # the opt-out


def test_implausible_magnitudes_are_errors():
    d = platoon()
    d.loc[5, "speed_mps"] = 120.0
    with pytest.raises(TrajectoryError, match=r"row 5 .*speed_mps = 120 m/s is faster than any road vehicle"):
        validate_trajectory(d)
    with pytest.raises(TrajectoryError, match=r"length_m = 40 m is longer"):
        validate_trajectory(platoon().assign(length_m=40.0), allow_overlap=True)


def test_overlapping_vehicles_are_errors_naming_both():
    d = platoon(gap_m=2.0)
    lead = d.vehicle_id == 0
    d.loc[lead, "position_m"] -= 4.0  # the leader's rear now 2 m behind the follower's front
    with pytest.raises(
        TrajectoryError,
        match=r"vehicle 1 overlaps its leader 0 \(leader from leader_id\): gap = .*"
        r"-2\.00 m",
    ):
        validate_trajectory(d)
    _, rep = validate_trajectory(d, allow_overlap=True)
    assert any("overlap their leader" in n for n in rep.notes)
    # without leader_id the nearest vehicle ahead is checked, per lane when lane_id is given
    no_ids = d.drop(columns="leader_id")
    with pytest.raises(TrajectoryError, match="nearest vehicle ahead at the same time"):
        validate_trajectory(no_ids)
    validate_trajectory(no_ids.assign(lane_id=no_ids.vehicle_id))  # every vehicle in its own lane


def test_wrapped_positions_need_the_ring_length():
    d = platoon(n_veh=2, duration_s=120.0)
    L = 300.0
    wrapped = d.assign(position_m=np.mod(d.position_m, L), leader_id=[(k + 1) % 2 for k in d.vehicle_id])
    wrapped["leader_id"] = (wrapped.vehicle_id - 1) % 2
    with pytest.raises(TrajectoryError, match=r"jumps back by .* wrapped around a ring of about 30\d m; give the ring"):
        validate_trajectory(wrapped.drop(columns="leader_id"))
    validate_trajectory(wrapped, ring_length_m=L)
    validate_trajectory(wrapped.drop(columns="leader_id"), allow_jumps=True, allow_overlap=True)


def test_run_id_vehicle_in_two_runs_and_missing_run_are_errors():
    d = platoon().assign(run_id="A")
    validate_trajectory(d)
    two = d.copy()
    two.loc[two.index[:5], "run_id"] = "B"
    with pytest.raises(TrajectoryError, match=r"vehicle_id 0 appears in runs \['A', 'B'\].*prefix them"):
        validate_trajectory(two)
    miss = d.copy()
    miss.loc[3, "run_id"] = None
    with pytest.raises(TrajectoryError, match=r"row 3 .*'run_id' is missing"):
        validate_trajectory(miss)


def test_zero_length_is_a_point_vehicle_and_negative_lengths_are_errors():
    validate_trajectory(platoon(gap_m=1.0, length_m=0.0))
    with pytest.raises(TrajectoryError, match=r"length_m must be >= 0"):
        validate_trajectory(platoon().assign(length_m=-1.0))


def test_real_data_readers_pass_or_opt_out_explicitly():
    path = data_path("ngsim_i80_coifman_li_2017", "CoifmanAndLi2017.mat")
    _, rep = import_ngsim(path)  # no lengths in this release: overlaps allowed and counted
    assert any("overlap their leader" in n for n in rep.notes)
    with pytest.raises(TrajectoryError, match="overlaps its leader"):
        import_ngsim(path, allow_overlap=False)


def test_write_is_atomic_and_keeps_an_existing_file_on_failure(tmp_path):
    path = tmp_path / "t.csv"
    write_trajectory(platoon(n_veh=1), path)
    before = path.read_bytes()
    bad = platoon(n_veh=1).assign(vehicle_id=[object()] * len(platoon(n_veh=1)))

    class Boom(pd.DataFrame):
        def to_csv(self, *a, **k):
            raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        write_trajectory(Boom(bad), path)
    assert path.read_bytes() == before and list(tmp_path.iterdir()) == [path]


hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=25, deadline=None)
@given(
    v0=st.floats(1.0, 35.0),
    amp=st.floats(0.0, 5.0),
    dt=st.sampled_from([0.033, 0.1, 0.5, 1.0]),
    factor=st.sampled_from([3.6, 1 / 0.3048, 1 / 0.44704]),
)
def test_property_consistent_tables_pass_and_mislabelled_speeds_fail(v0, amp, dt, factor):
    t = np.arange(0.0, 60.0, dt)
    v = np.maximum(v0 + amp * np.sin(t / 5), 0.5)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
    df = pd.DataFrame({"vehicle_id": 1, "time_s": t, "position_m": x, "speed_mps": v})
    validate_trajectory(df)
    with pytest.raises(TrajectoryError):
        validate_trajectory(df.assign(speed_mps=v * factor))


@pytest.mark.parametrize(
    "name, content, kind",
    [
        ("bin.csv", b"\x89\xff\xfe\x00garbage\x00\xff", "CSV"),
        ("empty.csv", b"", "CSV"),
        ("bad.parquet", b"garbage", "parquet"),
    ],
)
def test_unreadable_files_name_the_file_and_the_format(tmp_path, name, content, kind):
    from gsom_env.micro.trajectory import TrajectoryError, read_trajectory

    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(TrajectoryError, match=f"{name} could not be read as {kind}.*docs/contracts.md"):
        read_trajectory(p)
