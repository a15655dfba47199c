"""The compiled step of the ring core: blocks of envs, phase by phase.

One step of a block of envs (:func:`run_block`, in this order):

1. AV actions -> applied accelerations, failsafe included (:mod:`gsom_env.envs.actions`), per env;
2. the ring step of the whole block, humans by their law with their own noise and emergency brake
   (:func:`gsom_env.micro.ring.step_ring_block`: column by column, the inner loop over the
   block's envs, vectorised);
3. per env: the step streamed into the current cell row (a comparison per vehicle, the rare edge
   crossings written); a completed row gets its Edie fields, omega, predictions, statistics and
   E_FD sums (:mod:`gsom_env.recon.streaming`);
4. after the warm-up: termination (collision), truncation (``control_steps``), reward terms and
   per-AV rewards (added to the decision's sums: ``n_steps`` > 1 is ``action_repeat``; an env stops
   at its episode's end), episode statistics (:mod:`gsom_env.envs.reward`), the AVs' speed
   memory, and the observation (:mod:`gsom_env.envs.observe`).

The warm-up is the same path with ``control=False`` (the AV slots drive as their humans, nothing is
recorded), streaming only its last row, observing at the end.

**Specialisation.** :func:`kernels` returns the entry points (serial, and parallel on numba's
threads: envs are independent, the results are the same) for one combination of what a
configuration uses: the car-following law, noise, the humans' emergency brake. They are closures
over those constants (numba freezes them), compiled once per combination and cached on disk; the
block body (:func:`run_block`) is inlined into their block loop, and the ring step of a block is a
compiled function of its own per combination (``ring_ctrl`` for control steps, ``ring_free`` for
the warm-up), so a configuration without noise or brake runs loops without them. (Inlined into
the block loop nest, the ring step's vehicle loop ran scalar: LLVM kept branches there that it
turns into selects in the function alone; found by sampling the kernel with ``perf``.) The
block loop and the phases it calls are compiled without numba's reference counting
(:mod:`gsom_env.jitopts`); the entry points hand it the structref's payload address, and it reads
the tuples there without reference counts (:mod:`gsom_env.borrow`; :func:`kernel_parts` is the
same tuple read the counted way, for tools that call single phases).

**Phases** (:data:`PHASE_FULL`, :data:`PHASE_TO_ROW`, :data:`PHASE_FINISH`) split a step where
Python work must sit between row completion and the rest (the data-driven omega mapping is a
torch network): PHASE_TO_ROW stops each env whose row completed after its Edie fields
(``pending``), PHASE_FINISH finishes those rows and the rest of their step; PHASE_FULL is the
whole step. The core calls them through named methods (``RingCore._advance``, ``_finish_rows``,
``_observe``).
"""

from __future__ import annotations

import functools

import numba
from numba import njit, prange

from ..borrow import borrowed_fields, payload_pointer
from ..jitopts import NO_REFCOUNT
from ..micro.ring import _FASTMATH, step_ring_block
from ..recon.streaming import clear_row_env, complete_row_env, finish_row_env, start_stream_env, stream_block
from .actions import av_accelerations_block
from .observe import observe_block
from .reward import reward_block

__all__ = ["run_block", "kernel_parts", "kernels", "BLOCK", "PHASE_FULL", "PHASE_TO_ROW", "PHASE_FINISH"]

BLOCK = 64  # envs per block: a block's state stays in cache between the phases
PHASE_FULL, PHASE_TO_ROW, PHASE_FINISH = 0, 1, 2


@njit(cache=True, error_model="numpy", **NO_REFCOUNT)
def _tail_block(ids, lo, hi, live, r, av, rec, ep, out, sp, dx, acc):  # pragma: no cover - compiled
    """Termination, truncation, reward and statistics, speed memory and observation of the live envs."""
    min_gap, control_step, terminated, truncated = r.min_gap_m, ep.control_step, out.terminated, out.truncated
    for t in range(lo, hi):
        e = ids[t]
        if live[e]:
            collided = min_gap[e] < 0.0
            control_step[e] += 1
            terminated[e] = collided
            truncated[e] = control_step[e] >= sp.control_steps and not collided
    reward_block(ids, lo, hi, live, r, av, rec, ep, out, sp, acc)
    if sp.use_mean_speed:
        mem, mem_sum, mem_mean, av_idx, speed, head = (
            av.mem,
            av.mem_sum,
            av.mem_mean,
            av.av_idx,
            r.speed_mps,
            av.mem_head,
        )
        count = av.mem_count
        for t in range(lo, hi):
            e = ids[t]
            if not live[e]:
                continue
            h = head[e]
            c = min(count[e] + 1, sp.mem_steps)
            count[e] = c
            for q in range(av_idx.shape[1]):
                j = av_idx[e, q]
                v = speed[e, j] if j >= 0 else 0.0
                mem_sum[e, q] += v - mem[e, q, h]
                mem[e, q, h] = v
                mem_mean[e, q] = mem_sum[e, q] / c
            head[e] = (h + 1) % sp.mem_steps
    observe_block(ids, lo, hi, live, r, av, rec, out.obs, sp, dx)


