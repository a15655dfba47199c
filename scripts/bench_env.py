"""Environment throughput (env-steps/s, one core): native SB3 VecEnv vs Gymnasium APIs, same run.

    python scripts/bench_env.py --json

All on the default task (sugiyama22 config, ``local+macro`` observation, default reward):

- ``env_steps_per_s_vector``: the native SB3 VecEnv (``gsom_env.envs.sb3``) with 1024 envs, one
  numba thread; ``env_steps_per_s_vector_2_threads`` the same on two threads (the kernel runs the
  envs in parallel, ``numba.prange``) and ``thread_speedup`` their ratio, measured side by side;
- ``bare_sim_ring_steps_per_s``: the bare simulator's ring step (``gsom_env.micro.ring``,
  ``scripts/bench_sim.py``'s kernel) on the same number of 22-vehicle rings, timed interleaved
  with the vector env (ring-steps/s = its vehicle-steps/s / 22), and ``vector_over_bare_sim`` the
  ratio: what the env adds over the physics (reward, streaming reconstruction, observation);
- ``env_steps_per_s_gym_vector``: the native ``gymnasium.vector.VectorEnv`` with 1024 envs;
- ``env_steps_per_s_single``: one env through ``gymnasium.make`` (Gymnasium API);
- ``env_steps_per_s_sync``: ``gymnasium.vector.SyncVectorEnv`` over 16 single envs;
- ``highway_wrapper``: highway-env (``highway-v0``, 30 OVM vehicles) steps/s without and with the
  MacroViewWrapper, and the wrapper's overhead in %.

Actions come from a simple safe car-following rule on the local observation (target speed
min(leader speed, (gap - 2 m) / 1 s), acceleration (target - v) / 1 s), computed outside the
timed ``step`` calls, so episodes end and reset at the rate a reasonable policy sees (random
actions make AVs crash and the env reset every few steps). Only ``step`` is timed; medians of
--repeats blocks of --steps steps.
"""

import argparse
import json
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "2")  # the core runs on 1 (default) or, when asked, 2 of them
# OpenMP's wait: the package's (gsom_env/openmp.py, 0 spins) unless the caller's environment sets one
os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import numba  # noqa: E402
import numpy as np  # noqa: E402

import gsom_env  # noqa: E402,F401
from gsom_env.envs.config import make_env_config  # noqa: E402
from gsom_env.envs.sb3 import RingMixedSB3VecEnv  # noqa: E402
from gsom_env.envs.vector import RingMixedVectorEnv  # noqa: E402


def follow_rule(obs, cfg):
    v = obs[..., 0] * cfg.speed_scale
    dv = obs[..., 1] * cfg.speed_scale
    gap = obs[..., 2] * cfg.gap_scale
    target = np.minimum(np.maximum(v + dv, 0.0), np.maximum(gap - 2.0, 0.0) / 1.0)
    a = np.clip(target - v, -cfg.max_decel_mps2, cfg.max_accel_mps2)
    return np.where(a > 0, a / cfg.max_accel_mps2, a / cfg.max_decel_mps2).astype(np.float32)[..., None]


def timed(step, obs, cfg, steps, repeats):
    times = []
    for _ in range(repeats):
        total = 0.0
        for _ in range(steps):
            act = follow_rule(obs, cfg)
            t0 = time.perf_counter()
            obs = step(act)
            total += time.perf_counter() - t0
        times.append(total)
    return float(np.median(times)), obs


