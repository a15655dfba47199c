import json

import numpy as np
import pytest
import torch

from agents.controllers import CONTROLLERS, FollowerStopper, make_controller
from agents.evaluate import aggregate, evaluate, fuel_rate_mlps
from agents.policies import load_policy
from gsom_env.envs.config import make_config, make_env_config


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def test_registry_names_and_unknown_controller():
    assert set(CONTROLLERS) == {
        "human",
        "zero",
        "random",
        "failsafe_only",
        "followerstopper",
        "pi_saturation",
        "av1",
        "av2",
        "acc",
    }
    with pytest.raises(ValueError, match="unknown controller 'bang_bang'; registered"):
        make_controller("bang_bang", make_config())


def test_followerstopper_command_regions_follow_stern_2018():
    fs = FollowerStopper(make_config(), u_mps=7.0)
    v, v_lead = np.array([5.0]), np.array([3.0])
    # dv- = -2: dx1 = 4.5 + 4 / 3, dx2 = 5.25 + 4 / 2, dx3 = 6 + 4 / 1
    dx1, dx2, dx3 = 4.5 + 4 / 3, 5.25 + 2.0, 6.0 + 4.0
    assert fs.command(v, v_lead, np.array([dx1 - 0.1]))[0] == 0.0
    mid = 0.5 * (dx1 + dx2)
    assert fs.command(v, v_lead, np.array([mid]))[0] == pytest.approx(3.0 * (mid - dx1) / (dx2 - dx1))
    upper = 0.5 * (dx2 + dx3)
    assert fs.command(v, v_lead, np.array([upper]))[0] == pytest.approx(3.0 + (7.0 - 3.0) * 0.5)
    assert fs.command(v, v_lead, np.array([dx3 + 1]))[0] == 7.0


def test_followerstopper_and_pi_reduce_waves_against_human():
    lengths = {"in_range": (260.0,), "out_of_range": ()}
    res = {
        p: evaluate("sugiyama22", p, episodes=2, lengths=lengths, progress=False)["aggregate"]
        for p in ("human", "followerstopper", "pi_saturation")
    }
    for p in ("followerstopper", "pi_saturation"):
        assert res[p]["speed_std_mps"]["mean"] < 0.5 * res["human"]["speed_std_mps"]["mean"]
        assert res[p]["collision"]["mean"] == 0.0
    assert res["pi_saturation"]["mean_speed_mps"]["mean"] > res["human"]["mean_speed_mps"]["mean"]


def test_evaluation_json_contract_and_intervals(tmp_path):
    from agents.protocol import PROTOCOL_VERSION
    from gsom_env.cli import main

    out = tmp_path / "eval.json"
    args = ["evaluate", "--task", "sugiyama22", "--policy", "acc", "--episodes", "2", "--json", str(out)]
    assert main(args + ["--test-seeds"]) == 0
    res = json.loads(out.read_text())
    assert len(res["episodes"]) == 2 * 5 and res["seeds"] == [1000, 1001] and res["seed_set"] == "test"
    assert res["protocol_version"] == PROTOCOL_VERSION and res["safe"] is True
    assert res["primary_score"] == pytest.approx(
        np.mean([e["score"] for e in res["episodes"] if e["range"] == "in_range"])
    )
    for m in ("mean_speed_mps", "speed_std_mps"):
        assert set(res["aggregate"][m]) == {"mean", "ci95"}
    assert {200.0, 300.0} <= {e["ring_length_m"] for e in res["episodes"]}
    agg = aggregate([{"mean_speed_mps": x} for x in (1.0, 2.0, 3.0)])
    assert agg["mean_speed_mps"]["mean"] == 2.0
    assert agg["mean_speed_mps"]["ci95"] == pytest.approx(4.302653 * 1.0 / np.sqrt(3), rel=1e-5)


