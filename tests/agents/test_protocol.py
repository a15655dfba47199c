"""Protocol v2: the baselines are what they claim, a Python controller is submitted with one
command and appears ranked, checkpoints evaluate with their normalisation."""

import json
import sys

import numpy as np
import pytest

from agents.evaluate import TIME_GAP_HIST_KEY, evaluate, run_episodes
from agents.protocol import LENGTHS, PROTOCOL_VERSION, entry_safety, episode_score
from gsom_env.cli import main
from gsom_env.envs.config import make_config, make_env_config
from gsom_env.envs.core import RingCore

SHORT = {"control_steps": 300}


@pytest.mark.parametrize("task", list(LENGTHS))
def test_human_is_the_all_human_ring_and_never_collides(task):
    L = LENGTHS[task]["in_range"][0]
    res = evaluate(task, "human", episodes=2, lengths={"in_range": (L,)}, config=SHORT, progress=False, test_seeds=True)
    assert res["seeds"] == [1000, 1001] and res["seed_set"] == "test"
    assert res["collision_episodes"] == 0 and res["aggregate"]["collision"]["mean"] == 0.0
    assert res["safety_class"] in ("safe", "relies_on_failsafe")  # OVM humans lean on their emergency brake
    hi = make_config({}, task)["ring_length_m"]
    cap = max(L, float(np.max(hi)))
    core = RingCore(2, make_config({**SHORT, "av_policy": "human", "max_ring_length_m": cap}, task))
    core.seed_each([1000, 1001])
    core.reset(options={"ring_length_m": L})
    for _ in range(SHORT["control_steps"]):
        core.step(np.zeros((2, core.slots)))
    for e, ep in enumerate(res["episodes"]):
        assert ep["mean_speed_mps"] == pytest.approx(core.episode_summary(e)["mean_speed_mps"], rel=1e-12)
        assert ep["score"] == pytest.approx(
            episode_score(ep["mean_speed_mps"], ep["speed_std_mps"], ep["equilibrium_speed_mps"])
        )


def test_zero_and_random_baselines_are_safe_and_seeded():
    one = {"in_range": (245.0,)}
    r1 = evaluate("sugiyama22", "random", episodes=2, lengths=one, config=SHORT, progress=False)
    r2 = evaluate("sugiyama22", "random", episodes=2, lengths=one, config=SHORT, progress=False)
    assert r1["episodes"] == r2["episodes"] and r1["collision_episodes"] == 0
    z = evaluate("sugiyama22", "zero", episodes=1, lengths=one, config=SHORT, progress=False)
    assert z["collision_episodes"] == 0 and z["safety_class"] != "unsafe" and z["protocol_version"] == PROTOCOL_VERSION
    assert z["physics_overrides"] == {"control_steps": 300}  # a short research variant, said so


CONTROLLER = '''
import numpy as np


def slow_down(obs):
    """obs -> action for one observation: a gentle brake when close."""
    return np.array([-0.2 if obs[2] < 0.03 else 0.1])


class Follower:
    def __init__(self, config):
        self.v_max = 15.0

    def act(self, obs):
        obs = np.atleast_2d(obs)
        return (obs[:, 1:2] * 5.0).clip(-1, 1)
'''


def test_a_python_controller_is_submitted_with_one_command_and_ranked(tmp_path, monkeypatch, capsys, tiny_protocol):
    (tmp_path / "mycontrol.py").write_text(CONTROLLER)
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "board"
    for spec, name in (
        ("mycontrol:slow_down", "slow_down"),
        (str(tmp_path / "mycontrol.py") + ":Follower", "follower"),
    ):
        assert (
            main(
                [
                    "submit",
                    "--task",
                    "sugiyama22",
                    "--policy",
                    spec,
                    "--name",
                    name,
                    "--out",
                    str(out),
                ]
            )
            == 0
        ), capsys.readouterr().err
    board = json.loads((out / "leaderboard.json").read_text())
    names = {e["name"]: e for e in board if e["task"] == "sugiyama22"}
    assert {"slow_down", "follower", "human", "pi_saturation", "zero", "random"} <= set(names)
    ranks = sorted(e["rank"] for e in names.values() if "rank" in e)
    assert ranks == list(range(1, len(ranks) + 1))
    assert names["slow_down"]["kind"] == "python" and names["slow_down"]["protocol_version"] == PROTOCOL_VERSION
    assert names["slow_down"]["isolation"]["process"] is True and names["slow_down"]["rank"] is not None
    md = (out / "leaderboard.md").read_text()
    assert "| slow_down | python |" in md and "| follower | python |" in md
    sys.modules.pop("mycontrol", None)


def test_checkpoints_evaluate_with_their_normalisation_or_are_refused(tmp_path):
    from agents.policies import load_policy
    from agents.train import TrainConfig, train

    cfg = TrainConfig(
        task="sugiyama22",
        timesteps=1024,
        num_envs=4,
        eval_envs=2,
        eval_freq_steps=512,
        checkpoint_freq_steps=512,
        n_steps=128,
        batch_size=256,
        n_epochs=1,
        env_config={"obs": "local", "control_steps": 100, "warmup_s": 5.0},
    )
    train(cfg, tmp_path / "run", progress=False)
    ckpt = sorted((tmp_path / "run" / "checkpoints").glob("step_*"))[-1]
    env_cfg = make_config({"obs": "local"})
    dim = make_env_config({"obs": "local"}).obs_dim  # speed, relative speed, gap, own mean speed
    pol = load_policy(str(ckpt), env_cfg, obs_dim=dim, slots=1)
    assert pol.norm is not None and np.allclose(
        pol.norm.mean, json.loads((ckpt / "normalization.json").read_text())["obs_mean"]
    )
    for folder in (ckpt, tmp_path / "run" / "best"):
        (folder / "normalization.json").unlink()
        with pytest.raises(ValueError, match="normalization.json is missing"):
            load_policy(str(folder), env_cfg, obs_dim=dim, slots=1)
    jobs = [("in_range", 230.0, 1000)]
    eps = run_episodes("sugiyama22", str(tmp_path / "run"), jobs, {"obs": "local", "control_steps": 50})
    assert eps[0]["steps"] == 50


@pytest.mark.parametrize("policy", ["human", "pi_saturation"])
def test_pooled_time_gap_histogram_holds_every_time_gap_of_the_episode(policy):
    """The entry's pooled time-gap percentile reads each episode's histogram: it must hold every AV
    time gap the episode counted, the last steps' included (the kernel counts bins in batches of
    state.TIME_GAP_PENDING), so the final seconds of an episode are not outside the safety verdict."""
    jobs = [("in_range", 230.0, 1000), ("in_range", 245.0, 1001)]
    eps = run_episodes("sugiyama22", policy, jobs, {"control_steps": 75}, with_hists=True, isolate=False)
    for ep in eps:
        h = ep[TIME_GAP_HIST_KEY]
        assert ep["time_gap_steps"] % 32 != 0  # a batch is pending at the episode's end
        assert h.sum() == ep["time_gap_steps"]
        assert entry_safety([ep], h)["time_gap_p5_s"] == pytest.approx(ep["time_gap_p5_s"], abs=1e-12)
