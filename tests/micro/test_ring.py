import numpy as np
import pytest

from gsom_env.micro.ovm import OVMParams, ring_equilibrium, ring_low_frequency_growth, string_stability_margin, v_opt
from gsom_env.micro.ring import RingState, ring_gaps, ring_step, simulate
from gsom_env.micro.scenarios import SCENARIOS, get_scenario

from .reference import brake_step_reference, ring_step_reference


def random_batch(rng, n_env=5, n_veh=9, ring=200.0):
    p = OVMParams.of(
        tau_s=rng.uniform(0.5, 2.0, (n_env, n_veh)),
        beta_per_s=rng.uniform(0.0, 1.0, (n_env, n_veh)),
        s0_m=rng.uniform(1.0, 8.0, (n_env, n_veh)),
        time_gap_s=rng.uniform(0.4, 1.6, (n_env, n_veh)),
        v_free_mps=rng.uniform(10, 30, (n_env, n_veh)),
        length_m=rng.uniform(4, 6, (n_env, n_veh)),
    )
    ring_len = ring + rng.uniform(-20, 20, n_env)
    pos = np.zeros((n_env, n_veh))
    for e in range(n_env):
        free = ring_len[e] - p.length_m[e].sum()
        gaps = rng.dirichlet(np.ones(n_veh)) * free
        pos[e, 1:] = np.cumsum(gaps[:-1] + p.length_m[e, 1:])
    pos += rng.uniform(0, 1000, (n_env, 1))  # unwrapped offsets
    speed = rng.uniform(0, 12, (n_env, n_veh))
    speed[:, 0] = 0.0  # a stopped vehicle exercises the v >= 0 branch
    return RingState(pos, speed, np.zeros((n_env, n_veh))), p, ring_len


def test_fast_step_matches_reference_loop(rng):
    state, p, ring_len = random_batch(rng)
    controlled = rng.random(state.position_m.shape) < 0.2
    ext = rng.uniform(-4, 2, state.position_m.shape)
    noise = rng.normal(0, 0.3, state.position_m.shape)
    amin, amax = -6.0, 3.0
    for _ in range(200):
        new, rep = ring_step(
            state,
            p,
            ring_len,
            0.1,
            external_accel_mps2=ext,
            controlled=controlled,
            noise_mps2=noise,
            accel_min_mps2=amin,
            accel_max_mps2=amax,
        )
        for e in range(state.position_m.shape[0]):
            params = [
                getattr(p, f)[e].tolist()
                for f in ("tau_s", "beta_per_s", "s0_m", "time_gap_s", "v_free_mps", "length_m")
            ]
            rp, rv, ra, rg, rc = ring_step_reference(
                state.position_m[e].tolist(),
                state.speed_mps[e].tolist(),
                state.accel_mps2[e].tolist(),
                params,
                ring_len[e],
                0.1,
                controlled[e],
                ext[e],
                noise[e],
                amin,
                amax,
            )
            np.testing.assert_allclose(new.position_m[e], rp, rtol=0, atol=1e-12)
            np.testing.assert_allclose(new.speed_mps[e], rv, rtol=0, atol=1e-12)
            np.testing.assert_allclose(new.accel_mps2[e], ra, rtol=0, atol=1e-12)
            assert rep.collided[e] == rc
            assert rep.min_gap_m[e] == pytest.approx(min(rg), abs=1e-12)
        state = new
    assert np.all(state.speed_mps >= 0)