def test_fuel_model_idles_and_grows_with_power():
    assert fuel_rate_mlps(0.0, 0.0) == pytest.approx(0.35)
    assert fuel_rate_mlps(10.0, 1.0) > fuel_rate_mlps(10.0, 0.0) > fuel_rate_mlps(5.0, 0.0)
    assert fuel_rate_mlps(10.0, -5.0) == pytest.approx(0.35)  # braking: idle only


def _tiny_ppo(tmp_path, obs="local", steps=2048):
    from agents.train import TrainConfig, train

    cfg = TrainConfig(
        task="sugiyama22",
        timesteps=steps,
        num_envs=4,
        eval_envs=2,
        eval_freq_steps=10**9,
        checkpoint_freq_steps=1024,
        n_steps=128,
        batch_size=256,
        n_epochs=2,
        env_config={"obs": obs, "control_steps": 200, "warmup_s": 10.0},
    )
    return train(cfg, tmp_path / "run", progress=False)


def test_training_saves_everything_and_resumes(tmp_path, monkeypatch):
    import tempfile

    system_tmp = tmp_path / "system_tmp"  # the run writes in its own folder only, not in the system's
    system_tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(system_tmp))
    monkeypatch.delenv("SB3_LOGDIR", raising=False)  # SB3's default logger would write there instead
    s = _tiny_ppo(tmp_path)
    run = tmp_path / "run"
    for f in ("policy.safetensors", "normalization.json", "config.json", "train_summary.json"):
        assert (run / f).exists()
    assert not list(run.rglob("*.zip")) and not list(run.rglob("*.pkl"))  # nothing pickled
    ckpts = sorted((run / "checkpoints").glob("step_*"))
    assert ckpts and all((c / "policy.safetensors").exists() and (c / "normalization.json").exists() for c in ckpts)
    assert list((run / "tb").iterdir())
    meta = json.loads((run / "config.json").read_text())
    assert meta["task"] == "sugiyama22" and meta["env_config"]["obs"] == "local"
    from agents.train import TrainConfig, train

    more = train(
        TrainConfig(
            task="sugiyama22",
            timesteps=4096,
            num_envs=4,
            eval_envs=2,
            eval_freq_steps=10**9,
            checkpoint_freq_steps=1024,
            n_steps=128,
            batch_size=256,
            n_epochs=2,
            env_config={"obs": "local", "control_steps": 200, "warmup_s": 10.0},
        ),
        run,
        resume=True,
        progress=False,
    )
    assert more["timesteps"] >= 4096 > s["timesteps"]
    assert "step_" in json.loads((run / "config.json").read_text())["resumed_from"]
    # torch's own compile cache (torchinductor_<user>, shared by every torch program) may appear
    assert not [p.name for p in system_tmp.iterdir() if not p.name.startswith("torchinductor_")]


def test_a_failed_resume_leaves_the_run_folder_exactly_as_it_was(tmp_path, capsys):
    """A checkpoint with NaN weights (or NaN optimizer state) is refused before any file of the run is
    written: config.json, the final policy and everything else stay byte for byte, and still load."""
    from agents.policy_io import POLICY_FORMAT, load_policy_folder
    from agents.train import latest_checkpoint
    from gsom_env.artifacts import load_tensors, save_tensors
    from gsom_env.cli import main

    _tiny_ppo(tmp_path, steps=1024)
    run = tmp_path / "run"
    ckpt = latest_checkpoint(run / "checkpoints")

    def snapshot():
        return {str(p.relative_to(run)): p.read_bytes() for p in sorted(run.rglob("*")) if p.is_file()}

    args = ["train", "--task", "sugiyama22", "--timesteps", "4096", "--num-envs", "4", "--out", str(run), "--resume"]
    args += ["--no-progress", "--config", json.dumps({"obs": "local", "control_steps": 200, "warmup_s": 10.0})]
    args += ["--train-config", json.dumps({"n_steps": 128, "batch_size": 256, "n_epochs": 2, "eval_envs": 2})]
    for name, fmt, what in (
        ("policy.safetensors", POLICY_FORMAT, "non-finite weights"),
        ("optimizer.safetensors", "gsom_env.optimizer/1", "non-finite values"),
    ):
        good = (ckpt / name).read_bytes()
        arrays, meta = load_tensors(ckpt / name, formats=(fmt,), what=name)
        key = sorted(k for k, v in arrays.items() if v.dtype.kind == "f")[0]
        arrays[key] = np.full_like(arrays[key], np.nan)
        save_tensors(ckpt / name, arrays, meta)
        before = snapshot()
        assert main(args) == 2
        err = capsys.readouterr().err
        assert what in err and err.count("\n") == 1, err
        assert snapshot() == before
        (ckpt / name).write_bytes(good)
    load_policy_folder(run)  # the run's final policy still loads
    assert "policy" in json.loads((run / "config.json").read_text())


