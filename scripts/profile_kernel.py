"""Where the env kernel's time goes: each phase of a control step timed inside compiled code.

    python scripts/profile_kernel.py --json

On the default task (``sugiyama22`` config, 1024 envs, one numba thread), after a short run so the
state is a running episode's. Every phase is called the way the kernel calls it (blocks of 64
envs, the core's :class:`~gsom_env.envs.state.KernelState` tuples, compiled without reference
counting as the kernel's block loop is) from a compiled loop of ``--steps`` calls, so no Python
argument unboxing is timed (a phase called from Python with its named tuples
pays tens of microseconds of unboxing per call, which is why such timings overstate the phases).
Reported per step of all envs, in microseconds: the minimum and the median of ``--repeats``
blocks (the minimum is the least disturbed by other jobs on a shared machine).

- ``ring_step``: the ring step of the env kernel (the law, the humans' emergency brake, the AVs'
  external accelerations); ``ring_step_no_brake`` the same without the brake;
- ``bare_sim_step``: the simulator's step (``scripts/bench_sim.py``'s, no brake, no control) on
  the same number of rings: the reference of ``vector_over_bare_sim`` in ``bench_env.py``;
- ``stream``: the streaming Edie step (one edge test per vehicle, the crossings written), the
  ring moving between calls so crossings happen at their real rate;
- ``row_completion_per_row``: closing one row of every env (Edie fields, omega, predictions,
  E_FD sums, history), measured in situ: the whole control step that completes the rows (every
  env's at once: they started together) against the median of that row's other steps, one call
  each. It happens once every ``cell_dt_s / dt_s`` steps (``row_completion`` is that amortised
  per step);
- ``actions``, ``reward``, ``observe``: the AV actions and failsafe, the reward terms and episode
  statistics, the observation;
- ``kernel_step``: the whole control step as the env runs it (one call per step, from Python),
  averaged over one row's steps (so one row completion per env is in it).
"""

import argparse
import json
import os
import sys
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402

from gsom_env.envs.actions import av_accelerations_block  # noqa: E402
from gsom_env.envs.kernel import BLOCK, PHASE_FULL, kernel_parts  # noqa: E402
from gsom_env.envs.observe import observe_block  # noqa: E402
from gsom_env.envs.reward import reward_block  # noqa: E402
from gsom_env.envs.sb3 import RingMixedSB3VecEnv  # noqa: E402
from gsom_env.jitopts import NO_REFCOUNT  # noqa: E402
from gsom_env.micro.ring import _FASTMATH, RingBuffers, step_ring_block  # noqa: E402
from gsom_env.recon.streaming import stream_block  # noqa: E402


def phase_loops(law: int):
    """Compiled loops calling each phase ``n`` times over blocks of ``BLOCK`` envs, compiled as the
    kernel's block loop is (without reference counting, :mod:`gsom_env.jitopts`) and given the
    state's tuples ``parts`` (``gsom_env.envs.kernel.kernel_parts`` order); returned wrapped in loops
    that take the structref, as the kernel's entry point does."""

    @njit(fastmath=_FASTMATH, error_model="numpy", **NO_REFCOUNT)
    def ring(parts, ids, n, brake):
        r, d, av, rec, ep, out, pending, sp, rsp, live, rp = parts
        for _ in range(n):
            for lo in range(0, ids.size, BLOCK):
                hi = min(ids.size, lo + BLOCK)
                if brake:
                    step_ring_block(law, 0, True, True, True, False, False, lo, hi, r, d, av.ext_accel, av.controlled, live,
                                    ep.episode, ep.clock, rp)  # fmt: skip
                else:
                    step_ring_block(law, 0, True, False, True, False, False, lo, hi, r, d, av.ext_accel, av.controlled, live,
                                    ep.episode, ep.clock, rp)  # fmt: skip

    @njit(fastmath=_FASTMATH, error_model="numpy", **NO_REFCOUNT)
    def stream(parts, ids, n):
        r, d, av, rec, ep, out, pending, sp, rsp, live, rp = parts
        for _ in range(n):
            for lo in range(0, ids.size, BLOCK):
                hi = min(ids.size, lo + BLOCK)
                step_ring_block(law, 0, True, True, True, False, False, lo, hi, r, d, av.ext_accel, av.controlled, live,
                                ep.episode, ep.clock, rp)  # fmt: skip
                stream_block(ids, lo, hi, live, r.position_prev_m, r.position_m, r.speed_mps, r.accel_mps2,
                             r.ring_length_m, rec, rsp)  # fmt: skip

    @njit(error_model="numpy", **NO_REFCOUNT)
    def actions(parts, ids, n):
        r, d, av, rec, ep, out, pending, sp, rsp, live, rp = parts
        for _ in range(n):
            for lo in range(0, ids.size, BLOCK):
                av_accelerations_block(ids, lo, min(ids.size, lo + BLOCK), live, r, av, sp)

    @njit(error_model="numpy", **NO_REFCOUNT)
    def reward(parts, ids, n):
        r, d, av, rec, ep, out, pending, sp, rsp, live, rp = parts
        for _ in range(n):
            for lo in range(0, ids.size, BLOCK):
                hi = min(ids.size, lo + BLOCK)
                reward_block(ids, lo, hi, live, r, av, rec, ep, out, sp, ep.scratch)

    @njit(error_model="numpy", **NO_REFCOUNT)
    def observe(parts, ids, n):
        r, d, av, rec, ep, out, pending, sp, rsp, live, rp = parts
        for _ in range(n):
            for lo in range(0, ids.size, BLOCK):
                hi = min(ids.size, lo + BLOCK)
                observe_block(ids, lo, hi, live, r, av, rec, out.obs, sp, rsp.dx_m)

    return tuple(_entered(loop) for loop in (ring, stream, actions, reward, observe))


