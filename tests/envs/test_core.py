"""The batched core: one seeding convention, batch independence, the failsafe on every task,
and clear errors for infeasible starts and misuse."""

import gymnasium as gym
import numpy as np
import pytest

import gsom_env  # noqa: F401
from gsom_env.envs import ENV_ID, ConfigError
from gsom_env.envs.core import ResetNeeded, RingCore
from gsom_env.envs.sb3 import RingMixedSB3VecEnv

SHORT = {"control_steps": 200, "warmup_s": 10.0}
NOISY = {**SHORT, "human_accel_noise_mps2": 0.3}


@pytest.mark.parametrize("task, cfg", [(None, SHORT), ("hetero", SHORT), (None, NOISY)])
def test_single_env_equals_vector_env0_sb3_env0_and_the_protocol_episode(task, cfg):
    seed = 11
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (200, 3, 1)).astype(np.float32)
    single = gym.make(ENV_ID, config=cfg, task=task).unwrapped
    vec = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", config=cfg, task=task)
    sb3 = RingMixedSB3VecEnv(3, config=cfg, task=task, seed=seed)
    proto = RingCore(2, cfg) if task is None else None
    o1, _ = single.reset(seed=seed)
    o2, _ = vec.reset(seed=seed)
    o3 = sb3.reset()
    slots = single.action_space.shape[0]
    for t in range(200):
        a = np.repeat(actions[t], slots, axis=1)
        np.testing.assert_array_equal(o1, o2[0])
        np.testing.assert_array_equal(o1, o3[0])
        o1, r1, term, trunc, _ = single.step(a[0])
        o2, r2, *_ = vec.step(a)
        o3, r3, *_ = sb3.step(a)
        assert r1 == pytest.approx(r2[0], abs=0) and r1 == pytest.approx(float(r3[0]), rel=1e-6)
        if term or trunc:
            break
    if proto is not None:  # the protocol gives each env its own seed: env 1 seeded 11 = the single env
        single.reset(seed=seed)
        proto.seed_each([5, seed])
        proto.reset()
        np.testing.assert_array_equal(proto.obs[1], single.core.obs[0])


def test_vector_seeds_share_no_stream_and_results_do_not_depend_on_the_batch():
    a, b = RingCore(8, NOISY), RingCore(8, NOISY)
    a.seed(0)
    b.seed(1)
    keys = set(a.drivers.noise_key.tolist()) | set(b.drivers.noise_key.tolist())
    assert len(keys) == 16  # 16 distinct noise streams
    a.reset()
    b.reset()
    lengths = set(a.ring.ring_length_m.tolist()) | set(b.ring.ring_length_m.tolist())
    assert len(lengths) == 16  # and distinct episode draws
    # one env alone and the same seed inside a bigger, shuffled batch: identical trajectories
    alone, batch = RingCore(1, NOISY), RingCore(4, NOISY)
    alone.seed_each([42])
    batch.seed_each([7, 42, 3, 9])
    alone.reset()
    batch.reset()
    for _ in range(150):
        alone.step(np.full((1, 1), 0.2))
        batch.step(np.full((4, 1), 0.2))
    np.testing.assert_array_equal(alone.ring.position_m[0], batch.ring.position_m[1])


def test_the_parallel_kernel_gives_the_serial_kernels_numbers():
    """Envs are independent, so the kernel on numba's threads (blocks of envs in prange, compiled
    without reference counting like the serial one) writes exactly what the serial kernel does."""
    from gsom_env.envs.core import PARALLEL_MIN_ENVS

    E = 2 * PARALLEL_MIN_ENVS + 3  # two full blocks and a partial one
    serial, parallel = RingCore(E, NOISY, threads=1), RingCore(E, NOISY, threads=2)
    for c in (serial, parallel):
        c.seed(3)
        c.reset()
    rng = np.random.default_rng(0)
    for _ in range(120):  # past a row completion (cell_dt_s 5 s = 50 steps)
        a = rng.uniform(-1, 1, (E, serial.slots))
        serial.step(a)
        parallel.step(a)
        np.testing.assert_array_equal(parallel.obs, serial.obs)
        np.testing.assert_array_equal(parallel.reward, serial.reward)
    np.testing.assert_array_equal(parallel.recon.err, serial.recon.err)
    np.testing.assert_array_equal(parallel.episode.stats, serial.episode.stats)


