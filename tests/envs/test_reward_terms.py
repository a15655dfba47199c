"""The reward's term tables agree, each one-hot weight vector pays exactly its term, and the per-AV
reward is computed once in the kernel (equal to the env reward with one AV at any action_repeat;
the AV-mean terms per AV, averaging to the env reward)."""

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


OWN_TERMS = ("accel", "failsafe", "action", "time_gap")  # means over the AVs: per-AV in the agent reward


def test_multi_av_agent_rewards_share_the_system_terms_and_average_to_the_reward():
    w = {t: 0.2 + 0.1 * i for i, t in enumerate(REWARD_TERMS)}
    reward, terms, agent = _run(w, repeat=3, steps=10, avs=2)
    own = [REWARD_TERMS.index(t) for t in OWN_TERMS]
    shared = reward - terms[:, :, own].sum(axis=2)
    per_av = agent - shared[:, :, None]
    assert np.all(per_av <= 1e-12)  # the own terms are penalties
    # the mean over the AVs of their own terms is the env's (means over the AVs) ...
    np.testing.assert_allclose(per_av.mean(axis=2), terms[:, :, own].sum(axis=2), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(agent.mean(axis=2), reward, rtol=1e-9, atol=1e-12)
    # ... and the AVs' rewards differ (each is paid for its own driving)
    assert np.any(np.abs(agent[:, :, 0] - agent[:, :, 1]) > 1e-9)


def test_an_av_is_paid_for_its_own_time_gap_not_the_fleets():
    """Two AVs, one tailgating: with only the time_gap weight, the close follower's reward carries
    its whole shortfall and the other's none (the env reward is their mean)."""
    w = {t: (1.0 if t == "time_gap" else 0.0) for t in REWARD_TERMS}
    core = RingCore(1, {**TINY, "reward_weights": w, "num_avs": 2})
    core.seed(5)
    core.reset()
    seen = False
    for _ in range(60):
        core.step(np.array([[1.0, -1.0]]))  # slot 0 closes in, slot 1 holds back
        s = core.vehicle_state(0)
        ag = core.agent_rewards()[0]
        for q, j in enumerate(core.av_indices(0)):
            assert ag[q] == pytest.approx(_time_gap_reference(s["speed_mps"], s["gap_m"], [j]), abs=1e-12)
        seen |= bool(ag[0] < -0.05 and ag[1] == 0.0)
        if core._ended.any():
            break
    assert seen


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