def _entered(loop):
    """``loop`` entered as the kernel is: the structref from Python, its tuples taken out once per call."""

    @njit
    def run(st, *args):
        loop(kernel_parts(st), *args)

    return run


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print one JSON object (always on)")
    ap.add_argument("--num-envs", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=20, help="calls per timed block")
    ap.add_argument("--repeats", type=int, default=9)
    a = ap.parse_args()
    E, n = a.num_envs, a.steps
    venv = RingMixedSB3VecEnv(E, seed=0)
    venv.reset()
    core = venv.core
    act = np.zeros((E, core.slots), np.float32)
    for _ in range(20):
        venv.step(act)
    st, ids = core._state, core._all
    ring, stream, actions, reward, observe = phase_loops(core.law.code)
    per_row = core.steps_per_row
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from bench_sim import make_batch

    state, p, lengths = make_batch(E, core.N)
    buf = RingBuffers(p, lengths)
    s = buf.new_state()
    s.position_m[:], s.speed_mps[:], s.accel_mps2[:] = state.position_m, state.speed_mps, state.accel_mps2
    kernel = core._kernel(ids)

    def bare():
        for _ in range(n):
            buf.step(s.position_m, s.speed_mps, s.accel_mps2, 0.1)

    def whole():  # a whole row's steps, one call each: exactly one of them completes every env's row
        for _ in range(per_row):
            kernel(ids, 1, PHASE_FULL, True, True, 0, st)

    rows_cost: list[float] = []

    def rows():  # in situ: the step that completes the rows against the median of the others (us)
        assert np.all(core.recon.step_in_row == core.recon.step_in_row[0]), "the envs' rows are not in step"
        plain, row = [], []
        for _ in range(per_row):
            completes = core.recon.step_in_row[0] + 1 >= per_row
            t0 = time.perf_counter()
            kernel(ids, 1, PHASE_FULL, True, True, 0, st)
            (row if completes else plain).append(time.perf_counter() - t0)
        rows_cost.append((min(row) - float(np.median(plain))) * 1e6)

    phases = {
        "ring_step": lambda: ring(st, ids, n, True),
        "ring_step_no_brake": lambda: ring(st, ids, n, False),
        "bare_sim_step": bare,
        "stream": lambda: stream(st, ids, n),
        "row_completion_per_row": rows,
        "actions": lambda: actions(st, ids, n),
        "reward": lambda: reward(st, ids, n),
        "observe": lambda: observe(st, ids, n),
        "kernel_step": whole,
    }
    for fn in phases.values():  # compile
        fn()
    times: dict[str, list[float]] = {k: [] for k in phases}
    for _ in range(a.repeats):
        for k, fn in phases.items():  # interleaved: the same machine load for every phase
            core._live[:] = True
            core.out.terminated[:] = False
            core.out.truncated[:] = False
            core.episode.control_step[:] = 0
            if k == "stream":  # the ring-only phases moved the ring unstreamed: their crossings are a backlog
                stream(st, ids, 1)  # that the first streamed step would pay for (untimed here)
            if k in ("row_completion_per_row", "kernel_step"):  # the same backlog, and any row the stream
                kernel(ids, 1, PHASE_FULL, True, True, 0, st)  # phase overran completed: one untimed step
            t0 = time.perf_counter()
            fn()
            elapsed = time.perf_counter() - t0
            if k == "row_completion_per_row":
                times[k].append(rows_cost[-1])
            else:
                times[k].append(elapsed / (per_row if k == "kernel_step" else n) * 1e6)
    # the "stream" blocks include the ring step (the ring must move for crossings to happen): take it out
    ring_t = np.array(times["ring_step"])
    times["stream"] = list(np.maximum(np.array(times["stream"]) - ring_t, 0.0))
    out = {"num_envs": E, "block": BLOCK, "unit": "us per step of all envs", "phases": {}}
    for k, v in times.items():
        out["phases"][k] = {"min": float(np.min(v)), "median": float(np.median(v))}
    out["steps_per_row"] = int(per_row)
    out["phases"]["row_completion"] = {k: v / per_row for k, v in out["phases"]["row_completion_per_row"].items()}
    parts = ("ring_step", "stream", "row_completion", "actions", "reward", "observe")
    out["sum_of_phases_min"] = float(sum(out["phases"][k]["min"] for k in parts))
    out["kernel_over_bare_sim_min"] = out["phases"]["kernel_step"]["min"] / out["phases"]["bare_sim_step"]["min"]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
