"""PPO training throughput (env-steps/s): native batched SB3 VecEnv vs DummyVecEnv and
SubprocVecEnv over the single Gymnasium env, same PPO settings, same run.

    python scripts/bench_train.py --json [--num-envs 16] [--timesteps 65536]

PPO (MlpPolicy 64x64, n_steps 256, batch 1024, 4 epochs, one torch thread) learns --timesteps
steps on the default task with each vectorisation; the figure is timesteps / wall time of
``learn`` (rollouts plus updates), the median of --repeats runs.
"""

import argparse
import json
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.logger import Logger  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor  # noqa: E402

import gsom_env  # noqa: E402,F401
from gsom_env.envs.sb3 import RingMixedSB3VecEnv  # noqa: E402


def make_single():
    import gsom_env  # noqa: F401,F811  (registers the id in subprocesses)

    return gym.make("gsom_env/RingMixed-v0")


def run(venv, timesteps, seed=0):
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=256,
        batch_size=1024,
        n_epochs=4,
        seed=seed,
        device="cpu",
        verbose=0,
        policy_kwargs={"net_arch": [64, 64]},
    )
    model.set_logger(Logger(None, []))  # SB3's default logger makes a folder in the system temp dir
    t0 = time.perf_counter()
    model.learn(total_timesteps=timesteps)
    return timesteps / (time.perf_counter() - t0)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print one JSON object (always on; kept for the contract)")
    ap.add_argument("--num-envs", type=int, default=16)
    ap.add_argument("--timesteps", type=int, default=65536)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    torch.set_num_threads(1)
    out = {"num_envs": a.num_envs, "timesteps": a.timesteps}
    makers = {
        "native": lambda: VecMonitor(RingMixedSB3VecEnv(a.num_envs, seed=0)),
        "dummy": lambda: VecMonitor(DummyVecEnv([make_single for _ in range(a.num_envs)])),
        "subproc": lambda: VecMonitor(SubprocVecEnv([make_single for _ in range(a.num_envs)], start_method="fork")),
    }
    for name, make in makers.items():
        rates = []
        for r in range(a.repeats):
            venv = make()
            rates.append(run(venv, a.timesteps, seed=r))
            venv.close()
        out[name] = {"env_steps_per_s": float(np.median(rates))}
    out["native_over_dummy"] = out["native"]["env_steps_per_s"] / out["dummy"]["env_steps_per_s"]
    out["native_over_subproc"] = out["native"]["env_steps_per_s"] / out["subproc"]["env_steps_per_s"]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