def test_bad_policy_files_give_clear_errors(tmp_path):
    _tiny_ppo(tmp_path, obs="local")
    run = str(tmp_path / "run")
    cfg = make_config({"obs": "local+macro"})
    local = make_env_config({"obs": "local"}).obs_dim  # speed, relative speed, gap, own mean speed
    with pytest.raises(ValueError, match=f"expects observations of shape \\({local},\\)"):
        load_policy(run, cfg, obs_dim=21, slots=1)
    with pytest.raises(ValueError, match="trained on task 'sugiyama22', not 'hetero'"):
        load_policy(run, cfg, obs_dim=local, slots=1, task="hetero")
    with pytest.raises(ValueError, match="unknown policy"):
        load_policy(str(tmp_path / "nothing"), cfg, obs_dim=local, slots=1)
    # evaluate() takes the policy's own interface (obs "local" here) from its config.json ...
    one = {"in_range": (230.0,), "out_of_range": ()}
    res = evaluate(
        "sugiyama22", run, episodes=1, lengths=one, progress=False, config={"control_steps": 200, "warmup_s": 10.0}
    )
    assert res["config"]["obs"] == "local" and res["config"]["gap_scale_m"] == 270.0
    assert len(res["episodes"]) == 1 and np.isfinite(res["aggregate"]["mean_speed_mps"]["mean"])
    # ... and an explicit override of it still meets the clear error
    with pytest.raises(ValueError, match="expects observations of shape"):
        evaluate(
            "sugiyama22",
            run,
            episodes=1,
            lengths=one,
            progress=False,
            config={"obs": "local+macro", "control_steps": 200, "warmup_s": 10.0},
        )
    # a policy folder that declares physics other than the task's is refused, naming the key
    with pytest.raises(ValueError, match="sets warmup_s = 10.0, but task 'sugiyama22' fixes warmup_s = 75.0"):
        evaluate("sugiyama22", run, episodes=1, lengths=one, progress=False)


