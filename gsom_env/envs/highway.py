"""Bridge to highway-env: OVM drivers for any scenario, and the macroscopic view of any env.

``OVMVehicle`` is a highway-env vehicle whose longitudinal control is the optimal velocity model
(DESIGN 2.1) with its own parameters per vehicle, drawn at creation from ``OVMVehicle.POPULATION``
(uniform ranges; set it, or pass ``config["ovm_population"]`` to :class:`MacroViewWrapper`):

    config = {"other_vehicles_type": "gsom_env.envs.highway.OVMVehicle"}

Lane changes stay MOBIL (highway-env's IDM vehicle logic, which calls ``acceleration`` for the
vehicles it reasons about: an OVM vehicle then uses that vehicle's own OVM parameters, as IDM
uses its own). The net gap is the centre distance along the lane minus half of each length.

``MacroViewWrapper`` records, at every env step, every vehicle of the road (id, time, lane,
longitudinal lane coordinate, speed) and accumulates exact Edie cells per lane online: each
step, the segment of every vehicle that stayed in its lane is added with the reconstruction
core (a vehicle that changes lane between two steps contributes nothing for that step, in
either lane, exactly as a per-lane offline reconstruction of the recorded table gives).
``info["macro"]`` then holds the latest completed row per lane (density, flow, speed, cell
validity), omega from a data-driven mapping file when given (else omega = v / V(rho) with a
given V(rho) file, else zeros), the episode's FD scatter and the reconstruction error E_FD of
V(rho) when an FD file is given. ``trajectory_table()`` returns the recording in the trajectory
table format (DESIGN 4).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, cast

import numpy as np
import pandas as pd
from gymnasium import Wrapper
from gymnasium.utils import RecordConstructorArgs
from highway_env.vehicle.behavior import IDMVehicle

from ..micro.ovm import ovm_accel_scalar
from ..recon.edie import EdieGrid, edie_cells
from ..recon.fd import MIN_SPEED_FOR_ERROR_MPS, fd_error_pct

if TYPE_CHECKING:
    from highway_env.envs.common.abstract import AbstractEnv

__all__ = ["OVMVehicle", "MacroViewWrapper", "DEFAULT_POPULATION"]

DEFAULT_POPULATION = {
    "tau_s": (0.8, 1.6),
    "beta_per_s": (0.6, 1.0),
    "s0_m": (2.0, 5.0),
    "time_gap_s": (0.8, 1.6),
    "v_free_mps": (22.0, 32.0),
}


class OVMVehicle(IDMVehicle):
    """A highway-env vehicle driven by OVM with per-vehicle parameters (MOBIL lane changes)."""

    POPULATION = dict(DEFAULT_POPULATION)
    ACC_BOUNDS = (-6.0, 3.0)

    def __init__(
        self,
        road,
        position,
        heading=0,
        speed=0,
        target_lane_index=None,
        target_speed=None,
        route=None,
        enable_lane_change=True,
        timer=None,
    ):
        super().__init__(
            road, position, heading, speed, target_lane_index, target_speed, route, enable_lane_change, timer
        )
        self.randomize_behavior()

    def randomize_behavior(self):
        rng = getattr(self.road, "np_random", None) or np.random.default_rng()
        self.ovm = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in self.POPULATION.items()}
        self.target_speed = self.ovm["v_free_mps"]

    def acceleration(self, ego_vehicle, front_vehicle=None, rear_vehicle=None) -> float:
        if ego_vehicle is None:
            return 0.0
        p = getattr(ego_vehicle, "ovm", None) or self.ovm
        v = max(float(ego_vehicle.speed), 0.0)
        if front_vehicle is not None:
            gap = ego_vehicle.lane_distance_to(front_vehicle) - 0.5 * (ego_vehicle.LENGTH + front_vehicle.LENGTH)
            v_lead = float(front_vehicle.speed)
        else:
            gap, v_lead = np.inf, v
        a = float(
            ovm_accel_scalar(
                gap, v, v_lead, p["s0_m"], 1.0 / p["time_gap_s"], p["v_free_mps"], 1.0 / p["tau_s"], p["beta_per_s"]
            )
        )
        return float(np.clip(a, *self.ACC_BOUNDS))


class MacroViewWrapper(Wrapper, RecordConstructorArgs):
    """Adds the reconstruction core's view of any highway-env env to ``info["macro"]``.

    Args:
        env: a highway-env env (``gymnasium.make("highway-v0", ...)``).
        cell_dx_m, cell_dt_s: Edie cells; the grid covers [x0_m, x1_m) along the lanes.
        x0_m, x1_m: the observed stretch (default 0 to 1000 m of highway-v0's road).
        max_steps: capacity of the recording (episode length bound).
        fd_path: a one-input V(rho) FD file (E_FD and omega = v / V(rho)).
        mapping_path: an OmegaMapping (data-driven omega, needs fd_path for V(rho)).
    """

    def __init__(
        self,
        env,
        *,
        cell_dx_m: float = 50.0,
        cell_dt_s: float = 5.0,
        x0_m: float = 0.0,
        x1_m: float = 1000.0,
        max_steps: int = 2000,
        fd_path=None,
        mapping_path=None,
        trust_pickle: bool = False,
        ovm_population: dict | None = None,
    ):
        RecordConstructorArgs.__init__(
            self,
            cell_dx_m=cell_dx_m,
            cell_dt_s=cell_dt_s,
            x0_m=x0_m,
            x1_m=x1_m,
            max_steps=max_steps,
            fd_path=fd_path,
            mapping_path=mapping_path,
            ovm_population=ovm_population,
        )
        Wrapper.__init__(self, env)
        if ovm_population is not None:
            OVMVehicle.POPULATION = {**DEFAULT_POPULATION, **ovm_population}
        self.dx, self.dt_cell = float(cell_dx_m), float(cell_dt_s)
        self.x0, self.x1 = float(x0_m), float(x1_m)
        self.max_steps = int(max_steps)
        from ..recon import fd as fdm

        self.fd = fdm.load(fd_path, trust_pickle=trust_pickle) if fd_path else None
        self.mapping = None
        if mapping_path:
            from ..recon.mapping import OmegaMapping

            self.mapping = OmegaMapping.load(mapping_path, trust_pickle=trust_pickle)
        self.n_x = int(np.ceil((self.x1 - self.x0) / self.dx - 1e-9))

    # ------------------------------------------------------------------------------- recording
    def _policy_dt(self) -> float:
        return 1.0 / float(cast("AbstractEnv", self.env.unwrapped).config["policy_frequency"])

    def _snapshot(self):
        road = self.env.unwrapped.road
        rows = []
        for v in road.vehicles:
            if v not in self._ids:
                self._ids[v] = len(self._ids)
            lane = v.lane_index[2] if v.lane_index is not None else -1
            x = v.lane.local_coordinates(v.position)[0] if v.lane is not None else float(v.position[0])
            rows.append(
                (
                    self._ids[v],
                    lane,
                    x,
                    float(v.speed),
                    float(getattr(v, "LENGTH", 5.0)),
                    "AV" if v is self.env.unwrapped.vehicle else "HV",
                )
            )
        return rows

    def _record(self, rows):
        t = self._t
        for vid, lane, x, s, length, kind in rows:
            self._table.append((vid, t, x, s, lane, length, kind))

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._ids, self._table, self._t, self._omega_cache = {}, [], 0.0, {}
        lanes = len(self.env.unwrapped.road.network.all_side_lanes(self.env.unwrapped.vehicle.lane_index))
        self.n_lanes = lanes
        rows_max = int(np.ceil(self.max_steps * self._policy_dt() / self.dt_cell)) + 1
        self.grid = EdieGrid.regular(
            dx_m=self.dx,
            dt_s=self.dt_cell,
            t0_s=0.0,
            t1_s=rows_max * self.dt_cell,
            x0_m=self.x0,
            x1_m=self.x0 + self.n_x * self.dx,
        )
        n_t = self.grid.shape[0]
        self.tot_t = np.zeros((lanes, n_t, self.n_x))
        self.tot_x = np.zeros((lanes, n_t, self.n_x))
        self._last = {vid: (lane, x) for vid, lane, x, *_ in self._snapshot()}
        self._record([(vid, lane, x, s, length, kind) for vid, lane, x, s, length, kind in self._snapshot()])
        self._err = np.zeros(2)
        info["macro"] = self._macro()
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        t_prev, self._t = self._t, self._t + self._policy_dt()
        rows = self._snapshot()
        seg = [
            (vid, lane, self._last[vid][1], x)
            for vid, lane, x, *_ in rows
            if vid in self._last and self._last[vid][0] == lane and 0 <= lane < self.n_lanes
        ]
        for lane in range(self.n_lanes):
            sel = [(vid, xa, xb) for vid, ln, xa, xb in seg if ln == lane]
            if not sel:
                continue
            ids = np.repeat(np.arange(len(sel)), 2)
            ts = np.tile([t_prev, self._t], len(sel))
            xs = np.array([[xa, xb] for _, xa, xb in sel]).ravel()
            c = edie_cells(ids, ts, xs, self.grid)
            self.tot_t[lane] += c.total_time_s
            self.tot_x[lane] += c.total_distance_m
        self._last = {vid: (lane, x) for vid, lane, x, *_ in rows}
        self._record(rows)
        info["macro"] = self._macro()
        return obs, reward, terminated, truncated, info

    # ---------------------------------------------------------------------------------- fields
    def completed_rows(self) -> int:
        return int(np.floor(self._t / self.dt_cell + 1e-9))

    def cells(self):
        """(density, flow, speed, valid) arrays (lanes, rows, n_x) of the completed rows."""
        k = self.completed_rows()
        area = self.grid.area[:k][None]
        T, X = self.tot_t[:, :k], self.tot_x[:, :k]
        ok = T > 0
        with np.errstate(invalid="ignore", divide="ignore"):
            v = np.where(ok, X / np.where(ok, T, 1.0), 0.0)
        return T / area, X / area, v, ok

    def _macro(self) -> dict:
        rho, q, v, ok = self.cells()
        k = rho.shape[1]
        last = (lambda a: a[:, -1].copy()) if k else (lambda a: np.zeros((self.n_lanes, self.n_x)))
        omega = np.zeros_like(rho)
        err, n = 0.0, 0
        if self.fd is not None and k:
            base = self.fd(rho)
            good = ok & (base >= 0.5)
            omega = np.where(good, v / np.where(good, base, 1.0), 0.0)
            if self.mapping is not None:
                omega[:, k - 1] = self._mapping_row(k - 1, ok[:, k - 1])
            m = ok & (v >= MIN_SPEED_FOR_ERROR_MPS)
            if m.any():
                err, n = fd_error_pct(self.fd, rho[m], v[m])
        pts = np.column_stack([rho[ok], q[ok], v[ok], omega[ok]]) if k else np.zeros((0, 4))
        cap = self.n_lanes * self.grid.shape[0] * self.n_x
        scatter = np.zeros((cap, 4))
        scatter[: len(pts)] = pts
        return {
            "density_vpm": last(rho),
            "flow_vps": last(q),
            "speed_mps": last(v),
            "cell_valid": last(ok),
            "omega": last(omega),
            "rows_completed": k,
            "fd_scatter": scatter,
            "fd_scatter_count": len(pts),
            "recon_error_1d": err,
            "recon_cells": n,
        }

    def _mapping_row(self, row: int, ok) -> np.ndarray:
        """Data-driven omega (DESIGN 2.7) of one completed row: the mapping on the per-vehicle
        features of the recorded samples in it (the same feature code as the offline pipeline,
        ``gsom_env.recon.mapping.build_cell_dataset``, which the mapping is trained with)."""
        from ..recon.mapping import build_cell_dataset

        if row not in self._omega_cache:
            t0, t1 = row * self.dt_cell, (row + 1) * self.dt_cell
            df = self.trajectory_table()
            df = df[(df["time_s"] >= t0 - 2.0) & (df["time_s"] <= t1 + 1e-9) & (df["lane_id"] >= 0)]
            out = np.zeros((self.n_lanes, self.n_x))
            if len(df) > 2:
                data = build_cell_dataset(
                    df,
                    dx_m=self.dx,
                    dt_s=self.dt_cell,
                    per_lane=True,
                    t0_s=t0,
                    t1_s=t1,
                    x0_m=self.x0,
                    x1_m=self.x0 + self.n_x * self.dx,
                )
                if self.mapping is None:
                    raise RuntimeError("data-driven omega without a mapping (mapping_path)")
                om = self.mapping.predict(data.features, data.cell, len(data))
                i = np.round((data.x0_m - self.x0) / self.dx).astype(int)
                valid = (data.lane >= 0) & (data.lane < self.n_lanes) & (i >= 0) & (i < self.n_x)
                out[data.lane[valid], i[valid]] = om[valid]
            self._omega_cache[row] = out
        return np.where(ok, self._omega_cache[row], 0.0)

    def trajectory_table(self) -> pd.DataFrame:
        """The recording as a trajectory table (DESIGN 4; positions are lane coordinates)."""
        df = pd.DataFrame(
            self._table,
            columns=["vehicle_id", "time_s", "position_m", "speed_mps", "lane_id", "length_m", "vehicle_type"],
        )
        return df.sort_values(["vehicle_id", "time_s"], kind="stable").reset_index(drop=True)
