"""Optional: train the multi-AV ring with RLlib's multi-agent PPO (one shared policy).

    pip install "ray[rllib]"
    python examples/rllib_multiagent.py

The PettingZoo ParallelEnv of gsom_env is wrapped by RLlib's ``ParallelPettingZooEnv``; all AVs
map to the policy ``shared``.
"""

from __future__ import annotations


def build_config(num_avs: int = 2):
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
    from ray.tune.registry import register_env

    from gsom_env.envs.multiagent import RingMultiAgentEnv

    register_env("gsom_ring_ma", lambda cfg: ParallelPettingZooEnv(RingMultiAgentEnv(config={
        "num_avs": num_avs, "control_steps": 300, "warmup_s": 20.0})))
    return (PPOConfig().environment("gsom_ring_ma")
            .multi_agent(policies={"shared"}, policy_mapping_fn=lambda agent_id, *a, **k: "shared")
            .env_runners(num_env_runners=0).training(train_batch_size=600))


if __name__ == "__main__":
    algo = build_config().build()
    for i in range(5):
        print(i, algo.train().get("env_runners", {}).get("episode_return_mean"))