@njit(inline="always")
def kernel_parts(st):  # pragma: no cover - compiled
    """The :class:`~gsom_env.envs.state.KernelState`'s tuples, in :func:`run_block`'s order."""
    return (
        st.ring,
        st.drivers,
        st.av,
        st.recon,
        st.episode,
        st.out,
        st.pending,
        st.spec,
        st.rspec,
        st.live,
        st.ring_params,
    )


@njit(inline="always", error_model="numpy")
def run_block(ring_ctrl, ring_free, ids, lo, hi, n_steps, phase, control, record, stream_from, parts):
    # pragma: no cover - compiled
    """``n_steps`` steps of the envs ``ids[lo:hi]`` (ascending) of a
    :class:`~gsom_env.envs.state.KernelState`, given as its tuples ``parts`` (:func:`kernel_parts`;
    module doc); everything is written in place. ``ring_ctrl`` / ``ring_free`` are the ring step
    of a block with and without external control, compiled for the constants of the entry point it
    is inlined into."""
    r, d, av, rec, ep, out, pending, sp, rsp, live, rp = parts
    min_gap, clock, warmup_collided, step_in_row = r.min_gap_m, ep.clock, ep.warmup_collided, rec.step_in_row
    terminated, truncated, acc = out.terminated, out.truncated, ep.scratch
    use_ctrl = control and sp.external
    # the ring step runs over the contiguous env range ids[lo] .. ids[hi - 1] (one vector loop):
    # envs of the range that are not in ids[lo:hi] are masked (live False) and keep their state
    start, stop = ids[lo], ids[hi - 1] + 1
    if stop - start != hi - lo:
        for e in range(start, stop):
            live[e] = False
    for t in range(lo, hi):
        e = ids[t]
        live[e] = pending[e] if phase == PHASE_FINISH else True
    if phase == PHASE_FINISH:  # finish the pending rows, then the rest of their step
        for t in range(lo, hi):
            e = ids[t]
            if live[e]:
                finish_row_env(e, rec, record, rsp)
                clear_row_env(e, rec, rsp.use_feat)
                pending[e] = False
        if control:
            _tail_block(ids, lo, hi, live, r, av, rec, ep, out, sp, rsp.dx_m, acc)
        else:
            observe_block(ids, lo, hi, live, r, av, rec, out.obs, sp, rsp.dx_m)
        return
    for s in range(n_steps):
        n_live = 0
        for t in range(lo, hi):
            n_live += live[ids[t]]
        if n_live == 0:
            break
        if not control and s == stream_from:  # the warm-up's last row: streaming starts (then runs on)
            for t in range(lo, hi):
                e = ids[t]
                if live[e]:
                    start_stream_env(e, rec, r.position_m, r.accel_mps2, r.ring_length_m, rsp)
        if use_ctrl:
            av_accelerations_block(ids, lo, hi, live, r, av, sp)
            ring_ctrl(start, stop, r, d, av.ext_accel, av.controlled, live, ep.episode, clock, rp)
        else:
            ring_free(start, stop, r, d, av.ext_accel, av.controlled, live, ep.episode, clock, rp)
        for t in range(lo, hi):
            e = ids[t]
            if live[e]:
                clock[e] += 1
                if not control and min_gap[e] < 0.0:
                    warmup_collided[e] = True
        if s >= stream_from:
            stream_block(ids, lo, hi, live, r.position_prev_m, r.position_m, r.speed_mps, r.accel_mps2,
                         r.ring_length_m, rec, rsp)  # fmt: skip
            for t in range(lo, hi):
                e = ids[t]
                if live[e] and step_in_row[e] >= sp.steps_per_row:  # a row completed (rare: every cell_dt_s)
                    complete_row_env(e, rec, r.position_m, r.ring_length_m, d.kp, d.length_m, av.controlled, rsp)
                    if phase == PHASE_TO_ROW:
                        pending[e] = True
                        live[e] = False
                    else:
                        finish_row_env(e, rec, record, rsp)
                        clear_row_env(e, rec, rsp.use_feat)
        if control:
            _tail_block(ids, lo, hi, live, r, av, rec, ep, out, sp, rsp.dx_m, acc)
            for t in range(lo, hi):
                e = ids[t]
                if terminated[e] or truncated[e]:
                    live[e] = False
    if not control:
        for t in range(lo, hi):
            e = ids[t]
            live[e] = not pending[e]
        observe_block(ids, lo, hi, live, r, av, rec, out.obs, sp, rsp.dx_m)


