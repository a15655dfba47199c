import numpy as np
import pytest

from gsom_env.experiments.hetero_platoon import (
    HeteroPlatoonConfig,
    heterogeneity_share,
    platoon_initial_state,
    simulate_hetero_platoon,
)
from gsom_env.micro.ovm import ring_equilibrium
from gsom_env.micro.ring import RingState, simulate
from gsom_env.micro.trajectory import trajectory_from_simulation
from gsom_env.recon.edie import reconstruct

SMALL = HeteroPlatoonConfig(
    platoons=((("HV", "AV2", "AV2", "AV2"), 8), (("AV1", "AV2"), 8), (("AV2",), 8)),
    ring_length_m=500.0,
    duration_s=40.0,
)


def test_every_platoon_starts_at_the_mean_density_in_its_own_equilibrium():
    state, p, speeds = platoon_initial_state(SMALL)
    n = p.shape[0]
    x = state.position_m[0]
    gaps = np.append(x[1:] - x[:-1] - p.length_m[1:], x[0] + SMALL.ring_length_m - x[-1] - p.length_m[0])
    platoon = SMALL.platoon_index()
    for j, v in enumerate(speeds):
        m = platoon == j
        # each vehicle at its own type's equilibrium gap for the platoon's speed ...
        np.testing.assert_allclose(gaps[m], p.s0_m[m] + p.time_gap_s[m] * v, rtol=1e-12)
        np.testing.assert_allclose(state.speed_mps[0, m], v)
        # ... and the platoon's mean spacing is the ring's
        assert np.mean(gaps[m] + p.length_m[m]) == pytest.approx(SMALL.ring_length_m / n, rel=1e-12)
    # HV s0 = 15 m makes platoon A the slowest at a common density, AV1 (T = 0.7 s) platoon B the fastest
    assert speeds[0] < speeds[2] < speeds[1]


def test_unstable_platoons_are_refused_and_the_default_ring_is_stable():
    with pytest.raises(ValueError, match="string-stable"):
        simulate_hetero_platoon(HeteroPlatoonConfig(platoons=((("HV",), 10), (("AV2",), 10)), ring_length_m=450.0))
    ring = simulate_hetero_platoon(SMALL)
    assert ring.ring_growth < 0 and max(ring.platoon_growth) < 0
    t = ring.table
    assert set(t["vehicle_type"]) == {"HV", "AV"} and t["vehicle_id"].nunique() == 24
    assert ring.v_star_mps == pytest.approx(ring_equilibrium(SMALL.ring_length_m, ring.params)[0])


def test_heterogeneity_share_is_one_for_a_ring_in_its_equilibrium():
    state, p, _ = platoon_initial_state(SMALL)
    v_star, gaps = ring_equilibrium(SMALL.ring_length_m, p)
    n = p.shape[0]
    x = np.zeros(n)
    x[1:] = np.cumsum(gaps[:-1] + p.length_m[1:])
    sim = simulate(
        RingState(x[None], np.full((1, n), v_star), np.zeros((1, n))),
        p.broadcast((1, n)),
        SMALL.ring_length_m,
        0.1,
        300,
    )
    table = trajectory_from_simulation(sim)
    cells = reconstruct(table, dx_m=50.0, dt_s=10.0, per_vehicle=True)
    ring = simulate_hetero_platoon(SMALL)
    share = heterogeneity_share(cells, ring.drivers, v_star)
    assert share["density_cv"] > 0.03  # the platoons' densities differ ...
    # ... as their equilibrium spacings say, up to cells that straddle two kinds of spacing
    assert share["explained_share"] > 0.94
    uniform = heterogeneity_share(cells, ring.drivers.assign(s0_m=10.0, T_s=1.0), v_star)
    assert abs(uniform["explained_share"]) < 1e-9  # one spacing for everyone explains nothing


def test_a_gap_perturbation_moves_the_start_and_still_closes_the_ring():
    from dataclasses import replace

    base_state, p, _ = platoon_initial_state(SMALL)
    pert = replace(SMALL, gap_perturbation=0.2, perturbation_phase_rad=1.0)
    state, _, _ = platoon_initial_state(pert)
    n = p.shape[0]

    def gaps(x):
        return np.append(x[1:] - x[:-1] - p.length_m[1:], x[0] + SMALL.ring_length_m - x[-1] - p.length_m[0])

    g0, g = gaps(base_state.position_m[0]), gaps(state.position_m[0])
    assert not np.allclose(g, g0) and g.sum() == pytest.approx(g0.sum(), rel=1e-12)  # the same room, shared otherwise
    # every vehicle at its own equilibrium speed for its gap
    np.testing.assert_allclose(state.speed_mps[0], np.clip((g - p.s0_m) / p.time_gap_s, 0, p.v_free_mps), rtol=1e-12)
    assert state.speed_mps.shape == (1, n)
    with pytest.raises(ValueError, match="gap_perturbation"):
        platoon_initial_state(replace(SMALL, gap_perturbation=1.5))
