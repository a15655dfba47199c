import numpy as np
import pandas as pd
import pytest

from gsom_env.micro.ring import simulate
from gsom_env.micro.scenarios import get_scenario
from gsom_env.micro.trajectory import trajectory_from_simulation
from gsom_env.recon.pairing import assign_leaders, extract_pairs, leader_inference


def test_ring_leader_is_next_vehicle_around():
    sc = get_scenario("hv")
    sim = simulate(sc.initial_state(18), sc.params(18).broadcast((1, 18)), 600.0, 0.1, 300, record_every=10)
    df = trajectory_from_simulation(sim, wrap=True).drop(columns="leader_id")
    led = assign_leaders(df)
    expected = (led["vehicle_id"] + 1) % 18
    assert (led["leader_id"].astype(int) == expected).all()
    pairs = extract_pairs(led, min_duration_s=20)
    assert len(pairs) == 18
    # gaps in the follower's frame are the ring gaps (the wrap-around pair included)
    assert pairs.gap_m.min() > 0 and pairs.gap_m.max() < 600


def test_open_road_nearest_ahead_in_same_lane():
    t = np.arange(0, 30, 0.5)
    rows = []
    for vid, x0, lane in (("a", 0.0, 1), ("b", 30.0, 1), ("c", 15.0, 2), ("d", 60.0, 1)):
        rows.append(
            pd.DataFrame(
                {"vehicle_id": vid, "time_s": t, "position_m": x0 + 10 * t, "speed_mps": 10.0, "lane_id": lane}
            )
        )
    df = assign_leaders(pd.concat(rows, ignore_index=True))
    lead = df.groupby("vehicle_id")["leader_id"].first()
    assert lead["a"] == "b" and lead["b"] == "d" and pd.isna(lead["d"]) and pd.isna(lead["c"])


def test_pairs_split_at_leader_change_and_gaps():
    t = np.arange(0, 100, 0.1)
    f = pd.DataFrame(
        {
            "vehicle_id": "f",
            "time_s": t,
            "position_m": 10 * t,
            "speed_mps": 10.0,
            "leader_id": np.where(t < 60, "l1", "l2"),
        }
    )
    l1 = pd.DataFrame(
        {"vehicle_id": "l1", "time_s": t, "position_m": 10 * t + 30, "speed_mps": 10.0, "leader_id": None}
    )
    l2 = l1.assign(vehicle_id="l2", position_m=10 * t + 40)
    pairs = extract_pairs(pd.concat([f, l1, l2], ignore_index=True), min_duration_s=20, longest_per_follower=False)
    assert sorted(pairs.leader_id.tolist()) == ["l1", "l2"]
    assert sorted((pairs.n - 1) * pairs.dt_s) == [np.round(39.9, 6), np.round(59.9, 6)] or np.allclose(
        sorted((pairs.n - 1) * pairs.dt_s), [39.9, 59.9]
    )
    assert pairs.status.get("l1") == "no_leader"


def _pair_table(run, t, x0_f=0.0, gap=25.0, v=10.0, ids=("f", "l")):
    f = pd.DataFrame({"vehicle_id": ids[0], "time_s": t, "position_m": x0_f + v * t, "speed_mps": v, "run_id": run})
    ld = f.assign(vehicle_id=ids[1], position_m=x0_f + gap + 5.0 + v * t)
    return pd.concat([f, ld], ignore_index=True)


def test_inferred_leaders_never_cross_runs_and_are_reported():
    t = np.arange(0, 40, 0.1)
    # two experiments recorded with the same clock; run B's car sits between A's two cars
    a = _pair_table("A", t, ids=("A/f", "A/l"))
    b = _pair_table("B", t, x0_f=10.0, ids=("B/f", "B/l"))
    both = pd.concat([a, b], ignore_index=True)
    pairs = extract_pairs(both, min_duration_s=20)
    lead = dict(zip(pairs.follower_id, pairs.leader_id))
    assert lead == {"A/f": "A/l", "B/f": "B/l"}
    assert pairs.leader_source == "inferred: nearest vehicle of the same run ahead at the same time (no lane_id)"
    crossed = extract_pairs(both.drop(columns="run_id"), min_duration_s=20)
    assert dict(zip(crossed.follower_id, crossed.leader_id))["A/f"] == "B/f"  # what run_id prevents
    assert leader_inference(both.drop(columns="run_id")).startswith("inferred: nearest vehicle ahead")


def test_a_leader_id_into_another_run_is_no_leader():
    t = np.arange(0, 40, 0.1)
    a = _pair_table("A", t, ids=("A/f", "A/l"))
    a["leader_id"] = np.where(a.vehicle_id == "A/f", "B/l", None)
    b = _pair_table("B", t, ids=("B/f", "B/l"))
    pairs = extract_pairs(pd.concat([a, b], ignore_index=True), min_duration_s=20)
    assert len(pairs) == 0 and pairs.status["A/f"] == "no_leader"


def test_a_followers_pair_does_not_depend_on_other_vehicles_sampling():
    t = np.arange(0, 60, 0.1)
    base = _pair_table("A", t, ids=("f", "l")).drop(columns="run_id")
    coarse = pd.DataFrame(
        {"vehicle_id": "slow", "time_s": np.arange(0, 60, 1.0), "position_m": 1e4 + np.arange(60.0), "speed_mps": 1.0}
    )
    alone = extract_pairs(
        base.assign(leader_id=np.where(base.vehicle_id == "f", "l", None)), min_duration_s=20, resample_dt_s=0.2
    )
    mixed_df = pd.concat([base, coarse], ignore_index=True)
    mixed_df["leader_id"] = np.where(mixed_df.vehicle_id == "f", "l", None)
    mixed = extract_pairs(mixed_df, min_duration_s=20, resample_dt_s=0.2)
    np.testing.assert_array_equal(alone.time_s, mixed.time_s)
    assert alone.dt_s[0] == pytest.approx(0.2)