def test_openmp_wait_is_passive_in_every_libgomp_unless_the_user_set_one():
    """Importing gsom_env sets OpenMP's wait before torch (through SB3) or numba's pool load a libgomp,
    so every libgomp in the process reads 0 spins (OMP_DISPLAY_ENV prints what each read; without
    it torch's libgomp spins 300 000 times); a wait policy or spin count the user set is left as
    it is; torch imported first is noted (gsom_env/openmp.py)."""
    import os
    import re
    import subprocess
    import sys

    start_pool = (
        "import numba; numba.set_num_threads(1); from numba.np.ufunc.parallel import _launch_threads; _launch_threads()"
    )
    base = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "OMP_DISPLAY_ENV")}

    def run(code, **env):
        p = subprocess.run([sys.executable, "-c", code], env={**base, **env}, capture_output=True, text=True)
        assert p.returncode == 0, p.stderr
        return p

    p = run(f"import gsom_env.envs.sb3; {start_pool}", OMP_DISPLAY_ENV="VERBOSE")
    spins = re.findall(r"GOMP_SPINCOUNT = '(\d+)'", p.stderr)  # torch's libgomp and the system's
    assert len(spins) >= 1 and set(spins) == {"0"}, p.stderr
    show = "import os, gsom_env.openmp as o; print(os.environ.get('OMP_WAIT_POLICY'), os.environ.get('GOMP_SPINCOUNT'), o.MISSED)"
    assert run(show).stdout.split() == ["PASSIVE", "None", "False"]
    assert run(show, OMP_WAIT_POLICY="ACTIVE").stdout.split() == ["ACTIVE", "None", "False"]
    assert run(show, GOMP_SPINCOUNT="10000").stdout.split() == ["None", "10000", "False"]
    assert run("import torch; " + show).stdout.split() == ["PASSIVE", "None", "True"]


PROTOCOL_LENGTHS = {
    "sugiyama22": [200.0, 220.0, 245.0, 270.0, 300.0],
    "paper600": [540.0, 600.0, 660.0],
    "hetero": [360.0, 400.0, 440.0, 480.0, 520.0],
}


