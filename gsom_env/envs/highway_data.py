"""A simulated multi-lane highway dataset for the data-driven omega (Sec. 5), made through the
highway-env bridge: a stand-in for TGSIM.

``highway-v0`` with 4 lanes and a heterogeneous population (``HeteroTraffic``): 60 % OVM drivers
with their own parameters (``OVMVehicle``), 30 % IDM drivers with highway-env's randomised
behaviour, 10 % AVs driving a constant-time-gap ACC (``ACCVehicle``, no lane changes); the ego
vehicle is replaced by one more ACC vehicle at reset (highway-env's own ego, a target-speed
MDPVehicle, does not follow and soon rear-ends a slower car, which would end the recording) and is
recorded as an AV too. Lane changes are MOBIL. The
recording (5 Hz) is the trajectory table; its cells (100 m x 5 s per lane, over the 10 km road)
are the CellDataset of ``reproduce_fd_table.py``'s ``highway_sim`` row. Seeded.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym
import numpy as np
import pandas as pd
from highway_env.vehicle.behavior import IDMVehicle

from .highway import MacroViewWrapper, OVMVehicle

if TYPE_CHECKING:
    from highway_env.envs.common.abstract import AbstractEnv

__all__ = ["HeteroTraffic", "ACCVehicle", "simulate_highway", "highway_cell_dataset", "HIGHWAY_CONFIG"]

SHARES = {"ovm": 0.6, "idm": 0.3, "acc": 0.1}
HIGHWAY_CONFIG: dict[str, Any] = {
    "lanes_count": 4,
    "vehicles_count": 60,
    "duration": 300,
    "policy_frequency": 5,
    "simulation_frequency": 15,
    "vehicles_density": 1.5,
    "other_vehicles_type": "gsom_env.envs.highway_data.HeteroTraffic",
}


class ACCVehicle(IDMVehicle):
    """An AV: constant-time-gap ACC (h = 1.2 s, s0 = 3 m, k_s = 0.2, k_v = 0.6), keeps its lane."""

    IS_AV = True

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.enable_lane_change = False
        self.target_speed = 27.0

    def acceleration(self, ego_vehicle, front_vehicle=None, rear_vehicle=None) -> float:
        if ego_vehicle is not self:
            return super().acceleration(ego_vehicle, front_vehicle, rear_vehicle)
        v = float(self.speed)
        a = 0.5 * (self.target_speed - v)
        if front_vehicle is not None:
            gap = self.lane_distance_to(front_vehicle) - 0.5 * (self.LENGTH + front_vehicle.LENGTH)
            a = min(a, 0.2 * (gap - 3.0 - 1.2 * v) + 0.6 * (float(front_vehicle.speed) - v))
        return float(np.clip(a, -6.0, 2.0))


class HeteroTraffic(IDMVehicle):
    """``other_vehicles_type`` that creates OVM, IDM and ACC vehicles in the shares of SHARES."""

    @classmethod
    def create_random(cls, road, *args, **kwargs):
        u = road.np_random.uniform()
        kind = OVMVehicle if u < SHARES["ovm"] else (IDMVehicle if u < SHARES["ovm"] + SHARES["idm"] else ACCVehicle)
        return kind.create_random(road, *args, **kwargs)


class _EgoAsACC(gym.Wrapper):
    """Swap highway-env's ego vehicle for an :class:`ACCVehicle` in the same state at reset, so
    that the ego drives itself (its actions are ignored) and the episode runs its full duration."""

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        u = self.env.unwrapped
        ego = u.vehicle
        acc = ACCVehicle.create_from(ego)
        u.road.vehicles[u.road.vehicles.index(ego)] = acc
        u.controlled_vehicles = [acc]
        return obs, info


def simulate_highway(*, seed: int = 0, duration_s: float = 300.0, progress: bool = False) -> tuple[pd.DataFrame, dict]:
    """Run the scenario; return (trajectory table, metadata)."""
    import highway_env  # noqa: F401  (registers highway-v0)
    from tqdm.auto import tqdm

    cfg = {**HIGHWAY_CONFIG, "duration": duration_s}
    env = MacroViewWrapper(
        _EgoAsACC(gym.make("highway-v0", config=cfg)),
        cell_dx_m=100.0,
        cell_dt_s=5.0,
        x0_m=0.0,
        x1_m=10_000.0,
        max_steps=int(duration_s * cfg["policy_frequency"]) + 5,
    )
    env.reset(seed=seed)
    hw = cast("AbstractEnv", env.unwrapped)
    idle = hw.action_type.actions_indexes["IDLE"]
    for _ in tqdm(range(int(duration_s * cfg["policy_frequency"])), desc="highway-env", disable=not progress):
        _, _, term, trunc, _ = env.step(idle)
        if term or trunc:
            break
    df = env.trajectory_table()
    road = hw.road
    kinds = {env._ids[v]: ("AV" if getattr(v, "IS_AV", False) or v is hw.vehicle else "HV") for v in road.vehicles}
    df["vehicle_type"] = df["vehicle_id"].map(kinds).fillna("HV")
    meta = {
        "vehicles": int(df["vehicle_id"].nunique()),
        "samples": len(df),
        "lane_changes": int((df.groupby("vehicle_id")["lane_id"].diff().fillna(0) != 0).sum()),
        "av_share": float(np.mean(list(kinds.values()) == np.array("AV"))),
        "config": cfg,
    }
    env.close()
    return df, meta


def highway_cell_dataset(*, seed: int = 0, duration_s: float = 300.0):
    """The CellDataset (per lane, 100 m x 5 s) of the simulated highway."""
    from ..recon.mapping import build_cell_dataset

    df, meta = simulate_highway(seed=seed, duration_s=duration_s)
    data = build_cell_dataset(df, dx_m=100.0, dt_s=5.0, per_lane=True, x0_m=0.0, x1_m=10_000.0, max_gap_s=0.3)
    data.meta.update(meta)
    data.meta["is_av"] = _av_cells(df, data)
    return data


def _av_cells(df, data) -> list:
    """Per cell: does an AV drive in it (for the AV-vs-HV cell analysis of Sec. 5.3)."""
    t0 = df["time_s"].min()
    j = np.floor((df["time_s"] - t0) / 5.0).astype(int)
    i = np.floor(df["position_m"] / 100.0).astype(int)
    av = df["vehicle_type"] == "AV"
    keys = set(zip(df.loc[av, "lane_id"], j[av], i[av]))
    cj = np.round((data.t0_s - t0) / 5.0).astype(int)
    ci = np.round(data.x0_m / 100.0).astype(int)
    return [bool((ln, a, b) in keys) for ln, a, b in zip(data.lane, cj, ci)]
