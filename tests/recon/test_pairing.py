import numpy as np
import pandas as pd

from gsom_env.micro.ring import simulate
from gsom_env.micro.scenarios import get_scenario
from gsom_env.micro.trajectory import trajectory_from_simulation
from gsom_env.recon.pairing import assign_leaders, extract_pairs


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
        rows.append(pd.DataFrame({"vehicle_id": vid, "time_s": t, "position_m": x0 + 10 * t, "speed_mps": 10.0,
                                  "lane_id": lane}))
    df = assign_leaders(pd.concat(rows, ignore_index=True))
    lead = df.groupby("vehicle_id")["leader_id"].first()
    assert lead["a"] == "b" and lead["b"] == "d" and pd.isna(lead["d"]) and pd.isna(lead["c"])


def test_pairs_split_at_leader_change_and_gaps():
    t = np.arange(0, 100, 0.1)
    f = pd.DataFrame({"vehicle_id": "f", "time_s": t, "position_m": 10 * t, "speed_mps": 10.0,
                      "leader_id": np.where(t < 60, "l1", "l2")})
    l1 = pd.DataFrame({"vehicle_id": "l1", "time_s": t, "position_m": 10 * t + 30, "speed_mps": 10.0,
                       "leader_id": None})
    l2 = l1.assign(vehicle_id="l2", position_m=10 * t + 40)
    pairs = extract_pairs(pd.concat([f, l1, l2], ignore_index=True), min_duration_s=20,
                          longest_per_follower=False)
    assert sorted(pairs.leader_id.tolist()) == ["l1", "l2"]
    assert sorted((pairs.n - 1) * pairs.dt_s) == [np.round(39.9, 6), np.round(59.9, 6)] or np.allclose(
        sorted((pairs.n - 1) * pairs.dt_s), [39.9, 59.9])
    assert pairs.status.get("l1") == "no_leader"