def _pattern(name, t, rng, shape):
    if name == "half_throttle":
        return np.full(shape, 0.5)
    if name == "full_throttle":
        return np.ones(shape)
    if name == "random":
        return rng.uniform(-1, 1, shape)
    if name == "brake":
        return -np.ones(shape)
    return np.full(shape, 1.0 if (t // 100) % 2 == 0 else -1.0)  # 10 s bang-bang


@pytest.mark.slow
@pytest.mark.parametrize("task", list(PROTOCOL_LENGTHS))
@pytest.mark.parametrize("mode", ["accel", "speed"])
def test_failsafe_holds_for_any_action_on_every_task_and_protocol_length(task, mode):
    """8 rings per protocol length, 3000 steps of constant +0.5 and full throttle, random
    actions, always braking and bang-bang: no collision (the AV never hits its leader, and its
    humans' emergency brake keeps them off a braking AV)."""
    lengths = PROTOCOL_LENGTHS[task]
    rng = np.random.default_rng(1)
    for name in ("half_throttle", "full_throttle", "random", "brake", "bang_bang"):
        core = _task_core(task, 8 * len(lengths), {"max_ring_length_m": max(lengths), "action_mode": mode})
        core.seed_each(range(1000, 1000 + core.E))
        for i, L in enumerate(lengths):
            core.reset(range(8 * i, 8 * i + 8), {"ring_length_m": L})
        for t in range(3000):
            core.step(_pattern(name, t, rng, (core.E, core.slots)))
            assert not core.terminated.any(), (task, mode, name, t, core.ring.min_gap_m.min())
        assert core.truncated.all()


def _task_core(task, n, cfg):
    from gsom_env.envs.config import make_config

    return RingCore(n, make_config(cfg, task))


def test_step_before_reset_and_after_the_end_raise_reset_needed():
    core = RingCore(2, SHORT)
    with pytest.raises(ResetNeeded, match="never reset"):
        core.step(np.zeros((2, 1)))
    env = gym.make(ENV_ID, config={**SHORT, "control_steps": 3}).unwrapped
    env.reset(seed=0)
    for _ in range(3):
        *_, trunc, _ = env.step(np.zeros(1, np.float32))
    assert trunc
    with pytest.raises(ResetNeeded, match="call reset"):
        env.step(np.zeros(1, np.float32))


@pytest.mark.parametrize("length", [115.0, 120.0, 150.0, 176.0])
def test_a_ring_too_short_for_its_drivers_is_refused_with_the_minimum_length(length):
    with pytest.raises(ConfigError, match="minimum feasible ring length 176.0 m"):
        RingCore(1, {"ring_length_m": length})


def test_a_warmup_collision_is_refused_at_reset():
    cfg = {
        **SHORT,
        "human_failsafe_min_gap_m": None,
        "initial_perturbation_m": 3.0,
        "human": {"tau_s": 3.0, "beta_per_s": 0.0, "s0_m": 2.0, "time_gap_s": 0.3, "v_free_mps": 30.0},
        "ring_length_m": 200.0,
    }
    core = RingCore(1, cfg)
    core.seed(0)
    with pytest.raises(ValueError, match="warm-up.*collision"):
        core.reset()


def test_infos_never_hold_nan_and_flag_the_reconstruction_error():
    env = gym.make(ENV_ID, config={**SHORT, "warmup_s": 0.0, "cell_dt_s": 5.0}).unwrapped
    _, info = env.reset(seed=0)
    assert info["recon_error"] == 0.0 and info["recon_error_valid"] is False
    for _ in range(120):
        _, _, _, _, info = env.step(np.zeros(1, np.float32))
        for k, v in info.items():
            assert not (isinstance(v, float) and v != v), k
            assert not (isinstance(v, np.ndarray) and v.dtype.kind == "f" and np.isnan(v).any()), k
    assert info["recon_error_valid"] is True and info["recon_error"] > 0


def test_numpy_scalars_are_accepted_and_memory_hungry_batches_refused():
    cfg = {
        "ring_length_m": np.float32(240.0),
        "num_vehicles": np.int64(22),
        "control_steps": np.int32(50),
        "dt_s": np.float64(0.1),
        "human": {"tau_s": np.float64(1.0)},
    }
    core = RingCore(np.int64(2), cfg)
    core.seed(np.int64(1))
    core.reset()
    core.step(np.zeros((2, 1), np.float32))
    with pytest.raises(ValueError, match="memory"):
        RingCore(10_000_000, {})


def test_sb3_helpers_answer_per_index_and_refuse_partial_set_attr():
    venv = RingMixedSB3VecEnv(3, config=SHORT)
    assert venv.get_attr("render_mode", indices=[0, 2]) == ["rgb_array", "rgb_array"]
    assert len(venv.env_method("get_attr", "render_mode", indices=[1])) == 1
    venv.set_attr("render_mode", "rgb_array")
    with pytest.raises(ValueError, match="share one batched core"):
        venv.set_attr("render_mode", None, indices=[1])


def test_calibrated_populations_drive_humans_and_avs(tmp_path):
    import pandas as pd

    rows = [(f"h{i}", "HV", 1.0 + 0.05 * i, 1.0, 3.0 + 0.1 * i, 0.5, 14.0 + i, "ok") for i in range(6)]
    rows += [(f"a{i}", "AV", 1.5, 0.6, 5.0, 1.2, 20.0, "ok") for i in range(3)]
    rows += [("bad", "HV", np.nan, 1.0, 3.0, 0.5, 15.0, "too_short")]
    table = pd.DataFrame(
        rows, columns=["vehicle_id", "vehicle_type", "tau_s", "beta_per_s", "s0_m", "T_s", "v_free_mps", "status"]
    )
    path = tmp_path / "drivers.csv"
    table.to_csv(path, index=False)
    core = RingCore(
        2,
        {
            **SHORT,
            "drivers_csv": str(path),
            "av_drivers_csv": str(path),
            "num_avs": 3,
            "av_policy": "human",
            "ring_length_m": 260.0,
        },
    )
    core.seed(0)
    core.reset()
    p = core.driver_params(0)
    av = core.av_indices(0)
    humans = np.setdiff1d(np.arange(core.N), av)
    assert set(np.round(p.v_free_mps[humans], 6)) <= set(np.round(table.v_free_mps[:6], 6))  # HV rows only
    assert set(np.round(p.v_free_mps[av], 6)) <= set(np.round(table.v_free_mps, 6))
    assert core.spec.v_scale == 20.0  # the tables' largest free speed
    for _ in range(100):
        core.step(np.zeros((2, core.slots)))
    assert np.isfinite(core.ring.position_m).all() and not core.terminated.any()


def test_time_gap_safety_figures_equal_those_of_the_recorded_gaps():
    """The AV time-gap figures of ``safety_summary`` (min, 5th percentile, share below 0.8 s) from
    the kernel's histogram, whose bins it counts in batches of TIME_GAP_PENDING, equal the same
    figures computed from the AV's gap / speed recorded after every step at speeds above 1 m/s,
    with bins still pending at the end (a count that is not a multiple of the batch)."""
    from gsom_env.envs.state import TIME_GAP_BIN_S, TIME_GAP_BINS, TIME_GAP_PENDING, time_gap_counts

    core = RingCore(2, SHORT)
    core.seed(4)
    core.reset(None, None)
    rng = np.random.default_rng(1)
    tgs = []
    for _ in range(173):
        core.step(rng.uniform(-1, 1, (2, core.slots)))
        if core.terminated[0] or core.truncated[0]:
            break
        j = core.av.av_idx[0, 0]
        v, g = core.ring.speed_mps[0, j], core.ring.gap_m[0, j]
        if v > 1.0:
            tgs.append(g / v)
    tgs = np.array(tgs)
    assert tgs.size > TIME_GAP_PENDING and core.episode.time_gap_pending_n[0] == tgs.size % TIME_GAP_PENDING > 0
    bins = np.minimum(np.where(tgs > 0, (tgs / TIME_GAP_BIN_S).astype(int), 0), TIME_GAP_BINS - 1)
    counts = np.bincount(bins, minlength=TIME_GAP_BINS)
    p5 = (np.searchsorted(np.cumsum(counts), 0.05 * tgs.size) + 0.5) * TIME_GAP_BIN_S
    np.testing.assert_array_equal(time_gap_counts(core.episode, 0), counts)  # every bin, pending ones included
    s = core.safety_summary(0)
    assert s["time_gap_p5_s"] == pytest.approx(p5, abs=1e-12)
    assert s["time_gap_min_s"] == pytest.approx(tgs.min(), rel=1e-12)
    assert s["time_gap_below_0_8s_share"] == pytest.approx(np.mean(tgs < 0.8), abs=1e-12)
    assert np.ptp(bins) > 0  # the gaps moved through several bins
