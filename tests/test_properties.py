"""Property-based checks (hypothesis) over env configs, actions and trajectory tables: every
input either works (finite observations, rewards and cells) or is refused with a ValueError
that names what is wrong; nothing hangs, crashes deep inside or returns NaN silently."""

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gsom_env.envs.config import ConfigError, make_config
from gsom_env.envs.core import RingCore
from gsom_env.micro.trajectory import TrajectoryError, validate_trajectory

SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
NUMERIC_KEYS = [
    "ring_length_m",
    "dt_s",
    "warmup_s",
    "control_steps",
    "max_speed_mps",
    "max_accel_mps2",
    "max_decel_mps2",
    "failsafe_min_gap_m",
    "speed_offset_mps",
    "cell_dx_m",
    "cell_dt_s",
    "initial_perturbation_m",
    "human_accel_noise_mps2",
    "num_vehicles",
    "macro_cells",
    "obs_mean_speed_s",
]
values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**6), 10**6),
    st.sampled_from([None, "x", True, [1.0, 2.0], [3.0]]),
)


@SETTINGS
@given(st.dictionaries(st.sampled_from(NUMERIC_KEYS), values, min_size=1, max_size=3))
def test_any_config_works_or_is_refused_naming_a_key(cfg):
    base = {"control_steps": 20, "warmup_s": 5.0}
    try:
        full = make_config({**base, **cfg})
    except ConfigError as err:
        assert any(k in str(err) for k in list(cfg) + ["ring", "cell", "AV", "action", "vehicle"]), str(err)
        return
    if full["control_steps"] * max(1, 1) > 2000 or full["warmup_s"] / full["dt_s"] > 5000:
        return  # valid but long: not what this test is about
    try:
        core = RingCore(2, full)
    except ValueError as err:  # e.g. more memory than there is: refused with the reason
        assert "memory" in str(err) or "config" in str(err)
        return
    core.seed(0)
    try:
        core.reset()
    except ValueError as err:
        assert "ring" in str(err) or "warm-up" in str(err), str(err)
        return
    for _ in range(min(full["control_steps"], 20)):
        core.step(np.zeros((2, core.slots)))
        assert np.isfinite(core.obs).all() and np.isfinite(core.reward).all()
        if (core.terminated | core.truncated).any():
            break


actions = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(lambda x: np.full((3, 1), x)),
    st.lists(st.floats(allow_nan=False, allow_infinity=False, width=32), min_size=1, max_size=8).map(np.array),
    st.integers(1, 5).flatmap(lambda n: st.just(np.zeros((n, 3)))),
)


@SETTINGS
@given(actions)
def test_any_action_batch_steps_or_is_refused(a):
    core = RingCore(3, {"control_steps": 30, "warmup_s": 5.0})
    core.seed(0)
    core.reset()
    try:
        core.step(a)
    except ValueError as err:
        assert "shape" in str(err) or "finite" in str(err), str(err)
        return
    assert np.isfinite(core.obs).all() and np.isfinite(core.ring.position_m).all()


def _table(n_veh=3, n_t=40, dt=0.5):
    rows = [(k, j * dt, k * 40.0 + 6.0 * j * dt, 6.0) for k in range(n_veh) for j in range(n_t)]
    return pd.DataFrame(rows, columns=["vehicle_id", "time_s", "position_m", "speed_mps"])


@SETTINGS
@given(
    st.integers(0, 119),
    st.sampled_from(["time_s", "position_m", "speed_mps"]),
    st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from(["x", "", None])),
)
def test_any_corrupted_trajectory_cell_is_reported_or_harmless(row, col, value):
    df = _table().astype(object)
    df.loc[row, col] = value
    try:
        out, _ = validate_trajectory(df)
    except TrajectoryError as err:
        assert col in str(err) or "row" in str(err), str(err)
        return
    num = out[["time_s", "position_m", "speed_mps"]].to_numpy(dtype=float)
    assert np.isfinite(num).all()


@pytest.mark.parametrize("shape", [(1, 3), (3, 2), (2, 1)])
def test_a_transposed_or_resized_batch_is_an_error_not_scrambled_commands(shape):
    core = RingCore(3, {"control_steps": 30, "warmup_s": 5.0})
    core.seed(0)
    core.reset()
    with pytest.raises(ValueError, match="expected \\(3, 1\\)"):
        core.step(np.zeros(shape))