@pytest.mark.parametrize("n_env", [70, 300])  # more than one block of 64; a batch that steps by column calls
def test_the_emergency_brake_step_matches_its_reference(rng, n_env):
    """The ring step with the humans' brake (tested without the square root, binding vehicles
    stepped in a second pass of the column), noise and AVs against the plain formula, on dense
    rings where it binds often; inlined (70 envs) and by column calls (300 >= COLUMN_CALL_MIN_ENVS)."""
    from gsom_env.micro.laws import OVM
    from gsom_env.micro.ring import (
        COLUMN_CALL_MIN_ENVS,
        NOISE_GIVEN,
        RingStepParams,
        driver_arrays,
        new_ring_arrays,
        ring_kernels,
    )

    state, p, ring_len = random_batch(rng, n_env=n_env, n_veh=9, ring=90.0)
    E, N = p.shape
    r = new_ring_arrays(E, N, ring_len)
    r.position_m[:], r.speed_mps[:] = state.position_m, state.speed_mps
    d = driver_arrays(p)
    controlled = np.asfortranarray(rng.random((E, N)) < 0.2)
    ext = np.asfortranarray(rng.uniform(-4, 2, (E, N)))
    live = np.ones(E, dtype=np.bool_)
    live[3] = False  # a stopped env keeps its state
    clock = np.zeros(E, dtype=np.int64)
    amin, amax, dt, hgap = -6.0, 3.0, 0.1, 2.0
    assert (n_env >= COLUMN_CALL_MIN_ENVS) == (n_env == 300)
    step_all, _ = ring_kernels(OVM, NOISE_GIVEN, True, True)
    n_capped = 0
    n_steps = 40 if n_env < 100 else 12
    for _ in range(n_steps):
        noise = rng.normal(0, 0.5, (E, N))
        r.scratch_noise[:] = noise
        before = (r.position_m.copy(), r.speed_mps.copy(), r.accel_mps2.copy())
        step_all(r, d, ext, controlled, live, clock, RingStepParams(amin, amax, dt, hgap))
        for e in range(E):
            params = [
                getattr(p, f)[e].tolist()
                for f in ("tau_s", "beta_per_s", "s0_m", "time_gap_s", "v_free_mps", "length_m")
            ]
            rp, rv, ra, rc = brake_step_reference(
                before[0][e].tolist(), before[1][e].tolist(), params, ring_len[e], dt, amin, amax, hgap,
                controlled[e], ext[e], noise[e],
            )  # fmt: skip
            np.testing.assert_array_equal(r.capped[e], rc)
            if not live[e]:
                for now, old in zip((r.position_m, r.speed_mps, r.accel_mps2), before):
                    np.testing.assert_array_equal(now[e], old[e])
                continue
            n_capped += sum(rc)
            np.testing.assert_allclose(r.position_m[e], rp, rtol=0, atol=1e-9)
            np.testing.assert_allclose(r.speed_mps[e], rv, rtol=0, atol=1e-9)
            np.testing.assert_allclose(r.accel_mps2[e], ra, rtol=0, atol=1e-9)
    assert n_capped > 100  # the brake really bound (and did not everywhere)
    assert n_capped < 0.5 * n_steps * E * N


def test_capped_means_the_brake_lowered_the_acceleration_not_the_actuation_limit():
    """A human starting on an empty road wants more than amax: clipped, not braked (capped
    False, the defect that counted the OVM humans' starts as 15-22 % brake interventions);
    one closing fast on a stopped leader is braked (capped True, below what amax alone gives)."""
    from gsom_env.micro.laws import OVM
    from gsom_env.micro.ring import NOISE_NONE, RingStepParams, driver_arrays, new_ring_arrays, ring_kernels

    p = OVMParams.of(
        tau_s=np.full((2, 2), 1.0),
        beta_per_s=np.zeros((2, 2)),
        s0_m=np.full((2, 2), 2.0),
        time_gap_s=np.full((2, 2), 1.0),
        v_free_mps=np.full((2, 2), 30.0),
        length_m=np.full((2, 2), 5.0),
    )
    r = new_ring_arrays(2, 2, np.array([400.0, 400.0]))
    r.position_m[:] = [[0.0, 200.0], [0.0, 15.0]]  # env 1: vehicle 0 at 15 m/s, 10 m behind a stopped vehicle 1
    r.speed_mps[:] = [[0.0, 0.0], [15.0, 0.0]]
    step_all, _ = ring_kernels(OVM, NOISE_NONE, False, True)
    amin, amax, dt, hgap = -9.0, 4.0, 0.1, 2.0
    live, clock = np.ones(2, dtype=np.bool_), np.zeros(2, dtype=np.int64)
    no = np.zeros((2, 2), order="F")
    step_all(r, driver_arrays(p), no, no.astype(bool), live, clock, RingStepParams(amin, amax, dt, hgap))
    assert r.accel_mps2[0, 0] == pytest.approx(amax)  # OVM wants (30 - 0) / 1 = 30 m/s^2: the limit
    assert not r.capped[0].any()
    # env 1: the law asks (V(10 m) - 15) / 1 = -7 m/s^2; stopping 2 m behind needs more: the brake, at amin
    assert r.capped[1, 0] and not r.capped[1, 1]
    assert r.accel_mps2[1, 0] == pytest.approx(amin)


