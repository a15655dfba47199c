"""The compiled step of the ring core: blocks of envs, phase by phase.

One step of a block of envs (:func:`run_block`, in this order):

1. AV actions -> applied accelerations, failsafe included (:mod:`gsom_env.envs.actions`), per env;
2. the ring step of the whole block, humans by OVM with their own noise and emergency brake
   (:func:`gsom_env.micro.ring.step_ring_block`: column by column, the inner loop over the
   block's envs, vectorised);
3. per env: the step streamed into the current cell row; a completed row gets its Edie fields,
   omega, statistics and E_FD sums (:mod:`gsom_env.recon.streaming`);
4. per env, after the warm-up: termination (collision), truncation (``control_steps``), reward
   terms (added to the decision's sums: ``n_steps`` > 1 is ``action_repeat``; an env stops at its
   episode's end) and episode statistics (:mod:`gsom_env.envs.reward`), the AVs' speed memory, and
   the observation (:mod:`gsom_env.envs.observe`).

The warm-up is the same path with ``control=False`` (the AV slots drive as their humans, nothing is
recorded) for ``warmup_steps`` steps, streaming only the last row, observing at the end.
:func:`run_serial` runs the blocks one after the other, :func:`run_parallel` on numba's threads
(envs are independent: the results are the same).

``phase`` splits a step where Python work must sit between row completion and the rest (the
data-driven omega mapping is a torch network): phase 1 stops each env whose row completed after
its Edie fields (``pending``), phase 2 finishes those rows and the rest of their step; phase 0
is the whole step.
"""

from __future__ import annotations

from numba import njit, prange

from ..micro.ring import step_ring_block
from ..recon.streaming import clear_row_env, complete_row_env, finish_row_env, stream_block
from .actions import av_accelerations_block
from .observe import observe_block
from .reward import reward_block

__all__ = ["run_block", "run_serial", "run_parallel", "BLOCK"]

BLOCK = 64  # envs per block: a block's state stays in cache between the phases


@njit(cache=True, error_model="numpy")
def _tail_block(ids, lo, hi, live, r, av, rec, ep, out, accel_prev, sp, rsp):  # pragma: no cover - compiled
    """Termination, truncation, reward and statistics, speed memory and observation of the live envs."""
    min_gap, control_step, terminated, truncated = r.min_gap_m, ep.control_step, out.terminated, out.truncated
    for t in range(lo, hi):
        e = ids[t]
        if live[e]:
            collided = min_gap[e] < 0.0
            control_step[e] += 1
            terminated[e] = collided
            truncated[e] = control_step[e] >= sp.control_steps and not collided
    reward_block(ids, lo, hi, live, r, av, rec, ep, out, accel_prev, sp)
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
    observe_block(ids, lo, hi, live, r, av, rec, out.obs, sp, rsp.dx_m)


