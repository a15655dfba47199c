"""Where the env kernel's time goes: each phase of a control step timed inside compiled code.

    python scripts/profile_kernel.py --json

On the default task (``sugiyama22`` config, 1024 envs, one numba thread), after a short run so the
state is a running episode's. Every phase is called the way the kernel calls it (blocks of 64
envs, the core's :class:`~gsom_env.envs.state.KernelState`) from a compiled loop of ``--steps``
calls, so no Python argument unboxing is timed (a phase called from Python with its named tuples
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
  E_FD sums, history): it happens once every ``cell_dt_s / dt_s`` steps (``row_completion`` is
  that amortised per step);
- ``actions``, ``reward``, ``observe``: the AV actions and failsafe, the reward terms and episode
  statistics, the observation;
- ``kernel_step``: the whole control step as the env runs it (one call per step, from Python).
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
from gsom_env.envs.kernel import BLOCK, PHASE_FULL  # noqa: E402
from gsom_env.envs.observe import observe_block  # noqa: E402
from gsom_env.envs.reward import reward_block  # noqa: E402
from gsom_env.envs.sb3 import RingMixedSB3VecEnv  # noqa: E402
from gsom_env.micro.ring import _FASTMATH, RingBuffers, step_ring_block  # noqa: E402
from gsom_env.recon.streaming import clear_row_env, complete_row_env, finish_row_env, stream_block  # noqa: E402


def phase_loops(law: int):
    """Compiled loops calling each phase ``n`` times over blocks of ``BLOCK`` envs."""

    @njit(fastmath=_FASTMATH, error_model="numpy")
    def ring(st, ids, n, brake):
        for _ in range(n):
            for lo in range(0, ids.size, BLOCK):
                hi = min(ids.size, lo + BLOCK)
                r, d, av, ep = st.ring, st.drivers, st.av, st.episode
                if brake:
                    step_ring_block(law, 0, True, True, True, False, lo, hi, r, d, av.ext_accel, av.controlled, st.live,
                                    ep.episode, ep.clock, st.ring_params)  # fmt: skip
                else:
                    step_ring_block(law, 0, True, False, True, False, lo, hi, r, d, av.ext_accel, av.controlled, st.live,
                                    ep.episode, ep.clock, st.ring_params)  # fmt: skip

    @njit(fastmath=_FASTMATH, error_model="numpy")
    def stream(st, ids, n):
        r, d, av, ep = st.ring, st.drivers, st.av, st.episode
        for _ in range(n):
            for lo in range(0, ids.size, BLOCK):
                hi = min(ids.size, lo + BLOCK)
                step_ring_block(law, 0, True, True, True, False, lo, hi, r, d, av.ext_accel, av.controlled, st.live,
                                ep.episode, ep.clock, st.ring_params)  # fmt: skip
                stream_block(ids, lo, hi, st.live, r.position_prev_m, r.position_m, r.speed_mps, r.accel_mps2,
                             r.ring_length_m, st.recon, st.rspec)  # fmt: skip

    @njit(error_model="numpy")
    def rows(st, ids, n):
        r, d = st.ring, st.drivers
        for _ in range(n):
            for e in ids:
                complete_row_env(e, st.recon, r.position_m, r.ring_length_m, d.kp, d.length_m, st.av.controlled,
                                 st.rspec)  # fmt: skip
                finish_row_env(e, st.recon, False, st.rspec)
                clear_row_env(e, st.recon, st.rspec.use_feat)

    @njit(error_model="numpy")
    def actions(st, ids, n):
        for _ in range(n):
            for lo in range(0, ids.size, BLOCK):
                av_accelerations_block(ids, lo, min(ids.size, lo + BLOCK), st.live, st.ring, st.av, st.spec)

    @njit(error_model="numpy")
    def reward(st, ids, n):
        for _ in range(n):
            for lo in range(0, ids.size, BLOCK):
                hi = min(ids.size, lo + BLOCK)
                reward_block(ids, lo, hi, st.live, st.ring, st.av, st.recon, st.episode, st.out, st.spec,
                             st.episode.scratch)  # fmt: skip

    @njit(error_model="numpy")
    def observe(st, ids, n):
        for _ in range(n):
            for lo in range(0, ids.size, BLOCK):
                hi = min(ids.size, lo + BLOCK)
                observe_block(ids, lo, hi, st.live, st.ring, st.av, st.recon, st.out.obs, st.spec, st.rspec.dx_m)

    return ring, stream, rows, actions, reward, observe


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
    ring, stream, rows, actions, reward, observe = phase_loops(core.law.code)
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

    def whole():
        for _ in range(n):
            kernel(ids, 1, PHASE_FULL, True, True, 0, st)

    phases = {
        "ring_step": lambda: ring(st, ids, n, True),
        "ring_step_no_brake": lambda: ring(st, ids, n, False),
        "bare_sim_step": bare,
        "stream": lambda: stream(st, ids, n),
        "row_completion_per_row": lambda: rows(st, ids, n),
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
            t0 = time.perf_counter()
            fn()
            times[k].append((time.perf_counter() - t0) / n * 1e6)
    # the "stream" blocks include the ring step (the ring must move for crossings to happen): take it out
    ring_t = np.array(times["ring_step"])
    times["stream"] = list(np.maximum(np.array(times["stream"]) - ring_t, 0.0))
    out = {"num_envs": E, "block": BLOCK, "unit": "us per step of all envs", "phases": {}}
    for k, v in times.items():
        out["phases"][k] = {"min": float(np.min(v)), "median": float(np.median(v))}
    per_row = core.steps_per_row
    out["steps_per_row"] = int(per_row)
    out["phases"]["row_completion"] = {k: v / per_row for k, v in out["phases"]["row_completion_per_row"].items()}
    parts = ("ring_step", "stream", "row_completion", "actions", "reward", "observe")
    out["sum_of_phases_min"] = float(sum(out["phases"][k]["min"] for k in parts))
    out["kernel_over_bare_sim_min"] = out["phases"]["kernel_step"]["min"] / out["phases"]["bare_sim_step"]["min"]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
