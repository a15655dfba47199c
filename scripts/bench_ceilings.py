"""Where a step of the native vector env goes, in bare ring steps, and what two threads can give.

    python scripts/bench_ceilings.py --json
    python scripts/bench_ceilings.py --json --wait-policies   # also: numba's OpenMP wait policy

One process, the default task (``sugiyama22``, ``local+macro``), 1024 envs, actions from
``bench_env.follow_rule``, the pieces timed interleaved in each of --repeats blocks of --steps
steps, medians (µs per step of all envs):

- ``bare_step_us``: the bare simulator's ring step on as many 22-vehicle rings
  (``bench_env``'s ``bare_sim_ring_steps_per_s`` is 1024 / this);
- ``step_us_1_thread`` / ``step_us_2_threads``: the SB3 VecEnv's ``step`` (what ``bench_env``
  times), ``kernel_us_*`` the part of it inside ``RingCore._run`` (the compiled kernel and its
  call from Python) and ``python_us_*`` the rest (action checks, copies, SB3's list of per-env
  info dicts);
- ``infos_us``: building the 1024 info dicts alone (the VecEnv API's, ``sb3.empty_infos``);
- ratios: ``step_over_bare_step`` (``bench_env``'s ``vector_over_bare_sim`` is its inverse),
  ``python_over_bare_step``, ``kernel_over_bare_step``; ``thread_speedup`` and
  ``kernel_thread_speedup``; ``amdahl_ceiling_2_threads`` = (K + P) / (K / 2 + P), the step's
  speedup on two threads if the kernel K split perfectly and the Python part P stayed serial.

``--wait-policies`` runs the same 1-vs-2-thread step in child processes (libgomp reads the policy
when it is loaded: ``gsom_env/openmp.py``) under ``OMP_WAIT_POLICY=PASSIVE`` with 0 spins (the
package's default: a worker sleeps as soon as a parallel region ends), under spin counts of about
0.1 ms (``GOMP_SPINCOUNT=10000``), 1 ms and 3 ms (libgomp's own default), and
under ``ACTIVE`` (spin), on the machine as it is and with one busy process beside it: a spinning
worker skips the wake-up of a sleeping thread, and competes for its core under load.
"""

import argparse
import json
import os
import subprocess
import sys
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "2")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

# libgomp spins GOMP_SPINCOUNT times (about 100 000 per ms, its docs) before a worker sleeps, whatever
# OMP_WAIT_POLICY says; without it PASSIVE means 0 spins and ACTIVE about five minutes
SPIN_POLICIES = {"passive": {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "0"},
                 "spin_0.1ms": {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "10000"},
                 "spin_1ms": {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "100000"},
                 "libgomp_default_3ms": {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "300000"},
                 "active": {"OMP_WAIT_POLICY": "ACTIVE"}}  # fmt: skip


BUSY = "import time\nend = time.time() + 900\nwhile time.time() < end: pass"  # ends by itself if orphaned


def measure(num_envs: int, steps: int, repeats: int) -> dict:
    from bench_env import follow_rule
    from bench_sim import bare_buffers, make_batch

    from gsom_env.envs.config import make_env_config
    from gsom_env.envs.sb3 import RingMixedSB3VecEnv, empty_infos

    cfg = make_env_config()
    venv = RingMixedSB3VecEnv(num_envs, seed=0)
    obs = venv.reset()
    core = venv.core
    buf, s = bare_buffers(*make_batch(num_envs, cfg.num_vehicles))

    in_kernel = [0.0]
    run = core._run

    def timed_run(*args, **kwargs):
        t0 = time.perf_counter()
        run(*args, **kwargs)
        in_kernel[0] += time.perf_counter() - t0

    core._run = timed_run  # the instance attribute shadows the method for this core only

    def env_steps(n):
        nonlocal obs
        in_kernel[0] = total = 0.0
        for _ in range(n):
            act = follow_rule(obs[:, :3], cfg)
            t0 = time.perf_counter()
            venv.step_async(act)
            obs = venv.step_wait()[0]
            total += time.perf_counter() - t0
        return total / n * 1e6, in_kernel[0] / n * 1e6

    for threads in (1, 2):  # compile / load the kernels, start the thread pool
        core.threads = threads
        env_steps(5)
    keys = ("bare_step_us", "infos_us") + tuple(f"{k}_us_{t}" for t in ("1_thread", "2_threads")
                                                for k in ("step", "kernel", "python"))  # fmt: skip
    r: dict[str, list[float]] = {k: [] for k in keys}
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            buf.step(s.position_m, s.speed_mps, s.accel_mps2, 0.1)
        r["bare_step_us"].append((time.perf_counter() - t0) / steps * 1e6)
        for threads, tag in ((1, "1_thread"), (2, "2_threads")):
            core.threads = threads
            total, kernel = env_steps(steps)
            r[f"step_us_{tag}"].append(total)
            r[f"kernel_us_{tag}"].append(kernel)
            r[f"python_us_{tag}"].append(total - kernel)
        t0 = time.perf_counter()
        for _ in range(steps):
            empty_infos(num_envs)
        r["infos_us"].append((time.perf_counter() - t0) / steps * 1e6)
    out = {k: float(np.median(v)) for k, v in r.items()}
    b, k, py = out["bare_step_us"], out["kernel_us_1_thread"], out["python_us_1_thread"]
    out["step_over_bare_step"] = out["step_us_1_thread"] / b
    out["python_over_bare_step"] = py / b
    out["kernel_over_bare_step"] = k / b
    out["thread_speedup"] = out["step_us_1_thread"] / out["step_us_2_threads"]
    out["kernel_thread_speedup"] = k / out["kernel_us_2_threads"]
    out["amdahl_ceiling_2_threads"] = (k + py) / (k / 2 + py)
    out["raw_us"] = {key: [round(x, 1) for x in v] for key, v in r.items()}
    return out


def wait_policies(a) -> dict:
    """The 1-vs-2-thread step under each wait policy, each in a child process, without and with a
    busy process on the machine (which has as many cores as threads here)."""
    res: dict = {}
    for load in ("quiet", "one_busy_process"):
        busy = subprocess.Popen([sys.executable, "-c", BUSY]) if load != "quiet" else None
        try:
            for name, env in SPIN_POLICIES.items():
                child_env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
                child_env.update(env)
                cmd = [sys.executable, __file__, "--num-envs", str(a.num_envs), "--steps", str(a.steps),
                       "--repeats", str(a.repeats)]  # fmt: skip
                got = json.loads(subprocess.run(cmd, env=child_env, capture_output=True, check=True, text=True).stdout)
                res.setdefault(load, {})[name] = {k: got[k] for k in ("step_us_1_thread", "step_us_2_threads",
                                                                      "thread_speedup", "kernel_thread_speedup")}  # fmt: skip
        finally:
            if busy is not None:
                busy.kill()
                busy.wait()
    return res


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print one JSON object (always on; kept for the contract)")
    ap.add_argument("--num-envs", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--wait-policies", action="store_true", help="also time 1 vs 2 threads per OpenMP wait policy")
    a = ap.parse_args()
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import gsom_env  # noqa: F401  (sets the package's OpenMP wait unless the caller did: gsom_env/openmp.py)

    out = {"num_envs": a.num_envs, "task": "sugiyama22 (default config)",
           "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"), "gomp_spincount": os.environ.get("GOMP_SPINCOUNT")}  # fmt: skip
    out.update(measure(a.num_envs, a.steps, a.repeats))
    if a.wait_policies:
        out["wait_policies"] = wait_policies(a)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
