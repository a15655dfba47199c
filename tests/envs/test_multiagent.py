import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from gsom_env.envs.config import ConfigError
from gsom_env.envs.multiagent import RingMultiAgentEnv, SharedPolicyVecEnv, agent_rewards

CFG = {"num_avs": 2, "control_steps": 60, "warmup_s": 10.0}


def test_pettingzoo_parallel_api():
    parallel_api_test(RingMultiAgentEnv(config=CFG), num_cycles=200)


def test_per_agent_reward_is_shared_plus_own_and_placement():
    env = RingMultiAgentEnv(config=CFG)
    obs, _ = env.reset(seed=0, options={"av_positions": [3, 14]})
    assert env.agents == ["av_0", "av_1"] and list(env.core.av_indices(0)) == [3, 14]
    assert env.core.av.controlled[0].sum() == 2
    obs, rew, term, trunc, info = env.step({"av_0": np.array([0.5], np.float32), "av_1": np.array([-0.5], np.float32)})
    c = env.core
    shared = c.reward[0] - c.terms[0, 3]
    accel = c.vehicle_state(0)["accel_mps2"]
    for i, j in enumerate((3, 14)):
        own = -c.spec.weights[3] * (accel[j] / c.cfg["max_decel_mps2"]) ** 2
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
    np.testing.assert_array_equal(obs[1], venv.core.obs[0, venv.core.slot_dim:])
    rng = np.random.default_rng(0)
    for t in range(60):
        obs, r, dones, infos = venv.step(rng.uniform(-0.5, 0.5, (6, 1)).astype(np.float32))
        if t < 59:  # before the same-step reset, rewards are those of the core's state
            np.testing.assert_allclose(r, agent_rewards(venv.core).reshape(-1), rtol=1e-6)
            assert not dones.any()
    assert dones.all()
    assert all(i["TimeLimit.truncated"] for i in infos)
    assert all(i["terminal_observation"].shape == (venv.core.slot_dim,) for i in infos)


def test_rllib_example_runs_where_rllib_is_installed():
    pytest.importorskip("ray.rllib", reason="ray[rllib] is not installed: the RLlib example is optional")
    from examples.rllib_multiagent import build_config

    algo = build_config(num_avs=2).build()
    result = algo.train()
    assert "env_runners" in result or "episode_reward_mean" in result
    algo.stop()
