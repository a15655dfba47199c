import warnings

import gymnasium as gym
import highway_env  # noqa: F401
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from gsom_env.envs.highway import MacroViewWrapper, OVMVehicle
from gsom_env.micro.trajectory import validate_trajectory
from gsom_env.recon.edie import reconstruct

CFG = {
    "other_vehicles_type": "gsom_env.envs.highway.OVMVehicle",
    "vehicles_count": 15,
    "duration": 12,
    "lanes_count": 3,
    "policy_frequency": 2,
}


def _env():
    return MacroViewWrapper(
        gym.make("highway-v0", config=CFG), cell_dx_m=50.0, cell_dt_s=2.0, x0_m=0.0, x1_m=2000.0, max_steps=40
    )


def test_highway_env_with_ovm_traffic_passes_check_env_through_the_wrapper():
    env = _env()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=UserWarning)  # highway-env's own deprecation notes
        check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=1)
    others = [v for v in env.unwrapped.road.vehicles if v is not env.unwrapped.vehicle]
    assert all(isinstance(v, OVMVehicle) for v in others)
    assert len({round(v.ovm["time_gap_s"], 9) for v in others}) == len(others)  # every driver its own parameters


def test_ovm_acceleration_follows_the_model():
    env = _env()
    env.reset(seed=0)
    road = env.unwrapped.road
    car = next(v for v in road.vehicles if isinstance(v, OVMVehicle))
    front, _ = road.neighbour_vehicles(car, car.lane_index)
    p = car.ovm
    if front is None:
        pytest.skip("no leader in this draw")
    gap = car.lane_distance_to(front) - 0.5 * (car.LENGTH + front.LENGTH)
    expected = (np.clip((gap - p["s0_m"]) / p["time_gap_s"], 0, p["v_free_mps"]) - car.speed) / p["tau_s"] + p[
        "beta_per_s"
    ] * (front.speed - car.speed)
    assert car.acceleration(car, front) == pytest.approx(np.clip(expected, -6.0, 3.0))


def test_wrapper_cells_equal_offline_reconstruction_of_the_recording():
    env = _env()
    env.reset(seed=3)
    for _ in range(20):
        _, _, term, trunc, info = env.step(1)
        if term or trunc:
            break
    rho, q, v, ok = env.cells()
    df, _ = validate_trajectory(env.trajectory_table())
    k = rho.shape[1]
    assert k >= 5
    for lane in range(env.n_lanes):
        if (df["lane_id"] == lane).sum() < 2:
            continue
        cells = reconstruct(
            df, dx_m=50.0, dt_s=2.0, lane=lane, t0_s=0.0, t1_s=k * 2.0, x0_m=0.0, x1_m=2000.0, max_gap_s=0.75
        )  # one policy step is 0.5 s: never interpolate across a lane visit
        np.testing.assert_allclose(rho[lane], cells.density_vpm[:k], rtol=0, atol=1e-12)
        np.testing.assert_allclose(q[lane], cells.flow_vps[:k], rtol=0, atol=1e-12)
    m = info["macro"]
    assert m["rows_completed"] == k and m["fd_scatter_count"] == int(ok.sum())


def test_simulated_highway_dataset_runs_its_full_duration_with_lane_changes_and_avs():
    from gsom_env.envs.highway_data import simulate_highway
    from gsom_env.micro.trajectory import validate_trajectory

    df, meta = simulate_highway(seed=0, duration_s=15.0)
    assert df["time_s"].max() - df["time_s"].min() >= 14.5  # the ego no longer ends the recording early
    assert meta["lane_changes"] > 0 and 0.0 < meta["av_share"] < 0.5
    assert set(df["vehicle_type"]) == {"AV", "HV"}
    validate_trajectory(df)
