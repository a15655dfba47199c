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