@pytest.mark.parametrize("n_env", [5, 260])
def test_every_env_step_equals_the_masked_step_with_all_live(rng, n_env):
    """``every_env`` (the simulator's loops, ``live`` unread) steps exactly as the masked step with
    every env live: the same bits, inlined (5 envs) and by column calls (260), with noise, AVs and
    the brake."""
    from gsom_env.micro.laws import OVM
    from gsom_env.micro.ring import NOISE_GIVEN, RingStepParams, driver_arrays, new_ring_arrays, ring_kernels

    state, p, ring_len = random_batch(rng, n_env=n_env, n_veh=7, ring=80.0)
    E, N = p.shape
    d = driver_arrays(p)
    controlled = np.asfortranarray(rng.random((E, N)) < 0.3)
    ext = np.asfortranarray(rng.uniform(-4, 2, (E, N)))
    sp = RingStepParams(-6.0, 3.0, 0.1, 2.0)
    runs = []
    for every in (False, True):
        r = new_ring_arrays(E, N, ring_len)
        r.position_m[:], r.speed_mps[:] = state.position_m, state.speed_mps
        step_all, _ = ring_kernels(OVM, NOISE_GIVEN, True, True, every)
        live = np.ones(E, dtype=np.bool_) if not every else np.zeros(E, dtype=np.bool_)  # unread with every_env
        clock = np.zeros(E, dtype=np.int64)
        noise_rng = np.random.default_rng(3)
        for _ in range(15):
            r.scratch_noise[:] = noise_rng.normal(0, 0.5, (E, N))
            step_all(r, d, ext, controlled, live, clock, sp)
        runs.append(r)
    assert runs[0].capped.any()  # the brake bound somewhere: its pass ran
    for f in ("position_m", "speed_mps", "accel_mps2", "gap_m", "min_gap_m", "step_distance_m", "capped"):
        np.testing.assert_array_equal(getattr(runs[1], f), getattr(runs[0], f), err_msg=f)


def test_pure_step_does_not_modify_inputs(rng):
    state, p, ring_len = random_batch(rng)
    before = state.copy()
    ring_step(state, p, ring_len, 0.1)
    np.testing.assert_array_equal(state.position_m, before.position_m)
    np.testing.assert_array_equal(state.speed_mps, before.speed_mps)


def test_ring_buffers_follow_every_change_between_steps(rng):
    """RingBuffers keeps one compiled handle on its arrays (gsom_env.micro.handle): a new array, new
    flags or a new dt given between steps must reach the next step, as in the pure ring_step."""
    from gsom_env.micro.ring import RingBuffers

    state, p, ring_len = random_batch(rng, n_env=4, n_veh=7)
    buf = RingBuffers(p, ring_len, -6.0, 3.0)
    s = buf.new_state()
    for dst, src in zip(
        (s.position_m, s.speed_mps, s.accel_mps2), (state.position_m, state.speed_mps, state.accel_mps2)
    ):
        dst[:] = src
    ref = state.copy()
    shape = ref.position_m.shape
    for step in range(12):
        dt = 0.1 if step < 4 else 0.05  # the step's scalars change (a new RingStepParams)
        kw = {}
        if step >= 6:  # new control arrays and flags, then values written in place
            if step == 6:
                buf.controlled = rng.random(shape) < 0.4
                buf.external_accel_mps2 = np.asfortranarray(rng.uniform(-3.0, 1.0, shape))
                buf.use_control = True
            if step == 9:
                buf.external_accel_mps2[:] = -2.0
            kw = {"controlled": buf.controlled, "external_accel_mps2": buf.external_accel_mps2.copy()}
        buf.step(s.position_m, s.speed_mps, s.accel_mps2, dt)
        ref, rep = ring_step(ref, p, ring_len, dt, accel_min_mps2=-6.0, accel_max_mps2=3.0, **kw)
        np.testing.assert_array_equal(s.position_m, ref.position_m)
        np.testing.assert_array_equal(s.speed_mps, ref.speed_mps)
        np.testing.assert_array_equal(s.accel_mps2, ref.accel_mps2)
        np.testing.assert_array_equal(buf.collided, rep.collided)
        np.testing.assert_array_equal(buf.collided, buf.min_gap_m < 0)


