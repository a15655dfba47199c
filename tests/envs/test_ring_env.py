import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import gsom_env  # noqa: F401  (registers the env id)
from gsom_env.envs import ENV_ID, TASKS, ConfigError
from gsom_env.envs.config import REWARD_TERMS
from gsom_env.envs.ring_env import RingMixedEnv
from gsom_env.envs.sb3 import RingMixedSB3VecEnv
from gsom_env.micro.trajectory import validate_trajectory
from gsom_env.recon.attribute import DriverTable, cell_omega
from gsom_env.recon.edie import reconstruct

from .reference import observe_reference, reward_terms_reference

SHORT = {"control_steps": 60, "warmup_s": 10.0}


@pytest.mark.parametrize("task", [None] + list(TASKS))
@pytest.mark.parametrize("obs", ["local", "local+macro", "global"])
def test_gymnasium_and_sb3_checkers_pass_without_warnings(task, obs):
    env = RingMixedEnv(config={**SHORT, "obs": obs}, task=task)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env, skip_render_check=True)
        sb3_check_env(RingMixedEnv(config={**SHORT, "obs": obs}, task=task), warn=True)


def test_registered_id_makes_single_and_vector_envs():
    env = gym.make(ENV_ID, config=SHORT)
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    venv = gym.make_vec(ENV_ID, num_envs=4, vectorization_mode="vector_entry_point", config=SHORT)
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    o, _ = venv.reset(seed=1)
    assert o.shape == (4,) + env.observation_space.shape
    for _ in range(3):
        o, r, term, trunc, infos = venv.step(venv.action_space.sample())
        assert venv.observation_space.contains(o)
        assert set(infos["rewards"]) == set(REWARD_TERMS)


def _rollout(seed, steps=150, **cfg):
    env = RingMixedEnv(config={**SHORT, "control_steps": 400, **cfg})
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs]
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(env.action_space.sample() * 0.2)
        out.append(obs)
        if term or trunc:
            obs, _ = env.reset()
    return np.array(out)


