import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from gsom_env.envs.config import ConfigError
from gsom_env.envs.multiagent import RingMultiAgentEnv, SharedPolicyVecEnv, agent_rewards
from gsom_env.envs.reward import REWARD_TERMS

CFG = {"num_avs": 2, "control_steps": 60, "warmup_s": 10.0}


def test_pettingzoo_parallel_api():
    parallel_api_test(RingMultiAgentEnv(config=CFG), num_cycles=200)


def test_per_agent_reward_is_shared_plus_own_and_placement():
    env = RingMultiAgentEnv(config=CFG)
    obs, _ = env.reset(seed=0, options={"av_positions": [3, 14]})
    assert env.agents == ["av_0", "av_1"] and list(env.core.av_indices(0)) == [3, 14]
    assert env.core.av.controlled[0].sum() == 2
    obs, rew, term, trunc, info = env.step({"av_0": np.array([0.5], np.float32), "av_1": np.array([-0.2], np.float32)})
    c = env.core
    k = REWARD_TERMS.index("accel")
    shared = c.reward[0] - c.terms[0, k]
    accel = c.vehicle_state(0)["accel_mps2"]
    for i, j in enumerate((3, 14)):
        own = -c.spec.weights[k] * (accel[j] / c.config.max_decel_mps2) ** 2
        assert rew[f"av_{i}"] == pytest.approx(shared + own)
    assert rew["av_0"] != rew["av_1"]
    with pytest.raises(ValueError, match="distinct vehicle indices"):
        env.reset(options={"av_positions": [3, 3]})
    with pytest.raises(ConfigError, match="fixed number of AVs"):
        RingMultiAgentEnv(task="hetero")


def test_multiagent_rejects_arrays_missing_agents_and_bad_values():
    env = RingMultiAgentEnv(config=CFG)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="must be a dict"):
        env.step(np.zeros(2))
    with pytest.raises(ValueError, match="missing \\['av_1'\\]"):
        env.step({"av_0": np.zeros(1)})
    with pytest.raises(ValueError, match="unknown \\['av_9'\\]"):
        env.step({"av_0": np.zeros(1), "av_1": np.zeros(1), "av_9": np.zeros(1)})
    with pytest.raises(ValueError, match="one value"):
        env.step({"av_0": np.zeros(3), "av_1": np.zeros(1)})
    with pytest.raises(ValueError, match="finite"):
        env.step({"av_0": np.array([np.nan]), "av_1": np.zeros(1)})


def test_shared_policy_vec_env_flattens_agents_into_the_batch():
    venv = SharedPolicyVecEnv(3, config=CFG)
    obs = venv.reset()
    assert venv.num_envs == 6 and obs.shape == (6, venv.core.slot_dim)
    np.testing.assert_array_equal(obs[1], venv.core.obs[0, venv.core.slot_dim :])
    rng = np.random.default_rng(0)
    for t in range(60):
        obs, r, dones, infos = venv.step(rng.uniform(-0.5, 0.5, (6, 1)).astype(np.float32))
        if t < 59:  # before the same-step reset, rewards are those of the core's state
            np.testing.assert_allclose(r, agent_rewards(venv.core).reshape(-1), rtol=1e-6)
            assert not dones.any()
    assert dones.all()
    assert all(i["TimeLimit.truncated"] for i in infos)
    assert all(i["terminal_observation"].shape == (venv.core.slot_dim,) for i in infos)


def test_rllib_example_trains_and_its_policy_drives_the_ring():
    """RLlib (the [ray] extra, installed by the test set-up: never skipped) trains the example's shared policy
    for two iterations on the PettingZoo env, on gymnasium 1.4, and the trained policy drives a whole episode."""
    import gymnasium

    from agents.ray_backend import ray_session
    from examples.rllib_multiagent import build_config, drive

    assert gymnasium.__version__.startswith("1.4")
    env_cfg = {"control_steps": 100, "warmup_s": 10.0}
    with ray_session(num_cpus=2):
        algo = build_config(
            num_avs=2, env_config=env_cfg, train_batch_size=200, minibatch_size=100, num_epochs=2, hidden=(16, 16)
        ).build_algo()
        try:
            results = [algo.train() for _ in range(2)]
            assert [r["training_iteration"] for r in results] == [1, 2]
            assert results[-1]["num_env_steps_sampled_lifetime"] >= 400
            assert np.isfinite(results[-1]["env_runners"]["episode_return_mean"])
            assert set(results[-1]["env_runners"]["num_agent_steps_sampled_lifetime"]) == {"av_0", "av_1"}
            ep = drive(algo, seed=5)
        finally:
            algo.stop()
    assert ep["steps"] == 100 and set(ep["returns"]) == {"av_0", "av_1"}
    assert all(np.isfinite(v) for v in ep["returns"].values()) and ep["mean_speed_mps"] > 0
