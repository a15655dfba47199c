"""Train the multi-AV ring with RLlib's multi-agent PPO, then drive the ring with the trained policy.

    pip install -e ".[ray]"
    python examples/rllib_multiagent.py                   # one shared policy for both AVs
    python examples/rllib_multiagent.py --per-agent       # one policy per AV

The PettingZoo ParallelEnv of gsom_env (:class:`gsom_env.envs.multiagent.RingMultiAgentEnv`) is
wrapped by RLlib's ``ParallelPettingZooEnv`` (:func:`agents.rllib_train.build_ppo_config`); the
agents ``av_0``, ``av_1`` map to the policy ``shared`` or to their own policy. The same training
with outputs (safe policy export, checkpoint, evaluation) is ``gsom-env train --backend rllib``.
"""

from __future__ import annotations

import argparse

import numpy as np

SMALL_ENV = {"num_avs": 2, "control_steps": 300, "warmup_s": 20.0}


def build_config(num_avs: int = 2, *, per_agent: bool = False, env_config: dict | None = None, **training):
    """An RLlib :class:`PPOConfig` for ``num_avs`` AVs on the Appendix C ring (paper600 task)."""
    from agents.rllib_train import RLlibConfig, build_ppo_config

    settings = {"train_batch_size": 600, "minibatch_size": 200, "num_epochs": 5, "hidden": (64, 64), **training}
    cfg = RLlibConfig(
        task="paper600",
        policies="per_agent" if per_agent else "shared",
        env_config={**SMALL_ENV, **(env_config or {}), "num_avs": num_avs},
        **settings,
    )
    return build_ppo_config(cfg)


def drive(algo, env_config: dict | None = None, seed: int = 0) -> dict:
    """One episode of the multi-agent ring with the algorithm's deterministic actions (the mean)."""
    import torch

    from gsom_env.envs.multiagent import RingMultiAgentEnv

    cfg = algo.config
    env = RingMultiAgentEnv(
        config={k: v for k, v in (env_config or cfg.env_config).items() if k != "task"},
        task=(env_config or cfg.env_config).get("task", "paper600"),
    )
    obs, _ = env.reset(seed=seed)
    total = {a: 0.0 for a in env.agents}
    steps = 0
    while env.agents:
        actions = {}
        for agent, o in obs.items():
            module = algo.get_module(cfg.policy_mapping_fn(agent, None))
            out = module.forward_inference({"obs": torch.from_numpy(np.asarray(o, np.float32)[None])})
            actions[agent] = np.clip(out["action_dist_inputs"][0, :1].numpy(), -1.0, 1.0)
        obs, rewards, _, _, _ = env.step(actions)
        for a, r in rewards.items():
            total[a] += r
        steps += 1
    info = env.core.episode_summary(0)
    return {
        "steps": steps,
        "returns": total,
        "mean_speed_mps": info["mean_speed_mps"],
        "speed_std_mps": info["speed_std_mps"],
        "collision": info["collision"],
    }


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--iterations", type=int, default=5)
    p.add_argument("--per-agent", action="store_true")
    a = p.parse_args(argv)
    algo = build_config(per_agent=a.per_agent).build_algo()
    try:
        for i in range(a.iterations):
            res = algo.train()
            print(i, res["num_env_steps_sampled_lifetime"], res["env_runners"].get("episode_return_mean"))
        print(drive(algo))
    finally:
        algo.stop()


if __name__ == "__main__":
    main()
