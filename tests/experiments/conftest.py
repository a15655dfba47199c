"""Tiny inputs shared by the experiment smoke tests."""

import numpy as np
import pytest

from gsom_env.micro.ring import simulate
from gsom_env.micro.scenarios import get_scenario
from gsom_env.micro.trajectory import trajectory_from_simulation
from gsom_env.recon.mapping import build_cell_dataset


@pytest.fixture(scope="session")
def tiny_cells():
    """Cells (60 m x 10 s) of 24 Appendix C HV / AV1 vehicles on the 600 m ring, 200 s."""
    sc = get_scenario("hv_av1")
    sim = simulate(
        sc.initial_state(24),
        sc.params(24).broadcast((1, 24)),
        600.0,
        0.1,
        2000,
        record_every=2,
        noise_std_mps2=0.05,
        seed=0,
    )
    table = trajectory_from_simulation(sim)
    data = build_cell_dataset(table, dx_m=60.0, dt_s=10.0)
    assert len(data) > 100 and np.all(data.speed_mps > 0)
    return data


@pytest.fixture(scope="session")
def tiny_road_cells():
    """Cells (50 m x 5 s) of a 100 m road section that 90 vehicles cross one after another (2.2 s
    apart, speeds varying in time and by driver), so a split by time can keep test vehicles out
    of training."""
    import pandas as pd

    rng = np.random.default_rng(0)
    rows = []
    for k in range(90):
        t = np.arange(2.2 * k, 2.2 * k + 20.0, 0.1)
        v = 8.0 + 2.0 * np.sin(2 * np.pi * t / 60.0) + rng.normal(0, 0.8) + rng.normal(0, 0.05, t.size)
        x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * 0.1)]) - 10.0
        inside = (x >= -5.0) & (x <= 105.0)
        rows.append(
            pd.DataFrame({"vehicle_id": k, "time_s": t[inside], "position_m": x[inside], "speed_mps": v[inside]})
        )
    table = pd.concat(rows, ignore_index=True)
    data = build_cell_dataset(table, dx_m=50.0, dt_s=5.0, x0_m=0.0, x1_m=100.0, t0_s=0.0, t1_s=200.0)
    assert len(data) > 70
    return data