def test_learning_sanity_tiny_ppo_improves_return():
    """PPO on a small task must raise the mean episode return of its deterministic policy by at
    least 30 % over the untrained one. The task has an unambiguous optimum so the check does not hinge
    on one machine's float rounding: 6 vehicles on an 82 m ring (human equilibrium ~10 m/s), the AV
    sets its target speed (action 0 -> 7.5 m/s, a bottleneck) and the reward is the mean speed, so
    the optimum is "drive as fast as the leader allows" (+78 % here over seeds 0-7, each reaching it)."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger

    from gsom_env.envs.sb3 import RingMixedSB3VecEnv

    env_cfg = {
        "control_steps": 150,
        "warmup_s": 20.0,
        "obs": "local",
        "ring_length_m": 82.0,
        "num_vehicles": 6,
        "action_mode": "speed",
        "reward_weights": {"speed": 1.0, "wave": 0.0, "accel": 0.0, "collision": 10.0},
    }

    def mean_return(model):
        venv = RingMixedSB3VecEnv(8, config=env_cfg, seed=123)
        obs = venv.reset()
        total = np.zeros(8)
        for _ in range(150):
            act, _ = model.predict(obs, deterministic=True)
            obs, r, d, _ = venv.step(act)
            total += r
        return total.mean()

    venv = RingMixedSB3VecEnv(8, config=env_cfg, seed=0)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=150,
        batch_size=300,
        n_epochs=5,
        learning_rate=1e-3,
        seed=0,
        device="cpu",
        policy_kwargs={"net_arch": [32, 32]},
    )
    model.set_logger(Logger(None, []))  # SB3's default logger makes a folder in the system temp dir
    before = mean_return(model)
    model.learn(total_timesteps=8 * 150 * 20)
    after = mean_return(model)
    assert after > 1.3 * before, (before, after)


def test_residual_on_pi_zero_residual_is_pi_and_trained_residual_evaluates(tmp_path):
    """ResidualVecEnv with a zero residual drives exactly as PI with saturation; a (tiny) trained
    residual policy runs through the evaluation protocol with its base controller."""
    from agents.residual import ResidualVecEnv
    from agents.train import TrainConfig, train
    from gsom_env.envs.sb3 import RingMixedSB3VecEnv

    short = {"control_steps": 120, "warmup_s": 10.0}
    cfg = make_config(short)
    plain = RingMixedSB3VecEnv(3, config=short, seed=5)
    pi = make_controller("pi_saturation", cfg, obs_dim=plain.observation_space.shape[0], slots=1)
    wrapped = ResidualVecEnv(RingMixedSB3VecEnv(3, config=short, seed=5), cfg, residual_mps=2.0)
    o1, o2 = plain.reset(), wrapped.reset()
    for _ in range(120):
        o1, *_ = plain.step(pi(o1))
        o2, *_ = wrapped.step(np.zeros((3, 1), np.float32))
        np.testing.assert_array_equal(o1, o2)
    # from the same state, a positive residual drives faster than PI does (the failsafe may cap it)
    up = ResidualVecEnv(RingMixedSB3VecEnv(3, config=short, seed=5), cfg, residual_mps=2.0)
    zero = ResidualVecEnv(RingMixedSB3VecEnv(3, config=short, seed=5), cfg, residual_mps=2.0)
    up.reset(), zero.reset()
    v_up, v_zero = up.step(np.ones((3, 1), np.float32))[0][:, 0], zero.step(np.zeros((3, 1), np.float32))[0][:, 0]
    assert (v_up >= v_zero).all() and (v_up > v_zero).any()

    tc = TrainConfig(
        task="sugiyama22",
        timesteps=1024,
        num_envs=4,
        eval_envs=2,
        eval_freq_steps=10**9,
        checkpoint_freq_steps=10**9,
        n_steps=128,
        batch_size=256,
        n_epochs=1,
        residual_on="pi_saturation",
        residual_mps=1.0,
        env_config={"control_steps": 120, "warmup_s": 10.0},
    )
    train(tc, tmp_path / "res", progress=False)
    res = evaluate(
        "sugiyama22",
        str(tmp_path / "res"),
        episodes=1,
        progress=False,
        lengths={"in_range": (240.0,), "out_of_range": ()},
        config={"control_steps": 120, "warmup_s": 10.0},  # the physics it was trained on (a research variant)
    )
    assert res["aggregate"]["collision"]["mean"] == 0.0 and res["physics_overrides"]
    from agents.residual import ResidualPolicy

    dim = make_env_config(short).obs_dim
    pol = load_policy(str(tmp_path / "res"), make_config(short), obs_dim=dim, slots=1)
    assert isinstance(pol, ResidualPolicy)
    with pytest.raises(ValueError, match="residual policies are built on"):
        ResidualVecEnv(RingMixedSB3VecEnv(1, config=short), cfg, base="followerstopper")


def test_leaderboard_json_and_markdown_contract(tmp_path, tiny_protocol):
    from agents.leaderboard import run_leaderboard

    _tiny_ppo(tmp_path, obs="local", steps=512)
    registry = tmp_path / "policies.json"
    registry.write_text(
        json.dumps(
            [
                {
                    "name": "tiny_ppo",
                    "path": str(tmp_path / "run"),
                    "task": "sugiyama22",
                    "command": "gsom-env train ... (test)",
                    "seed": 0,
                }
            ]
        )
    )
    entries = run_leaderboard(tmp_path / "lb", registry=registry, tasks=["sugiyama22"], progress=False)
    assert {e["name"] for e in entries} == set(CONTROLLERS) | {"tiny_ppo"}
    saved = json.loads((tmp_path / "lb" / "leaderboard.json").read_text())
    for e in saved:
        assert {
            "name",
            "policy",
            "task",
            "metrics",
            "seeds",
            "code_version",
            "command",
            "by_length",
            "protocol_version",
            "budget",
            "safe",
            "primary_score",
            "rank",
        } <= set(e)
        assert set(e["metrics"]["mean_speed_mps"]) == {"mean", "ci95"} and e["seeds"]["test"] == [1000, 1001]
        assert e["protocol_version"] == tiny_protocol.PROTOCOL_VERSION and e["episodes_per_length"] == 2
        assert e["preview"] is False and isinstance(e["rank"], int)
    ranks = sorted(saved, key=lambda e: e["rank"])
    safe = [e["safe"] for e in ranks]
    assert safe == sorted(safe, reverse=True)  # every safe entry above every unsafe one
    scores = [e["primary_score"] for e in ranks if e["safe"]]
    assert scores == sorted(scores, reverse=True)
    trained = next(e for e in saved if e["name"] == "tiny_ppo")
    assert trained["kind"] == "trained" and trained["config"]["obs"] == "local"
    assert (
        trained["budget"]["decisions"] >= 512 and trained["budget"]["simulator_steps"] == trained["budget"]["decisions"]
    )
    md = (tmp_path / "lb" / "leaderboard.md").read_text()
    assert "## sugiyama22" in md and "| tiny_ppo | trained |" in md and "300 m (v_eq" in md
    assert (tmp_path / "lb" / "pareto_sugiyama22.png").stat().st_size > 5000
    from gsom_env.errors import OutputError

    with pytest.raises(OutputError, match="--force"):
        run_leaderboard(tmp_path / "lb", registry=registry, tasks=["sugiyama22"], progress=False)


def test_committed_policies_load_and_drive_through_the_protocol():
    """Every policy of results/policies.json loads with its own interface and drives the ring."""
    from pathlib import Path

    from agents.protocol import LENGTHS

    root = Path(__file__).resolve().parents[2]
    registry = json.loads((root / "results" / "policies.json").read_text())
    assert {"ppo_sugiyama22", "ppo_paper600", "ppo_hetero"} <= {e["name"] for e in registry}
    for e in registry:
        res = evaluate(
            e["task"],
            str(root / e["path"]),
            episodes=1,
            progress=False,
            config={"control_steps": 100},
            lengths={"in_range": LENGTHS[e["task"]]["in_range"][:1], "out_of_range": ()},
        )
        assert res["aggregate"]["collision"]["mean"] == 0.0, e["name"]
        assert res["aggregate"]["mean_speed_mps"]["mean"] > 0.0
        assert e["command"].startswith("gsom-env train --task")


def test_demo_space_time_covers_the_control_period_whatever_the_action_repeat():
    """The demo records one state per step() call: with action_repeat 10 (the committed policy)
    a record is 1 s apart, so the diagram's time axis must still span the 300 s of control."""
    from agents.demo import _episode, committed_policy
    from gsom_env.envs.config import make_config

    path = committed_policy()
    assert path is not None, "models/ppo_sugiyama22 is committed with the repository"
    cfg = make_config({}, "sugiyama22")
    for name, p in (("pi_saturation", None), ("ppo", path)):
        r = _episode(name, p)
        assert len(r["pos"]) * r["dt"] == pytest.approx(cfg["control_steps"] * cfg["dt_s"], rel=1e-9), name


