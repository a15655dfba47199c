"""Gymnasium environments of gsom_env: ``gsom_env/RingMixed-v0`` (single, native vector, SB3)."""

from .config import TASKS, ConfigError, default_config, make_config

ENV_ID = "gsom_env/RingMixed-v0"


def register_envs() -> None:
    """Register the env ids with Gymnasium (idempotent; done on ``import gsom_env``)."""
    import gymnasium as gym

    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="gsom_env.envs.ring_env:RingMixedEnv",
            vector_entry_point="gsom_env.envs.vector:RingMixedVectorEnv",
        )


__all__ = ["ENV_ID", "TASKS", "ConfigError", "default_config", "make_config", "register_envs"]
