"""The heterogeneous simulated ring ("like the paper's Ring data"): 40 drivers with their own OVM
parameters (and acceleration noise) on an 800 m ring, the shared dataset of the omega/FD and the
macro (GSOM vs ARZ) reproductions.

Drivers come from :class:`gsom_env.micro.population.DriverDistribution` (seeded). The ring starts
from uniform spacing with small random speed perturbations and runs ``duration_s`` at
dt = 0.1 s; the first ``warmup_s`` are recorded too (the macro comparison starts from them) but
the default analyses skip them. Trajectories are recorded at 10 Hz.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..micro.population import DriverDistribution
from ..micro.ring import RingState, simulate
from ..micro.trajectory import trajectory_from_simulation

__all__ = ["HeteroRing", "HeteroRingConfig", "simulate_hetero_ring"]


@dataclass(frozen=True)
class HeteroRingConfig:
    num_vehicles: int = 40
    ring_length_m: float = 800.0
    duration_s: float = 1800.0
    dt_s: float = 0.1
    record_dt_s: float = 0.1
    warmup_s: float = 300.0
    seed: int = 1  # a draw whose ring develops waves (seed 0's drivers are nearly stable)


@dataclass(frozen=True)
class HeteroRing:
    """The trajectory table and the true per-driver parameters (``drivers``, one row per id)."""

    table: pd.DataFrame
    drivers: pd.DataFrame
    config: HeteroRingConfig


def simulate_hetero_ring(
    cfg: HeteroRingConfig | None = None, distribution: DriverDistribution | None = None
) -> HeteroRing:
    cfg = cfg or HeteroRingConfig()
    rng = np.random.default_rng(cfg.seed)
    n, L = cfg.num_vehicles, cfg.ring_length_m
    drv = (distribution or DriverDistribution()).sample((1, n), rng)
    p = drv.params
    pos = np.arange(n) * (L / n)
    v0 = rng.uniform(0.8, 1.2, n) * 8.0
    state = RingState(pos[None, :], v0[None, :], np.zeros((1, n)))
    n_steps = round(cfg.duration_s / cfg.dt_s)
    every = round(cfg.record_dt_s / cfg.dt_s)
    sim = simulate(
        state,
        p,
        L,
        cfg.dt_s,
        n_steps,
        record_every=every,
        noise_std_mps2=drv.accel_noise_mps2,
        seed=cfg.seed + 1,
        accel_min_mps2=-9.0,
        accel_max_mps2=4.0,
    )
    if sim.collided[0]:
        raise RuntimeError(f"hetero ring (seed {cfg.seed}) collided at step {sim.first_collision_step[0]}")
    table = trajectory_from_simulation(sim)
    table["vehicle_type"] = "HV"
    drivers = pd.DataFrame(
        {
            "vehicle_id": np.arange(n),
            "tau_s": p.tau_s[0],
            "beta_per_s": p.beta_per_s[0],
            "s0_m": p.s0_m[0],
            "T_s": p.time_gap_s[0],
            "v_free_mps": p.v_free_mps[0],
            "length_m": p.length_m[0],
            "accel_noise_mps2": drv.accel_noise_mps2[0],
        }
    )
    return HeteroRing(table, drivers, cfg)