@njit(cache=True, error_model="numpy")
def run_block(ids, lo, hi, n_steps, phase, control, record, stream_from, use_noise, st):  # pragma: no cover
    """``n_steps`` steps of the envs ``ids[lo:hi]`` (ascending) of the
    :class:`~gsom_env.envs.state.KernelState` ``st`` (module doc); everything is written in place.
    Every phase runs over the whole block, with the arrays taken out of the state once per block."""
    r, d, av, rec, ep, out = st.ring, st.drivers, st.av, st.recon, st.episode, st.out
    pending, pos_prev, accel_prev, sp, rsp, live = st.pending, st.pos_prev, st.accel_prev, st.spec, st.rspec, st.live
    pos, accel, min_gap = r.position_m, r.accel_mps2, r.min_gap_m
    clock, warmup_collided, step_in_row = ep.clock, ep.warmup_collided, rec.step_in_row
    terminated, truncated = out.terminated, out.truncated
    use_ctrl = control and sp.external
    n_veh = pos.shape[1]
    contiguous = ids[hi - 1] - ids[lo] == hi - 1 - lo
    noise_mode = 2 if use_noise else 1  # 1 with the all-zero st.zeros: no noise, no fill pass
    for t in range(lo, hi):
        e = ids[t]
        live[e] = pending[e] if phase == 2 else True
    if phase == 2:  # finish the pending rows, then the rest of their step
        for t in range(lo, hi):
            e = ids[t]
            if live[e]:
                finish_row_env(e, rec, record, sp.analytic_err, rsp)
                clear_row_env(e, rec, rsp.use_feat)
                pending[e] = False
        if control:
            _tail_block(ids, lo, hi, live, r, av, rec, ep, out, accel_prev, sp, rsp)
        else:
            observe_block(ids, lo, hi, live, r, av, rec, out.obs, sp, rsp.dx_m)
        return
    for s in range(n_steps):
        n_live = 0
        for t in range(lo, hi):
            n_live += live[ids[t]]
        if n_live == 0:
            break
        if contiguous:  # column by column: contiguous in Fortran order, a vectorised copy
            e0 = ids[lo]
            for k in range(n_veh):
                for e in range(e0, e0 + hi - lo):
                    pos_prev[e, k] = pos[e, k]
                    accel_prev[e, k] = accel[e, k]
        else:
            for k in range(n_veh):
                for t in range(lo, hi):
                    e = ids[t]
                    pos_prev[e, k] = pos[e, k]
                    accel_prev[e, k] = accel[e, k]
        if use_ctrl:
            av_accelerations_block(ids, lo, hi, live, r, av, sp)
        # contiguous (the common case): envs ids[lo] .. ids[lo] + hi - lo - 1 by plain range, so the
        # inner loop runs over consecutive envs; else through ids[lo:hi]
        start, stop = (ids[lo], ids[lo] + hi - lo) if contiguous else (lo, hi)
        step_ring_block(
            ids,
            start,
            stop,
            not contiguous,
            r,
            d,
            av.ext_accel,
            av.controlled,
            use_ctrl,
            noise_mode,
            st.zeros,
            ep.episode,
            clock,
            sp.amin,
            sp.amax,
            sp.dt,
            sp.human_min_gap,
            live,
        )
        for t in range(lo, hi):
            e = ids[t]
            if live[e]:
                clock[e] += 1
                if not control and min_gap[e] < 0.0:
                    warmup_collided[e] = True
        if s >= stream_from:
            stream_block(
                ids,
                lo,
                hi,
                live,
                pos_prev,
                r.position_m,
                r.speed_mps,
                r.accel_mps2,
                accel_prev,
                r.ring_length_m,
                rec,
                rsp,
            )
            for t in range(lo, hi):
                e = ids[t]
                if live[e] and step_in_row[e] >= sp.steps_per_row:  # a row completed (rare: every cell_dt_s)
                    complete_row_env(e, rec, r.ring_length_m, d.s0_m, d.inv_time_gap, d.v_free_mps, d.length_m, rsp)
                    if phase == 1:
                        pending[e] = True
                        live[e] = False
                    else:
                        finish_row_env(e, rec, record, sp.analytic_err, rsp)
                        clear_row_env(e, rec, rsp.use_feat)
        if control:
            _tail_block(ids, lo, hi, live, r, av, rec, ep, out, accel_prev, sp, rsp)
            for t in range(lo, hi):
                e = ids[t]
                if terminated[e] or truncated[e]:
                    live[e] = False
    if not control:
        for t in range(lo, hi):
            e = ids[t]
            live[e] = not pending[e]
        observe_block(ids, lo, hi, live, r, av, rec, out.obs, sp, rsp.dx_m)


@njit(cache=True)
def run_serial(ids, n_steps, phase, control, record, stream_from, use_noise, st):  # pragma: no cover - compiled
    """The envs of ``ids`` (ascending), block by block."""
    for lo in range(0, ids.size, BLOCK):
        run_block(ids, lo, min(ids.size, lo + BLOCK), n_steps, phase, control, record, stream_from, use_noise, st)


@njit(cache=True, parallel=True)
def run_parallel(ids, n_steps, phase, control, record, stream_from, use_noise, st):  # pragma: no cover - compiled
    """The blocks of ``ids`` on numba's threads."""
    n_blocks = (ids.size + BLOCK - 1) // BLOCK
    for b in prange(n_blocks):
        lo = b * BLOCK
        run_block(ids, lo, min(ids.size, lo + BLOCK), n_steps, phase, control, record, stream_from, use_noise, st)
