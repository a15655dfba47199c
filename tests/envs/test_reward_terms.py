"""The reward's term tables agree, each one-hot weight vector pays exactly its term, and the per-AV
reward is computed once in the kernel (equal to the env reward with one AV at any action_repeat)."""

import dataclasses

import numpy as np
import pytest

from gsom_env.envs.config import RewardWeights, make_env_config
from gsom_env.envs.core import RingCore
from gsom_env.envs.reward import REWARD_TERMS, TERM_DOCS, TERM_FUNCS

TINY = {"warmup_s": 10.0, "control_steps": 60, "cell_dt_s": 1.0, "ring_length_m": 230.0}


def test_the_term_tables_agree():
    fields = tuple(f.name for f in dataclasses.fields(RewardWeights))
    assert fields == REWARD_TERMS == tuple(TERM_DOCS)
    assert len(TERM_FUNCS) == len(REWARD_TERMS)
    assert tuple(make_env_config().reward_weights) == REWARD_TERMS
    for f in dataclasses.fields(RewardWeights):
        assert f.metadata["help"] == TERM_DOCS[f.name]


def _run(weights, seed=3, steps=40, repeat=1, avs=1):
    core = RingCore(2, {**TINY, "reward_weights": weights, "action_repeat": repeat, "num_avs": avs})
    core.seed(seed)
    core.reset()
    rng = np.random.default_rng(seed)
    rewards, terms, agent = [], [], []
    for _ in range(steps):
        core.step(rng.uniform(-0.5, 0.5, (2, core.slots)))
        rewards.append(core.reward.copy())
        terms.append(core.terms.copy())
        agent.append(core.agent_rewards())
        if core._ended.any():
            break
    return np.array(rewards), np.array(terms), np.array(agent)


def test_each_one_hot_weight_pays_exactly_its_term():
    ones = {t: 1.0 for t in REWARD_TERMS}
    _, all_terms, _ = _run(ones)
    for i, t in enumerate(REWARD_TERMS):
        w = {u: (2.5 if u == t else 0.0) for u in REWARD_TERMS}
        reward, terms, _ = _run(w)
        np.testing.assert_allclose(reward, 2.5 * all_terms[:, :, i], rtol=1e-12, atol=1e-14)
        others = np.delete(terms, i, axis=2)
        assert np.all(others == 0.0), t


@pytest.mark.parametrize("repeat", [1, 3])
def test_one_av_agent_reward_equals_the_env_reward(repeat):
    w = {t: 0.2 + 0.1 * i for i, t in enumerate(REWARD_TERMS)}
    reward, _, agent = _run(w, repeat=repeat, steps=15)
    np.testing.assert_allclose(agent[:, :, 0], reward, rtol=1e-12, atol=1e-12)


def test_multi_av_agent_rewards_differ_only_by_the_own_accel_term():
    w = {t: 0.2 + 0.1 * i for i, t in enumerate(REWARD_TERMS)}
    reward, terms, agent = _run(w, repeat=3, steps=10, avs=2)
    i = REWARD_TERMS.index("accel")
    shared = reward - terms[:, :, i]
    own = agent - shared[:, :, None]
    assert np.all(own <= 1e-12)  # the own term is a penalty
    np.testing.assert_allclose(own.mean(axis=2), terms[:, :, i], rtol=1e-9, atol=1e-12)


def _time_gap_reference(speed, gap, avs, iso_s=0.8, v_min=1.0):
    short = [max(0.0, iso_s - gap[j] / speed[j]) / iso_s if speed[j] > v_min else 0.0 for j in avs]
    return -float(np.mean(short))


def test_time_gap_term_pays_the_avs_shortfall_below_the_iso_gap():
    # full throttle with the speed_offset action closes the AVs' gaps below 0.8 s; the term must
    # equal the reference computed from the vehicles' state after every step, and be 0 at action -1
    cfg = {**TINY, "reward_weights": {t: (1.0 if t == "time_gap" else 0.0) for t in REWARD_TERMS}, "num_avs": 2}
    values = {}
    for a in (1.0, -1.0):
        core = RingCore(1, cfg)
        core.seed(5)
        core.reset()
        got = []
        for _ in range(60):
            core.step(np.full((1, core.slots), a))
            s = core.vehicle_state(0)
            ref = _time_gap_reference(s["speed_mps"], s["gap_m"], core.av_indices(0))
            assert core.terms[0, REWARD_TERMS.index("time_gap")] == pytest.approx(ref, abs=1e-12)
            got.append(ref)
            if core._ended.any():
                break
        values[a] = np.array(got)
    assert values[1.0].min() < -0.05  # tailgating is paid for
    assert np.all(values[-1.0] == 0.0)  # a cautious AV is not