def test_a_folder_of_pickles_only_is_refused_naming_them_and_the_opt_in(tmp_path):
    from agents.policies import policy_kind
    from gsom_env.errors import GsomError

    (tmp_path / "vecnormalize.pkl").write_bytes(b"\x80\x04K\x01.")
    with pytest.raises(GsomError, match=r"vecnormalize\.pkl.*never loaded on their own.*--trust-pickle"):
        policy_kind(str(tmp_path))


def test_evaluate_without_json_prints_the_per_length_table(capsys, tmp_path, monkeypatch):
    from gsom_env.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["evaluate", "--task", "sugiyama22", "--policy", "acc", "--episodes", "1"]) == 0
    captured = capsys.readouterr()
    out = captured.out
    assert "| ring (m) | range | mean speed (m/s) |" in out and "| 245 | in_range |" in out
    # the development seeds by default, and it says so; the test seeds only when asked
    assert "development seeds 100-100" in out and "seeds: development 100-100" in captured.err
    assert main(["evaluate", "--task", "sugiyama22", "--policy", "acc", "--episodes", "1", "--test-seeds"]) == 0
    captured = capsys.readouterr()
    assert "test seeds 1000-1000" in captured.out and "never tune" in captured.err
    assert main(["evaluate", "--task", "sugiyama22", "--policy", "acc", "--episodes", "11", "--test-seeds"]) == 2
    assert "there are 10 test seeds" in capsys.readouterr().err
    assert json.loads(out.strip().splitlines()[-1])["safe"] is True
    assert list(tmp_path.iterdir()) == []  # nothing written without --json