def test_same_seed_same_rollout_and_different_seeds_differ():
    a, b, c = _rollout(3), _rollout(3), _rollout(4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    noisy = {"human_accel_noise_mps2": 0.2}
    np.testing.assert_array_equal(_rollout(5, **noisy), _rollout(5, **noisy))


@pytest.mark.parametrize("length", [220.0, 235.0, 250.0, 270.0])
def test_uncontrolled_sugiyama22_shows_stop_and_go_waves(length):
    env = RingMixedEnv(task="sugiyama22", config={"av_policy": "human", "control_steps": 600})
    env.reset(seed=0, options={"ring_length_m": length})
    stds = []
    for _ in range(600):
        _, _, term, trunc, info = env.step(np.zeros(1, np.float32))
        assert not term
        stds.append(info["speed_std_mps"])
    assert info["ring_length_m"] == length
    assert np.mean(stds) > 1.0 and np.min(stds[100:]) > 1.0


def test_streaming_edie_equals_offline_edie_and_oracle_omega():
    env = RingMixedEnv(config={"control_steps": 500, "cell_dx_m": 17.0, "cell_dt_s": 3.0, "warmup_s": 30.0})
    env.reset(seed=2, options={"ring_length_m": 243.0})  # 243 / 17 is not whole: the last cell is shorter
    core = env.core
    states = [core.vehicle_state(0)]
    for _ in range(300):
        env.step(np.array([0.1], np.float32))
        states.append(core.vehicle_state(0))
    rows = [s["position_m"] for s in states]
    n = core.N
    t = np.arange(len(rows)) * core.dt
    import pandas as pd

    df = pd.DataFrame(
        {
            "vehicle_id": np.repeat(np.arange(n)[None, :], len(rows), 0).T.ravel(),
            "time_s": np.tile(t, n),
            "position_m": np.array(rows).T.ravel(),
            "speed_mps": np.array([s["speed_mps"] for s in states]).T.ravel(),
        }
    )
    df, _ = validate_trajectory(df, ring_length_m=243.0)
    cells = reconstruct(df, dx_m=17.0, dt_s=3.0, t0_s=0.0, t1_s=float(t[-1]), per_vehicle=True, max_gap_s=None)
    rec = core.recon
    k = rec.hist_rows[0]
    assert k == 10
    hist = rec.hist[0, :k, : rec.n_cells[0]]
    np.testing.assert_allclose(hist[..., 0], cells.density_vpm[:k], rtol=0, atol=1e-12)
    np.testing.assert_allclose(hist[..., 1], cells.flow_vps[:k], rtol=0, atol=1e-12)
    p = core.driver_params(0)
    drivers = DriverTable(p.v_free_mps, np.full(core.N, 1.0), p.s0_m, p.time_gap_s, p.length_m)
    om = cell_omega(cells, drivers).omega[:k]
    ok = rec.hist_ok[0, :k, : rec.n_cells[0]]
    np.testing.assert_allclose(hist[..., 3][ok], om[ok], rtol=0, atol=1e-9)


@pytest.mark.parametrize("norm", ["speed_scale", "equilibrium"])
def test_reward_terms_and_observation_match_the_references_and_info_is_complete(norm):
    weights = {t: 0.3 + 0.1 * i for i, t in enumerate(REWARD_TERMS)}
    venv = RingMixedSB3VecEnv(
        6, config={**SHORT, "control_steps": 200, "reward_weights": weights, "reward_speed_norm": norm}
    )
    venv.reset()
    rng = np.random.default_rng(0)
    for _ in range(80):
        venv.step(rng.uniform(-1.0, 1.0, (6, 1)).astype(np.float32))
        np.testing.assert_allclose(venv.core.terms, reward_terms_reference(venv.core), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(venv.core.obs, observe_reference(venv.core), rtol=1e-6, atol=1e-7)
    assert np.abs(venv.core.terms).min(axis=0)[[0, 5]].min() > 0  # the terms are live, not zeros
    info = venv.core.info(0)
    for key in (
        "omega",
        "density_vpm",
        "flow_vps",
        "speed_mps",
        "fd_scatter",
        "recon_error",
        "recon_error_1d",
        "recon_error_oracle",
        "driver_heterogeneity_mps",
        "omega_pred",
        "rewards",
        "collision",
        "min_gap_m",
        "mean_speed_mps",
        "speed_std_mps",
    ):
        assert key in info
    k = info["fd_scatter_count"]
    assert k > 0 and (info["fd_scatter"][:k, 0] > 0).all() and (info["fd_scatter"][k:] == 0).all()
    # identical drivers: the predictive error is V(rho)'s (no heterogeneity, no gain); the oracle
    # attribute carries the cell's own speeds, so its consistency error is far smaller
    assert np.isfinite(info["recon_error"]) and info["recon_error"] == pytest.approx(info["recon_error_1d"], rel=0.01)
    assert info["recon_error_oracle"] < 0.5 * info["recon_error_1d"] and info["driver_heterogeneity_mps"] == 0.0


def test_collision_terminates_with_info():
    env = RingMixedEnv(config={"control_steps": 3000, "av_failsafe": None, "max_speed_mps": 30.0})
    env.reset(seed=0)
    for _ in range(3000):  # full throttle into the queue ahead
        _, r, term, trunc, info = env.step(np.ones(1, np.float32))
        if term:
            break
    assert term and info["collision"] is True and not trunc
    assert info["rewards"]["collision"] == -10.0 and info["min_gap_m"] < 0
    safe = RingMixedEnv(config={"control_steps": 3000})  # the default safety layer prevents it
    safe.reset(seed=0)
    for _ in range(3000):
        _, _, term, trunc, info = safe.step(np.ones(1, np.float32))
        assert not term
    assert info["min_gap_m"] > 0


@pytest.mark.parametrize("mode", ["speed", "speed_offset"])
def test_speed_action_modes_track_their_target_speed(mode):
    """speed: v* = (a + 1) / 2 v_max; speed_offset: v* = mean(own speed over obs_mean_speed_s) +
    a speed_offset_mps; both tracked as (v* - v) / speed_tracking_s within the action bounds."""
    from gsom_env.envs.config import make_config
    from gsom_env.envs.core import RingCore

    cfg = make_config(
        {**SHORT, "action_mode": mode, "obs_mean_speed_s": 2.0, "av_failsafe": None, "speed_tracking_s": 0.5}
    )
    core = RingCore(3, cfg)
    core.seed(0)
    core.reset()
    rows, av = np.arange(3), core.av.av_idx[:, 0]
    speed = core.ring.speed_mps
    v_max = core.spec.v_scale
    rng = np.random.default_rng(1)
    history = [speed[rows, av].copy()]  # the window grows from the first speed to 20 steps
    for _ in range(50):
        a = rng.uniform(-1, 1, (3, 1))
        v = speed[rows, av].copy()
        if mode == "speed":
            target = 0.5 * (a[:, 0] + 1) * v_max
        else:
            target = np.clip(np.mean(history[-20:], axis=0) + a[:, 0] * cfg["speed_offset_mps"], 0, v_max)
        want = np.clip((target - v) / 0.5, -cfg["max_decel_mps2"], cfg["max_accel_mps2"])
        core.step(a)
        np.testing.assert_allclose(core.ring.accel_mps2[rows, av], want, rtol=1e-12, atol=1e-12)
        history.append(speed[rows, av].copy())
    np.testing.assert_allclose(core.av.mem_mean[:, 0], np.mean(history[-20:], axis=0), rtol=1e-12)
    with pytest.raises(ConfigError, match="set obs_mean_speed_s > 0"):
        make_config({"action_mode": "speed_offset", "obs_mean_speed_s": 0.0})


def test_pi_residual_is_pi_with_saturation_plus_the_offset():
    """pi_residual: the env runs PI with saturation (Stern et al. 2018) on the exact state at every
    step (U over the speeds seen so far, up to obs_mean_speed_s; the command starting at the AV's
    speed) and tracks v_cmd + a x speed_offset_mps in one step: the same numbers as the readable
    recurrence here, and action 0 drives exactly like the ``pi_saturation`` controller."""
    from agents.controllers import PISaturation
    from gsom_env.envs.config import make_config
    from gsom_env.envs.core import RingCore

    cfg = make_config(
        {**SHORT, "action_mode": "pi_residual", "obs_mean_speed_s": 2.0, "av_failsafe": None, "speed_offset_mps": 1.5}
    )
    core = RingCore(3, cfg)
    core.seed(0)
    core.reset()
    rows, av = np.arange(3), core.av.av_idx[:, 0]
    r = core.ring
    pi = PISaturation(cfg)
    pi.w = int(round(2.0 / cfg["dt_s"]))  # the env's window, obs_mean_speed_s / dt_s steps
    rng = np.random.default_rng(2)
    for k in range(60):
        a = rng.uniform(-1, 1, (3, 1)) if k % 2 else np.zeros((3, 1))
        v, gap = r.speed_mps[rows, av].copy(), r.gap_m[rows, av].copy()
        v_lead = r.speed_mps[rows, (av + 1) % core.N].copy()
        pi.offset_mps = a * cfg["speed_offset_mps"]
        want = np.clip(
            pi.accel(v[:, None], v_lead[:, None], gap[:, None])[:, 0], -cfg["max_decel_mps2"], cfg["max_accel_mps2"]
        )
        core.step(a)
        np.testing.assert_allclose(r.accel_mps2[rows, av], want, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(core.av.pi_cmd[:, 0], pi.v_cmd[:, 0], rtol=1e-12)


def test_sb3_vec_env_same_step_reset_and_truncation_flags():
    venv = RingMixedSB3VecEnv(3, config={**SHORT, "control_steps": 20})
    obs = venv.reset()
    for _ in range(20):
        obs, r, dones, infos = venv.step(np.zeros((3, 1), np.float32))
    assert dones.all()
    for info in infos:
        assert info["TimeLimit.truncated"] is True
        assert info["terminal_observation"].shape == obs.shape[1:]
    assert venv.core.episode.control_step.max() == 0  # already reset in the same step
    assert len({id(i) for i in infos}) == 3  # every env its own info dict


def test_sb3_vec_env_infos_are_fresh_empty_dicts_every_step():
    venv = RingMixedSB3VecEnv(3, config=SHORT)
    venv.reset()
    _, _, dones, infos = venv.step(np.zeros((3, 1), np.float32))
    assert not dones.any() and infos == [{}, {}, {}]
    assert len({id(i) for i in infos}) == 3
    infos[0]["mine"] = 1  # a caller's own entry stays in its dict: not in the next step's, not in others
    _, _, _, later = venv.step(np.zeros((3, 1), np.float32))
    assert later == [{}, {}, {}] and infos[1:] == [{}, {}]


@pytest.mark.parametrize(
    "cfg, kwargs, match",
    [
        ({"ring_length_m": 100.0}, {}, "too short for 22 vehicles"),
        ({"num_avs": 30}, {}, "more than num_vehicles"),
        ({"speed_limit": 3}, {}, "unknown config key 'speed_limit'; valid keys"),
        ({}, {"task": "nope"}, "unknown task 'nope'; valid tasks"),
        ({"obs": "pixels"}, {}, "valid values"),
        ({"cell_dt_s": 0.25}, {}, "whole number of time steps"),
        ({"reward_weights": {"sped": 1.0}}, {}, "unknown config\\['reward_weights'\\] key 'sped'"),
        ({"ring_length_m": 150.0}, {}, "minimum feasible ring length 176.0 m"),
        ({"ring_length_m": float("nan")}, {}, "ring_length_m.*finite"),
        ({"max_speed_mps": float("inf")}, {}, "max_speed_mps.*finite"),
        ({"failsafe_min_gap_m": float("nan")}, {}, "failsafe_min_gap_m.*finite"),
        ({"speed_offset_mps": float("inf")}, {}, "speed_offset_mps.*finite"),
        ({"dt_s": -0.1}, {}, "dt_s"),
        ({"human": {"tau_s": 0.0}}, {}, "tau_s"),
        ({"num_vehicles": 2.5}, {}, "num_vehicles.*integer"),
    ],
)
def test_bad_configs_give_clear_errors(cfg, kwargs, match):
    with pytest.raises(ConfigError, match=match):
        RingMixedEnv(config=cfg, **kwargs)


def test_bad_actions_give_clear_errors_or_are_counted():
    env = RingMixedEnv(config=SHORT)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="must be finite"):
        env.step(np.array([np.nan], np.float32))
    with pytest.raises(ValueError, match="expected \\(1,\\)"):
        env.step(np.zeros(2, np.float32))
    env = RingMixedEnv(config={**SHORT, "nan_action": "zero"})
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([np.inf], np.float32))
    assert info["nan_actions"] == 1
    assert np.isfinite(env.core.vehicle_state(0)["position_m"]).all()
    with pytest.raises(ValueError, match="ring_length_m"):
        env.reset(options={"ring_length_m": 50.0})
    with pytest.raises(ValueError, match="ring_length_m.*finite"):
        env.reset(options={"ring_length_m": float("nan")})


def test_hetero_task_draws_drivers_and_av_share():
    env = RingMixedEnv(task="hetero", config=SHORT)
    counts, vfs = set(), set()
    for seed in range(6):
        env.reset(seed=seed)
        counts.add(int(env.core.av.n_avs[0]))
        vfs.add(round(float(env.core.driver_params(0).v_free_mps.std()), 6))
    assert len(counts) > 1 and all(1 <= c <= 15 for c in counts)
    assert all(v > 0 for v in vfs)  # every driver its own free speed


def test_rgb_array_render_is_headless_and_shows_the_ring(tmp_path):
    env = RingMixedEnv(config=SHORT, render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(55):
        env.step(np.zeros(1, np.float32))
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8
    assert img.std() > 10  # not a blank canvas
    from gsom_env.cli import main

    out = tmp_path / "ring.gif"
    assert (
        main(
            [
                "simulate",
                "--scenario",
                "hv",
                "--vehicles",
                "20",
                "--duration-s",
                "20",
                "--out",
                str(tmp_path / "t.parquet"),
                "--render",
                str(out),
            ]
        )
        == 0
    )
    assert out.stat().st_size > 10_000


def test_data_driven_attributes_from_a_mapping_trained_on_streamed_features(tmp_path):
    import torch

    from gsom_env.envs.mapping_data import train_env_mapping

    torch.set_num_threads(1)
    from gsom_env.envs.mapping_data import collect_cells
    from gsom_env.recon import fd as fdm
    from gsom_env.recon.mapping import OmegaMapping as _OM

    res = train_env_mapping(
        tmp_path,
        task="hetero",
        config={"control_steps": 300},
        num_envs=2,
        episodes=1,
        fd_epochs=800,
        mapping_epochs=300,
        progress=False,
    )
    # on its training data the mapping beats the constant omega = 1 (the 1-variable FD); a tiny
    # budget like this one does not generalise (scripts/train_env_mapping.py is the real run)
    data = collect_cells({"control_steps": 300}, "hetero", num_envs=2, episodes=1)
    fd1, mapping = fdm.load(res["fd_rho"]), _OM.load(res["mapping"])
    omega = data.speed_mps / fd1(data.density_vpm)
    pred = mapping.predict(data.features, data.cell, len(data))
    assert np.mean((pred - omega) ** 2) < np.mean((1.0 - omega) ** 2)
    cfg = {
        **SHORT,
        "control_steps": 200,
        "attributes": "data-driven",
        "mapping_path": res["mapping"],
        "fd1_path": res["fd_rho"],
    }
    env = RingMixedEnv(task="hetero", config=cfg)
    gym_check_env(env, skip_render_check=True)
    env.reset(seed=0)
    for _ in range(120):
        _, _, _, _, info = env.step(np.zeros(env.action_space.shape, np.float32))
    om = info["omega"][info["cell_valid"]]
    assert om.size and np.all(np.abs(om - 1.0) < 1.0)  # a dimensionless ratio v / V(rho) around 1
    assert info["recon_cells"] > 0
    from gsom_env.recon.mapping import MappingConfig, OmegaMapping, fit_mapping  # noqa: F401

    bad = tmp_path / "offline.safetensors"
    m = OmegaMapping.load(res["mapping"])
    m.report = {}
    m.save(bad)
    with pytest.raises(ValueError, match="streamed features"):
        RingMixedEnv(task="hetero", config={**cfg, "mapping_path": str(bad)})


def test_default_reward_ranks_a_wave_damping_controller_above_uncontrolled_traffic():
    from agents.controllers import make_controller

    returns = {}
    for name in ("human", "pi_saturation", "followerstopper"):
        venv = RingMixedSB3VecEnv(2, config={"control_steps": 1500}, seed=5)
        venv._options = [{"ring_length_m": 255.0}] * 2
        obs = venv.reset()
        ctl = make_controller(name, venv.config, env=venv)
        total = np.zeros(2)
        for _ in range(1500):
            obs, r, d, _ = venv.step(ctl(obs))
            total += r
        returns[name] = total.mean()
    assert returns["pi_saturation"] > returns["human"]
    assert returns["followerstopper"] > returns["human"]


def test_action_repeat_sums_the_reward_of_its_steps_and_stops_at_the_end():
    from gsom_env.envs.core import RingCore

    cfg = {**SHORT, "control_steps": 23}
    one, rep = RingCore(2, cfg), RingCore(2, {**cfg, "action_repeat": 5})
    for c in (one, rep):
        c.seed(3)
        c.reset()
    a = np.array([[0.3], [-0.2]])
    total = np.zeros(2)
    for i in range(23):
        one.step(a)
        total += one.reward
        if i % 5 == 4 or i == 22:
            rep.step(a)
            np.testing.assert_allclose(rep.reward, total, rtol=1e-12)
            np.testing.assert_array_equal(rep.ring.position_m, one.ring.position_m)
            total[:] = 0.0
    assert rep.truncated.all() and rep.episode.control_step[0] == 23
