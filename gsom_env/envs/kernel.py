"""The compiled step of the ring core: every env advanced by the same pure per-env function.

One step of env e (:func:`env_steps`, in this order):

1. AV actions -> applied accelerations, failsafe included (:mod:`gsom_env.envs.actions`);
2. the ring step, humans by OVM with their own noise (:func:`gsom_env.micro.ring.step_ring_env`);
3. the step streamed into the current cell row; a completed row gets its Edie fields, omega,
   statistics and E_FD sums (:mod:`gsom_env.recon.streaming`);
4. after the warm-up: termination (collision), truncation (``control_steps``), reward terms
   (added to the decision's sums: ``n_steps`` > 1 is ``action_repeat``, stopping at the episode's
   end) and episode statistics (:mod:`gsom_env.envs.reward`), the AVs' speed memory;
5. the observation (:mod:`gsom_env.envs.observe`).

The warm-up is the same path: :func:`env_steps` with ``control=False`` (the AV slots drive as
their humans, nothing is recorded) for ``warmup_steps`` steps, streaming only the last row.
:func:`run_parallel` runs the envs of ``ids`` in parallel threads (``numba.prange``): envs are
independent, so results equal :func:`run_serial`'s exactly.

``phase`` splits a step where Python work must sit between row completion and the rest (the
data-driven omega mapping is a torch network): phase 1 stops each env whose row completed after
its Edie fields (``pending``), phase 2 finishes those rows and the rest of their step; phase 0
is the whole step.
"""

from __future__ import annotations

from numba import get_num_threads, njit, prange

from ..micro.ring import step_ring_env
from ..recon.streaming import clear_row_env, complete_row_env, finish_row_env, stream_env
from .actions import av_accelerations_env
from .observe import observe_env
from .reward import reward_env

__all__ = ["env_steps", "run_serial", "run_parallel"]


@njit(cache=True, error_model="numpy")
def _tail(e, control, r, av, rec, ep, out, accel_prev, sp, rsp):  # pragma: no cover - compiled
    if control:
        collided = r.min_gap_m[e] < 0.0
        ep.control_step[e] += 1
        out.terminated[e] = collided
        out.truncated[e] = ep.control_step[e] >= sp.control_steps and not collided
        reward_env(e, r, av, rec, ep, out, accel_prev, sp)
        if sp.use_mean_speed:
            mem, mem_sum, mem_mean, av_idx, speed = av.mem, av.mem_sum, av.mem_mean, av.av_idx, r.speed_mps
            h = av.mem_head[e]
            for q in range(av_idx.shape[1]):
                j = av_idx[e, q]
                v = speed[e, j] if j >= 0 else 0.0
                mem_sum[e, q] += v - mem[e, q, h]
                mem[e, q, h] = v
                mem_mean[e, q] = mem_sum[e, q] / sp.mem_steps
            av.mem_head[e] = (h + 1) % sp.mem_steps
    observe_env(e, r, av, rec, out.obs, sp, rsp.dx_m)


@njit(cache=True, error_model="numpy", inline="always")
def env_steps(e, n_steps, phase, control, record, stream_from, use_noise, r, d, av, rec, ep, out, pending, pos_prev,
              accel_prev, sp, rsp):  # pragma: no cover - compiled
    """``n_steps`` steps of env ``e`` (module doc); everything is written in place. Inlined into
    the runners, which take the state's tuples out of the structref once per call (not per env:
    every array taken out of it costs reference counting)."""
    use_ctrl = control and sp.external
    pos, accel = r.position_m, r.accel_mps2
    n_veh = pos.shape[1]
    for s in range(n_steps):
        if phase != 2:
            if use_ctrl:
                av_accelerations_env(e, r, av, sp)
            for k in range(n_veh):
                pos_prev[e, k] = pos[e, k]
                accel_prev[e, k] = accel[e, k]
            step_ring_env(e, r, d, av.ext_accel, av.controlled, use_ctrl, use_noise, ep.episode[e], ep.clock[e],
                          sp.amin, sp.amax, sp.dt, sp.human_min_gap)
            ep.clock[e] += 1
            if not control and r.min_gap_m[e] < 0.0:
                ep.warmup_collided[e] = True
            if s >= stream_from:
                stream_env(e, pos_prev, r.position_m, r.speed_mps, r.accel_mps2, accel_prev, r.ring_length_m, rec,
                           rsp)
                rec.step_in_row[e] += 1
                if rec.step_in_row[e] >= sp.steps_per_row:
                    complete_row_env(e, rec, r.ring_length_m, d.s0_m, d.inv_time_gap, d.v_free_mps, d.length_m, rsp)
                    if phase == 1:
                        pending[e] = True
                        return
                    finish_row_env(e, rec, record, sp.analytic_err, rsp)
                    clear_row_env(e, rec, rsp.use_feat)
        elif pending[e]:
            finish_row_env(e, rec, record, sp.analytic_err, rsp)
            clear_row_env(e, rec, rsp.use_feat)
            pending[e] = False
        if control:
            _tail(e, control, r, av, rec, ep, out, accel_prev, sp, rsp)
            if out.terminated[e] or out.truncated[e]:
                return
    if not control:
        observe_env(e, r, av, rec, out.obs, sp, rsp.dx_m)


@njit(cache=True)
def run_serial(ids, n_steps, phase, control, record, stream_from, use_noise, st):  # pragma: no cover - compiled
    """The envs of ``ids``, one after the other."""
    r, d, av, rec, ep, out = st.ring, st.drivers, st.av, st.recon, st.episode, st.out
    pending, pos_prev, accel_prev, sp, rsp = st.pending, st.pos_prev, st.accel_prev, st.spec, st.rspec
    for t in range(ids.size):
        env_steps(ids[t], n_steps, phase, control, record, stream_from, use_noise, r, d, av, rec, ep, out, pending,
                  pos_prev, accel_prev, sp, rsp)


@njit(cache=True, parallel=True)
def run_parallel(ids, n_steps, phase, control, record, stream_from, use_noise, st):  # pragma: no cover - compiled
    """The envs of ``ids`` in chunks on numba's threads (envs are independent: same results)."""
    n_chunks = 8 * get_num_threads()
    size = (ids.size + n_chunks - 1) // n_chunks
    for c in prange(n_chunks):
        lo = c * size
        hi = min(ids.size, lo + size)
        if lo < hi:
            run_serial(ids[lo:hi], n_steps, phase, control, record, stream_from, use_noise, st)