def test_train_recipe_flag_starts_from_the_committed_recipe_and_flags_win(tmp_path, monkeypatch, capsys):
    """`gsom-env train --recipe sugiyama22` trains with the recipe's env and PPO settings (the one
    documented command that reaches PI's speed); --config, --env.<field> and --train-config win."""
    import agents.train as agents_train
    from agents.recipes import SUGIYAMA22
    from gsom_env.cli import main

    seen = {}
    monkeypatch.setattr(agents_train, "train", lambda cfg, out, **kw: seen.setdefault("cfg", cfg) and {"ok": 1})
    base = ["train", "--task", "paper600", "--multi-agent", "--timesteps", "1000", "--out", str(tmp_path / "r")]
    assert main([*base, "--recipe", "sugiyama22"]) == 0
    cfg = seen.pop("cfg")
    assert cfg.env_config == SUGIYAMA22["env_config"] and cfg.num_envs == SUGIYAMA22["num_envs"]
    assert (cfg.task, cfg.multi_agent, cfg.timesteps) == ("paper600", True, 1000)
    for k, v in SUGIYAMA22["train_config"].items():
        assert getattr(cfg, k) == v, k
    over = ["--recipe", "sugiyama22", "--env.action_repeat", "5", "--train-config", '{"gamma": 0.9}', "--num-envs", "8"]
    assert main([*base, *over]) == 0
    cfg = seen.pop("cfg")
    assert cfg.env_config["action_repeat"] == 5 and cfg.env_config["action_mode"] == "pi_residual"
    assert cfg.gamma == 0.9 and cfg.num_envs == 8 and cfg.n_steps == SUGIYAMA22["train_config"]["n_steps"]
    assert main(base) == 0 and seen.pop("cfg").num_envs == 32  # no recipe: the plain defaults
    # a partial reward_weights override changes that weight only (merged key by key, as the env config does)
    assert main([*base, "--recipe", "sugiyama22", "--env.reward_weights", '{"time_gap": 0.0}']) == 0
    w = seen.pop("cfg").env_config["reward_weights"]
    assert w == {**SUGIYAMA22["env_config"]["reward_weights"], "time_gap": 0.0}
    assert SUGIYAMA22["env_config"]["reward_weights"]["time_gap"] == 2.0  # the recipe itself is untouched
    rl = ["train", "--backend", "rllib", "--task", "paper600", "--timesteps", "1000", "--out", str(tmp_path / "x")]
    assert main([*rl, "--num-envs", "8"]) == 2
    assert "--num-envs is a Stable-Baselines3 setting" in capsys.readouterr().err