@functools.cache
def kernels(law: int, noise_mode: int, use_brake: bool):
    """``(run_serial, run_parallel)`` for one combination of the step's constants (module doc):
    ``run(ids, n_steps, phase, control, record, stream_from, st)`` over the envs ``ids`` (ascending,
    distinct), block by block."""

    # a constant of the closure: numba's get_num_threads() in a kernel defeats the disk cache
    max_threads = int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]

    # the ring step of a block, with and without external control: functions of their own (one
    # call per block and step), because inlined into the block loop nest LLVM left its vehicle
    # loop scalar (branches it did not turn into selects there), while alone it vectorises
    @njit(cache=True, fastmath=_FASTMATH, error_model="numpy", **NO_REFCOUNT)
    def ring_ctrl(start, stop, r, d, ext, controlled, live, episode, clock, rp):  # pragma: no cover - compiled
        step_ring_block(law, noise_mode, True, use_brake, True, False, False, start, stop, r, d, ext, controlled, live,
                        episode, clock, rp)  # fmt: skip

    @njit(cache=True, fastmath=_FASTMATH, error_model="numpy", **NO_REFCOUNT)
    def ring_free(start, stop, r, d, ext, controlled, live, episode, clock, rp):  # pragma: no cover - compiled
        step_ring_block(law, noise_mode, False, use_brake, True, False, False, start, stop, r, d, ext, controlled, live,
                        episode, clock, rp)  # fmt: skip

    @njit(cache=True, fastmath=_FASTMATH, error_model="numpy", **NO_REFCOUNT)
    def blocks(ids, lo, hi, n_steps, phase, control, record, stream_from, parts):  # pragma: no cover - compiled
        for b in range(lo, hi, BLOCK):
            run_block(ring_ctrl, ring_free, ids, b, min(hi, b + BLOCK), n_steps, phase, control, record,
                      stream_from, parts)  # fmt: skip

    # the block loop reads the structref's tuples borrowed (gsom_env.borrow: no reference counts;
    # 6 NRT calls per kernel call instead of 166, counted); the entry points, compiled with numba's
    # runtime, only find the payload's address: once per call (serial) or per thread (parallel:
    # numba's parallel loop takes arrays and scalars, not tuples)
    @njit(cache=True, **NO_REFCOUNT)
    def borrowed_blocks(ids, lo, hi, n_steps, phase, control, record, stream_from, st, ptr):  # pragma: no cover
        blocks(ids, lo, hi, n_steps, phase, control, record, stream_from, borrowed_fields(st, ptr))

    @njit(cache=True)
    def run_serial(ids, n_steps, phase, control, record, stream_from, st):  # pragma: no cover - compiled
        borrowed_blocks(ids, 0, ids.size, n_steps, phase, control, record, stream_from, st, payload_pointer(st))

    @njit(cache=True, parallel=True)
    def run_parallel(ids, n_steps, phase, control, record, stream_from, st):  # pragma: no cover - compiled
        # one contiguous run of blocks per thread: the payload's address is taken once per thread
        # and call (when the tuples were read reference-counted, per block, the counts on counters
        # both threads share cost more than the blocks)
        n_blocks = (ids.size + BLOCK - 1) // BLOCK
        n_runs = min(max_threads, n_blocks)
        for c in prange(n_runs):
            lo = (c * n_blocks // n_runs) * BLOCK
            hi = min(ids.size, ((c + 1) * n_blocks // n_runs) * BLOCK)
            _state_blocks(ids, lo, hi, n_steps, phase, control, record, stream_from, st)

    @njit(cache=True)
    def _state_blocks(ids, lo, hi, n_steps, phase, control, record, stream_from, st):  # pragma: no cover - compiled
        borrowed_blocks(ids, lo, hi, n_steps, phase, control, record, stream_from, st, payload_pointer(st))

    return run_serial, run_parallel