def test_ring_buffers_report_collisions():
    from gsom_env.micro.ring import RingBuffers

    p = OVMParams.of(
        tau_s=1.0, beta_per_s=0.5, s0_m=2.0, time_gap_s=1.0, v_free_mps=30.0, length_m=np.full((2, 4), 5.0)
    )
    buf = RingBuffers(p, np.array([200.0, 200.0]))
    s = buf.new_state()
    s.position_m[:] = [[0.0, 50.0, 100.0, 150.0], [0.0, 50.0, 100.0, 103.0]]  # env 1: a 3 m gap behind 5 m cars
    buf.step(s.position_m, s.speed_mps, s.accel_mps2, 0.1)
    assert buf.collided.tolist() == [False, True]


def test_simulate_equals_repeated_steps(rng):
    state, p, ring_len = random_batch(rng, n_env=3, n_veh=6)
    sim = simulate(state, p, ring_len, 0.05, 300, record_every=3)
    s = state
    for step in range(1, 301):
        s, _ = ring_step(s, p, ring_len, 0.05)
        if step % 3 == 0:
            np.testing.assert_allclose(sim.position_m[step // 3], s.position_m, rtol=0, atol=1e-12)
            np.testing.assert_allclose(sim.speed_mps[step // 3], s.speed_mps, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_uniform_equilibrium_is_a_fixed_point(name):
    sc = get_scenario(name)
    n = 20
    p = sc.params(n)
    v_star, gaps = ring_equilibrium(sc.ring_length_m, p)
    assert 0 < v_star < p.v_free_mps.min()
    pos = np.concatenate([[0.0], np.cumsum(gaps[:-1] + p.length_m[1:])])
    state = RingState(pos[None], np.full((1, n), v_star), np.zeros((1, n)))
    sim = simulate(state, p.broadcast((1, n)), sc.ring_length_m, 0.1, 5000)
    np.testing.assert_allclose(sim.speed_mps[-1], v_star, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.abs(sim.accel_mps2[-1]), 0, atol=1e-9)
    np.testing.assert_allclose(ring_gaps(sim.position_m[-1], p.length_m, sc.ring_length_m)[0], gaps, atol=1e-8)


@pytest.mark.parametrize("time_gap_s, overdamped", [(2.0, True), (1.2, False)])
def test_vehicle_behind_stopped_leader_stops_at_s0(time_gap_s, overdamped):
    # leader held at standstill (controlled, a = 0); follower starts at rest 150 m behind.
    # Near s0 the OVM approach is s'' + (1/tau + beta) s' + (s - s0) / (T tau) = 0: overdamped when
    # (1/tau + beta)^2 > 4 / (T tau). Overdamped: it creeps up to exactly s0. Underdamped: it
    # overshoots into s < s0 where V_opt = 0, so it stops a little inside s0.
    tau, beta = 1.0, 0.6
    assert ((1 / tau + beta) ** 2 > 4 / (time_gap_s * tau)) == overdamped
    p = OVMParams.of(tau_s=tau, beta_per_s=beta, s0_m=[5.0, 2.0], time_gap_s=time_gap_s, v_free_mps=30.0)
    L = 10_000.0
    state = RingState(np.array([[0.0, 155.0]]), np.zeros((1, 2)), np.zeros((1, 2)))
    sim = simulate(
        state, p.broadcast((1, 2)), L, 0.05, 20_000, controlled=np.array([[False, True]]), external_accel_mps2=0.0
    )
    gaps = sim.position_m[:, 0, 1] - sim.position_m[:, 0, 0] - 5.0
    assert sim.speed_mps[-1, 0, 0] == pytest.approx(0.0, abs=1e-6)
    assert sim.speed_mps[:, 0, 0].max() > 5  # it really drove up to the leader
    assert not sim.collided[0]
    if overdamped:
        assert gaps[-1] == pytest.approx(5.0, abs=1e-6)
        assert gaps.min() >= 5.0 - 1e-9
    else:
        assert 4.0 < gaps[-1] < 5.0


def test_ring_road_holds_its_vehicles():
    # sum of gaps + lengths is the ring length at every recorded step: no vehicle created or lost
    sc = get_scenario("hv_av1_hv_av2")
    n = 24
    sim = simulate(sc.initial_state(n), sc.params(n).broadcast((1, n)), sc.ring_length_m, 0.1, 6000, record_every=10)
    p = sim.params
    for r in range(sim.position_m.shape[0]):
        gaps = ring_gaps(sim.position_m[r], p.length_m, sc.ring_length_m)
        assert (gaps + p.length_m).sum() == pytest.approx(sc.ring_length_m, rel=1e-12)
    assert sim.speed_mps.min() >= 0


def test_collision_is_detected_and_reported():
    p = OVMParams.of(tau_s=1.0, beta_per_s=0.5, s0_m=2.0, time_gap_s=1.0, v_free_mps=30.0, length_m=np.full(4, 5.0))
    pos = np.array([[0.0, 20.0, 40.0, 60.0]])
    state = RingState(pos, np.full((1, 4), 5.0), np.zeros((1, 4)))
    controlled = np.array([[True, False, False, False]])
    sim = simulate(state, p.broadcast((1, 4)), 200.0, 0.1, 200, controlled=controlled, external_accel_mps2=8.0)
    assert sim.collided[0]
    assert sim.min_gap_m[0] < 0
    assert sim.first_collision_step[0] > 0
    new, rep = ring_step(sim.final_state, p, 200.0, 0.1)
    assert rep.collided[0] and rep.min_gap_m[0] < 0


def test_bad_inputs_raise_clear_errors(rng):
    p = OVMParams.of(tau_s=1.0, beta_per_s=0.5, s0_m=2.0, time_gap_s=1.0, v_free_mps=30.0, length_m=np.full(4, 5.0))
    state = RingState(np.array([[0.0, 6.0, 12.0, 18.0]]), np.zeros((1, 4)), np.zeros((1, 4)))
    with pytest.raises(ValueError, match="ring_length_m"):
        ring_step(state, p, 19.0, 0.1)
    with pytest.raises(ValueError, match="NaN"):
        ring_step(state, p, 100.0, 0.1, controlled=[[True, False, False, False]], external_accel_mps2=np.nan)
    with pytest.raises(ValueError, match="tau_s"):
        OVMParams.of(tau_s=0.0, beta_per_s=0.5, s0_m=2.0, time_gap_s=1.0, v_free_mps=30.0)
    with pytest.raises(ValueError, match="dt_s"):
        ring_step(state, p, 100.0, 0.0)
    with pytest.raises(ValueError, match="unknown scenario"):
        get_scenario("nope")


def test_string_stability_helpers():
    hv = get_scenario("hv")
    # analytic: HV unstable where 15 m < s* < 35 m, i.e. 15 < N < 30 on 600 m
    assert hv.unstable_range() == list(range(16, 30))
    # AV2 alone is stable: 1/T = 0.833 < 1/(2 tau) + beta = 1.1
    p2 = OVMParams.of(tau_s=1.0, beta_per_s=0.6, s0_m=5, time_gap_s=1.2, v_free_mps=30)
    assert string_stability_margin(10.0, p2) < 0
    # for identical vehicles the ring criterion has the sign of the per-vehicle margin
    for gap in (16.0, 20.0, 30.0):
        p = OVMParams.of(tau_s=1.7, beta_per_s=0.9, s0_m=15, time_gap_s=0.5, v_free_mps=40, length_m=np.full(10, 5.0))
        assert np.sign(ring_low_frequency_growth(np.full(10, gap), p)) == np.sign(string_stability_margin(gap, p)[0])
    assert set(get_scenario("hv_av1_hv_av2").unstable_range()) >= set(range(17, 30))


def test_unstable_appendix_c_ring_develops_waves_and_stable_one_does_not():
    sc = get_scenario("hv")
    n = 24
    assert sc.is_string_unstable(n)
    sim = simulate(sc.initial_state(n), sc.params(n).broadcast((1, n)), 600.0, 0.1, 9000, record_every=50)
    assert sim.speed_mps[-1].std() > 5.0
    # 12 HVs on 600 m: V_opt saturated at V_f -> stable, perturbation dies out
    assert not sc.is_string_unstable(12)
    sim = simulate(sc.initial_state(12), sc.params(12).broadcast((1, 12)), 600.0, 0.1, 9000, record_every=50)
    assert sim.speed_mps[-1].std() < 0.1
    assert v_opt(np.array([10.0]), 15.0, 0.5, 40.0)[0] == 0.0