def highway_wrapper_bench(repeats, steps=40):
    """highway-env steps/s with OVM traffic, with and without the MacroViewWrapper (same run)."""
    import highway_env  # noqa: F401

    from gsom_env.envs.highway import MacroViewWrapper

    cfg = {"other_vehicles_type": "gsom_env.envs.highway.OVMVehicle", "vehicles_count": 30, "duration": 1000}
    res = {}
    for label in ("plain", "wrapped"):
        rates = []
        for r in range(repeats):
            env = gym.make("highway-v0", config=cfg)
            if label == "wrapped":
                env = MacroViewWrapper(env, max_steps=steps + 5)
            env.reset(seed=r)
            t0 = time.perf_counter()
            for _ in range(steps):
                env.step(1)
            rates.append(steps / (time.perf_counter() - t0))
            env.close()
        res[f"{label}_steps_per_s"] = float(np.median(rates))
    res["overhead_pct"] = 100.0 * (res["plain_steps_per_s"] / res["wrapped_steps_per_s"] - 1.0)
    return res


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print one JSON object (always on; kept for the contract)")
    ap.add_argument("--num-envs", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    cfg = make_env_config()
    out = {"num_envs": a.num_envs, "obs": cfg.obs, "task": "sugiyama22 (default config)"}

    venv = RingMixedSB3VecEnv(a.num_envs, seed=0)
    obs = venv.reset()

    def sb3_step(act):
        o, r, d, i = venv.step(act)
        return o[:, :3]

    _, obs = timed(sb3_step, obs[:, :3], cfg, 5, 1)  # warm up / compile
    from bench_sim import bare_buffers, make_batch

    buf, s = bare_buffers(*make_batch(a.num_envs, cfg.num_vehicles))

    def bare_steps(n):
        t0 = time.perf_counter()
        for _ in range(n):
            buf.step(s.position_m, s.speed_mps, s.accel_mps2, 0.1)
        return time.perf_counter() - t0

    rates = {1: [], 2: [], "bare": []}
    for _ in range(a.repeats):  # the thread counts and the bare sim interleaved: the same machine load
        for threads in (1, 2):
            venv.core.threads = threads  # the core sets numba's thread count for its kernel calls
            t, obs = timed(sb3_step, obs, cfg, a.steps, 1)
            rates[threads].append(a.num_envs * a.steps / t)
        rates["bare"].append(a.num_envs * a.steps / bare_steps(a.steps))
    venv.core.threads = 1
    out["env_steps_per_s_vector"] = float(np.median(rates[1]))
    out["env_steps_per_s_vector_2_threads"] = float(np.median(rates[2]))
    out["thread_speedup"] = out["env_steps_per_s_vector_2_threads"] / out["env_steps_per_s_vector"]
    out["numba_threads_available"] = numba.config.NUMBA_NUM_THREADS
    out["omp_wait_policy"] = os.environ.get("OMP_WAIT_POLICY")
    out["gomp_spincount"] = os.environ.get("GOMP_SPINCOUNT")
    out["openmp_wait_missed"] = gsom_env.openmp.MISSED  # set after torch's libgomp read its own (then unused)
    out["bare_sim_ring_steps_per_s"] = float(np.median(rates["bare"]))
    out["vector_over_bare_sim"] = out["env_steps_per_s_vector"] / out["bare_sim_ring_steps_per_s"]

    genv = RingMixedVectorEnv(a.num_envs)
    obs, _ = genv.reset(seed=0)

    def gym_vec_step(act):
        return genv.step(act[:, 0, None] if act.ndim == 2 else act)[0][:, :3]

    _, obs = timed(gym_vec_step, obs[:, :3], cfg, 5, 1)
    t, _ = timed(gym_vec_step, obs, cfg, a.steps, a.repeats)
    out["env_steps_per_s_gym_vector"] = a.num_envs * a.steps / t

    env = gym.make("gsom_env/RingMixed-v0")
    o, _ = env.reset(seed=0)

    def single_step(act):
        o, r, term, trunc, _ = env.step(act.reshape(1))
        if term or trunc:
            o, _ = env.reset()
        return o[:3]

    single_steps = max(200, a.steps)
    _, _ = timed(single_step, o[:3], cfg, 5, 1)
    t, _ = timed(single_step, o[:3], cfg, single_steps, a.repeats)
    out["env_steps_per_s_single"] = single_steps / t

    n_sync = 16
    sync = gym.vector.SyncVectorEnv(
        [lambda: gym.make("gsom_env/RingMixed-v0") for _ in range(n_sync)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    o, _ = sync.reset(seed=0)

    def sync_step(act):
        return sync.step(act.reshape(n_sync, 1))[0][:, :3]

    _, _ = timed(sync_step, o[:, :3], cfg, 5, 1)
    t, _ = timed(sync_step, o[:, :3], cfg, single_steps, a.repeats)
    out["env_steps_per_s_sync"] = n_sync * single_steps / t
    out["sync_num_envs"] = n_sync
    out["vector_over_sync"] = out["env_steps_per_s_vector"] / out["env_steps_per_s_sync"]
    out["highway_wrapper"] = highway_wrapper_bench(a.repeats)
    out["reference_env_steps_per_s"] = {
        "libsumo_22_vehicle_ring": 20_000,
        "flow_traci": 250,
        "highway_env": "5-60",
        "source": "issue #6 (measured there, not here)",
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
