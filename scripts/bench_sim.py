"""Throughput of the batched ring step (vehicle-steps/s, one core, float64).

    python scripts/bench_sim.py --json

Compares, in the same run and on the same states, the compiled step (gsom_env.micro.ring) with a
plain numpy batched step that has per-vehicle parameters. Each figure is the median of --repeats
timings of --steps steps.

The numpy step allocates about 25 temporaries of E x N floats per step. With glibc's default
(dynamic) mmap threshold, whether 180 KB temporaries are mmapped, page-faulted and unmapped at
every ufunc depends on the process's allocation history: the same step ran at 12-19 or at
36-56 M vehicle-steps/s from one process to the next (measured). The script fixes the threshold
(``mallopt``, 64 MiB; the trim threshold 256 MiB) before timing, so the reference always runs in
its fast mode, the strongest form of the baseline (``numpy_malloc`` in the JSON says whether it
could). The compiled step allocates nothing in its loop.
"""

import argparse
import ctypes
import json
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from gsom_env.micro.ovm import OVMParams  # noqa: E402
from gsom_env.micro.ring import RingBuffers, RingState  # noqa: E402


def make_batch(n_env: int, n_veh: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    shape = (n_env, n_veh)
    p = OVMParams.of(
        tau_s=rng.uniform(1.0, 2.0, shape),
        beta_per_s=rng.uniform(0.3, 0.9, shape),
        s0_m=rng.uniform(2.0, 4.0, shape),
        time_gap_s=rng.uniform(0.5, 1.0, shape),
        v_free_mps=rng.uniform(25.0, 35.0, shape),
        length_m=np.full(shape, 5.0),
    )
    ring = np.full(n_env, 250.0)
    pos = np.tile(np.arange(n_veh) * ring[0] / n_veh, (n_env, 1)) + rng.uniform(-0.5, 0.5, shape)
    return RingState(pos, np.full(shape, 5.0), np.zeros(shape)), p, ring


def bare_buffers(state, p, ring):
    """``(buf, s)``: :class:`RingBuffers` of ``make_batch``'s rings and its own state arrays, set to
    ``state`` and stepped once (compiled and warm): the bare ring step the benchmarks time."""
    buf = RingBuffers(p, ring)
    s = buf.new_state()
    for dst, src in zip(
        (s.position_m, s.speed_mps, s.accel_mps2), (state.position_m, state.speed_mps, state.accel_mps2)
    ):
        dst[:] = src
    buf.step(s.position_m, s.speed_mps, s.accel_mps2, 0.1)
    return buf, s


def numpy_step(pos, speed, accel, p, ring, dt):
    """Plain numpy batched OVM step with the same physics as the compiled kernel."""
    lead_pos = np.roll(pos, -1, axis=1)
    lead_pos[:, -1] += ring
    gap = lead_pos - pos - np.roll(p.length_m, -1, axis=1)
    v_opt = np.clip((gap - p.s0_m) / p.time_gap_s, 0.0, p.v_free_mps)
    a = (v_opt - speed) / p.tau_s + p.beta_per_s * (np.roll(speed, -1, axis=1) - speed)
    vn = speed + a * dt
    stop = vn < 0
    dx = np.where(stop, np.where(a < 0, -speed * speed / (2 * np.where(a < 0, a, -1.0)), 0.0), 0.5 * (speed + vn) * dt)
    accel[:] = np.where(stop, -speed / dt, a)
    pos += dx
    speed[:] = np.maximum(vn, 0.0)
    lead_pos = np.roll(pos, -1, axis=1)
    lead_pos[:, -1] += ring
    gap = lead_pos - pos - np.roll(p.length_m, -1, axis=1)
    return gap.min(axis=1) < 0


def fix_malloc_thresholds() -> str:
    """glibc only: fixed mmap / trim thresholds (module doc); what was set, or why not."""
    try:
        libc = ctypes.CDLL("libc.so.6")
        ok = libc.mallopt(-3, 64 << 20) == 1 and libc.mallopt(-1, 256 << 20) == 1  # M_MMAP_THRESHOLD, M_TRIM_THRESHOLD
    except OSError as err:
        return f"default (no glibc: {err})"
    return "glibc M_MMAP_THRESHOLD 64 MiB, M_TRIM_THRESHOLD 256 MiB" if ok else "default (mallopt refused)"


def time_steps(fn, steps, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print one JSON object (always on; kept for the contract)")
    ap.add_argument("--vehicles", type=int, default=22)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=7)
    a = ap.parse_args()
    out = {"num_vehicles": a.vehicles, "dtype": "float64", "threads": 1, "batch_sizes": {}}
    out["numpy_malloc"] = fix_malloc_thresholds()
    for n_env in (1, 64, 1024, 4096):
        state, p, ring = make_batch(n_env, a.vehicles)
        buf, s = bare_buffers(state, p, ring)
        steps = max(a.steps, 200_000 // n_env)
        t = time_steps(lambda buf=buf, s=s: buf.step(s.position_m, s.speed_mps, s.accel_mps2, 0.1), steps, a.repeats)
        entry = {"vehicle_steps_per_s": n_env * a.vehicles * steps / t}
        if n_env in (64, 1024):
            s2 = state.copy()
            t_np = time_steps(
                lambda s2=s2, p=p, ring=ring: numpy_step(s2.position_m, s2.speed_mps, s2.accel_mps2, p, ring, 0.1),
                max(20, steps // 10),
                a.repeats,
            )
            entry["numpy_vehicle_steps_per_s"] = n_env * a.vehicles * max(20, steps // 10) / t_np
            entry["speedup_vs_numpy"] = entry["vehicle_steps_per_s"] / entry["numpy_vehicle_steps_per_s"]
        out["batch_sizes"][str(n_env)] = entry
    main_entry = out["batch_sizes"]["1024"]
    out["vehicle_steps_per_s"] = main_entry["vehicle_steps_per_s"]
    out["numpy_vehicle_steps_per_s"] = main_entry["numpy_vehicle_steps_per_s"]
    out["speedup_vs_numpy"] = main_entry["speedup_vs_numpy"]
    out["libsumo_reference_vehicle_steps_per_s"] = 0.4e6  # measured in the issue (#2), not here
    out["ratio_vs_libsumo_reference"] = out["vehicle_steps_per_s"] / 0.4e6
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
