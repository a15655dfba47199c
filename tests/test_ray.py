"""Ray as the scale-out engine (agents.ray_backend, the study's and leaderboard's --backend ray), RLlib
training (gsom-env train --backend rllib) and the Ray Tune example. Never skipped: the [ray] extra is
part of the test set-up (Makefile). One local 2-CPU Ray instance per test process."""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from agents.ray_backend import map_jobs, ray_session
from gsom_env.cli import main
from gsom_env.envs.config import make_env_config
from gsom_env.errors import GsomError

ROOT = Path(__file__).resolve().parents[1]
SHORT = {"control_steps": 300, "warmup_s": 20.0}
TINY_RL = {"train_batch_size": 200, "minibatch_size": 100, "num_epochs": 2, "hidden": [16, 16], "eval_episodes": 1}
RL_ENV = {"num_avs": 2, "control_steps": 100, "warmup_s": 10.0}


@pytest.fixture(scope="module")
def ray_local():
    with ray_session(num_cpus=2) as ray:
        yield ray


def _slow_square(i, delay):
    time.sleep(delay)
    return {"i": i, "square": i * i, "pid": os.getpid()}


def _fails(i):
    if i == 2:
        raise GsomError(f"job {i} refuses")
    return i


def _without_run(path):
    d = json.loads(Path(path).read_text())
    d.pop("run")
    return d


def test_map_jobs_keeps_input_order_runs_in_workers_and_reraises(ray_local):
    args = [(i, 0.3 * (3 - i)) for i in range(4)]  # the first job finishes last
    seen = []
    out = map_jobs(_slow_square, args, on_result=lambda i, r: seen.append(i))
    assert [r["i"] for r in out] == [0, 1, 2, 3] and [r["square"] for r in out] == [0, 1, 4, 9]
    assert sorted(seen) == [0, 1, 2, 3]  # every result reported once, as it came (completion order)
    assert all(r["pid"] != os.getpid() for r in out)
    assert map_jobs(_slow_square, []) == []
    with pytest.raises(GsomError, match="job 2 refuses"):
        map_jobs(_fails, [(i,) for i in range(4)])


def test_study_ray_backend_gives_the_local_numbers(ray_local, tmp_path, capsys):
    args = [
        "study",
        "--task",
        "hetero",
        "--av-share",
        "0,0.2,0.5",
        "--human-spread",
        "0,1",
        "--policy",
        "human,pi_saturation",
        "--episodes",
        "2",
        "--lengths",
        "400,480",
        "--pool-lengths",
        "--config",
        json.dumps(SHORT),
        "--no-progress",
    ]
    assert main(args + ["--out", str(tmp_path / "A")]) == 0
    assert main(args + ["--out", str(tmp_path / "B"), "--backend", "ray"]) == 0
    a, b = _without_run(tmp_path / "A" / "study.json"), _without_run(tmp_path / "B" / "study.json")
    assert a == b and len(a["points"]) == 2 * 2 * 3 * 2
    assert {q["ring_length_m"] for q in a["paired"]} == {400.0, 480.0, "pooled"}
    ra = json.loads((tmp_path / "A" / "study.json").read_text())["run"]
    rb = json.loads((tmp_path / "B" / "study.json").read_text())["run"]
    assert (ra["backend"], rb["backend"]) == ("local", "ray") and rb["tasks"] > ra["jobs"] == ra["tasks"]
    for d in ("A", "B"):
        assert sorted(p.name for p in (tmp_path / d).glob("*.png")) == [
            "fd_0_human.png",
            "fd_1_pi_saturation.png",
            "impact_spread_0.png",
            "impact_spread_1.png",
            "paired_spread_0.png",
            "paired_spread_1.png",
        ]
        assert (tmp_path / d / "study.md").read_text().count("± ") > 50


def test_study_target_width_on_ray_gives_the_local_rounds(ray_local, tmp_path):
    args = [
        "study",
        "--task",
        "sugiyama22",
        "--av-share",
        "0.05",
        "--policy",
        "human,pi_saturation",
        "--lengths",
        "245",
        "--target-ci95",
        "1e-6",
        "--episodes",
        "2",
        "--batch-episodes",
        "1",
        "--max-episodes",
        "3",
        "--config",
        json.dumps(SHORT),
        "--no-progress",
    ]
    assert main(args + ["--out", str(tmp_path / "A")]) == 0
    assert main(args + ["--out", str(tmp_path / "B"), "--backend", "ray"]) == 0
    a = _without_run(tmp_path / "A" / "study.json")
    assert a == _without_run(tmp_path / "B" / "study.json")
    assert a["stopping"]["stopped"] == "max_episodes" and [r["episodes"] for r in a["stopping"]["rounds"]] == [2, 3]


def test_study_ray_backend_ships_calibrated_populations_by_content(ray_local, tmp_path):
    from tests.agents.test_study import drivers_table

    path = tmp_path / "drivers.csv"
    drivers_table().to_csv(path, index=False)
    args = [
        "study",
        "--task",
        "hetero",
        "--av-share",
        "0,0.5",
        "--human-spread",
        "0,1",
        "--policy",
        "human",
        "--drivers",
        str(path),
        "--av-drivers",
        str(path),
        "--lengths",
        "440",
        "--episodes",
        "2",
        "--config",
        json.dumps(SHORT),
        "--no-progress",
    ]
    assert main(args + ["--out", str(tmp_path / "A")]) == 0
    assert main(args + ["--out", str(tmp_path / "B"), "--backend", "ray"]) == 0
    a = _without_run(tmp_path / "A" / "study.json")
    assert a == _without_run(tmp_path / "B" / "study.json")
    assert a["populations"]["humans"]["rows"] == 12 and a["populations"]["avs"]["rows"] == 6


@pytest.mark.slow
def test_leaderboard_ray_backend_gives_the_local_entries(ray_local, tmp_path):
    from agents.leaderboard import run_leaderboard

    reg = tmp_path / "none.json"
    local = run_leaderboard(tmp_path / "L", registry=reg, episodes=1, tasks=["sugiyama22"], progress=False)
    remote = run_leaderboard(tmp_path / "R", registry=reg, episodes=1, tasks=["sugiyama22"], backend="ray")
    assert len(list((tmp_path / "R" / ".cache").rglob("*.json"))) == 9  # the workers filled their cache

    def results(entries):  # everything but the code stamps (taken when each entry ran: a tree being edited moves them)
        return [{k: v for k, v in e.items() if k not in ("code_version", "code_hash")} for e in entries]

    assert len(local) == 9 and all("metrics" in e and e["code_hash"] for e in local + remote)
    assert results(local) == results(remote)
    assert results(json.loads((tmp_path / "L" / "leaderboard.json").read_text())) == results(
        json.loads((tmp_path / "R" / "leaderboard.json").read_text())
    )


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for_port(port: int, seconds: float) -> None:
    deadline = time.time() + seconds
    while time.time() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.5)
    raise AssertionError(f"the Ray head did not open port {port} within {seconds} s")


@pytest.mark.slow
def test_study_on_an_existing_cluster_through_address(tmp_path):
    """`ray start --head` as a one-node cluster; the CLI joins it with --address (a separate process)."""
    port = _free_port()
    ray_bin = Path(sys.executable).parent / "ray"
    temp = tempfile.mkdtemp(prefix="gr", dir="/tmp")  # short: Ray's socket paths must stay under 107 characters
    head = subprocess.Popen(
        [
            str(ray_bin),
            "start",
            "--head",
            "--block",
            f"--port={port}",
            "--num-cpus=1",
            "--include-dashboard=false",
            f"--temp-dir={temp}",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    gsom = str(Path(sys.executable).parent / "gsom-env")
    args = [
        "study",
        "--task",
        "sugiyama22",
        "--av-share",
        "0,0.1",
        "--policy",
        "pi_saturation",
        "--episodes",
        "2",
        "--lengths",
        "drawn",
        "--config",
        json.dumps(SHORT),
        "--no-progress",
    ]
    try:
        _wait_for_port(port, 120)
        time.sleep(3)  # the raylet registers after the GCS opens its port
        r = subprocess.run(
            [gsom, *args, "--out", str(tmp_path / "B"), "--backend", "ray", "--address", f"127.0.0.1:{port}"],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=240,
        )
        assert r.returncode == 0, r.stderr[-2000:]
    finally:
        os.killpg(head.pid, signal.SIGTERM)
        head.wait(timeout=60)
        shutil.rmtree(temp, ignore_errors=True)
    assert main(args + ["--out", str(tmp_path / "A")]) == 0
    assert _without_run(tmp_path / "A" / "study.json") == _without_run(tmp_path / "B" / "study.json")
    run = json.loads((tmp_path / "B" / "study.json").read_text())["run"]
    assert run["address"] == f"127.0.0.1:{port}" and run["backend"] == "ray"


# ----------------------------------------------------------------------------------------- RLlib
def test_rllib_training_exports_a_policy_that_matches_the_rlmodule_and_drives(ray_local, tmp_path, capsys):
    import torch

    from agents.rllib_train import RLlibConfig, RLlibPolicy, build_ppo_config, export_policy
    from gsom_env.envs.multiagent import RingMultiAgentEnv

    cfg = RLlibConfig(task="paper600", timesteps=200, env_config=RL_ENV, **{**TINY_RL, "hidden": (16, 16)})
    algo = build_ppo_config(cfg).build_algo()
    try:
        res = algo.train()
        assert res["num_env_steps_sampled_lifetime"] >= 200
        module = algo.get_module("shared")
        dim = make_env_config(RL_ENV, "paper600").slot_dim
        export_policy(
            module, tmp_path / "policy_shared", policy_id="shared", agents=["av_0", "av_1"], obs_dim=dim, meta={}
        )
        pol = RLlibPolicy.load(tmp_path)
        obs = np.random.default_rng(0).uniform(-1, 1, (64, dim)).astype(np.float32)
        with torch.no_grad():
            ref = module.forward_inference({"obs": torch.from_numpy(obs)})["action_dist_inputs"][:, 0].numpy()
        ours = np.stack([pol.act("av_0", o)[0] for o in obs])
        np.testing.assert_allclose(ours, np.clip(ref, -1, 1), atol=1e-5)
        assert np.ptp(ours) > 0  # not a constant
    finally:
        algo.stop()
    env = RingMultiAgentEnv(config=RL_ENV, task="paper600")
    o, _ = env.reset(seed=3)
    steps = 0
    while env.agents:
        o, r, *_ = env.step({a: pol.act(a, v) for a, v in o.items()})
        steps += 1
    assert steps == 100 and np.isfinite(env.core.episode_summary(0)["mean_speed_mps"])


def test_train_backend_rllib_cli_writes_safe_policies_and_evaluates(ray_local, tmp_path, capsys):
    from agents.rllib_train import RLlibPolicy

    out = tmp_path / "rl"
    tc = json.dumps({**TINY_RL, "policies": "per_agent"})
    argv = [
        "train",
        "--backend",
        "rllib",
        "--task",
        "paper600",
        "--timesteps",
        "400",
        "--seed",
        "1",
        "--out",
        str(out),
        "--config",
        json.dumps(RL_ENV),
        "--train-config",
        tc,
        "--gamma",
        "0.95",
        "--no-progress",
    ]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["timesteps"] >= 400 and summary["iterations"] == 2 and summary["policies"] == "per_agent"
    assert summary["policy_folders"] == ["policy_av_0", "policy_av_1"]
    ev = summary["eval_dev_seeds"]
    assert ev["episodes"] == 1 and ev["collision"]["mean"] == 0.0 and ev["mean_speed_mps"]["mean"] > 0
    assert (out / "rllib_checkpoint" / "rllib_checkpoint.json").exists()
    rows = (out / "progress.csv").read_text().splitlines()
    assert rows[0] == "iteration,env_steps,episode_return_mean,seconds" and len(rows) == 3
    meta = json.loads((out / "config.json").read_text())
    assert meta["backend"] == "rllib" and meta["versions"]["gymnasium"].startswith("1.4")
    assert meta["train_config"]["gamma"] == 0.95  # the shared --gamma flag means RLlib's gamma
    pol = RLlibPolicy.load(out)
    assert pol.mapping == {"av_0": "av_0", "av_1": "av_1"}
    batch = pol(np.zeros((3, 2 * pol.slot_dim), np.float32))
    assert batch.shape == (3, 2) and np.all(np.abs(batch) <= 1)
    assert not np.allclose(pol.act("av_0", np.ones(pol.slot_dim)), pol.act("av_1", np.ones(pol.slot_dim)))
    # the policy files are safetensors, no pickle; RLlib's own checkpoint is the only pickled output
    assert all(f.read_bytes()[8:9] == b"{" for f in out.glob("policy_*/rllib_policy.safetensors"))
    # resuming continues from the checkpoint up to the new total
    assert main([*argv[:6], "800", *argv[7:], "--resume"]) == 2  # RLlib's checkpoint holds pickles: opt in
    assert "--trust-pickle" in capsys.readouterr().err
    assert main([*argv[:6], "800", *argv[7:], "--resume", "--trust-pickle"]) == 0
    again = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert again["timesteps"] >= 800 and again["iterations"] == 4
    errs = [
        (["--algo", "sac"], "trains PPO"),
        (["--train-config", '{"policies": "all"}'], "'shared' or 'per_agent'"),
        (["--train-config", '{"lr_x": 1}'], "unknown --train-config key"),
        (["--n-steps", "64"], "--n-steps is a Stable-Baselines3 setting"),
        (["--config", '{"num_avs": null, "av_share": [0.1, 0.2]}'], "fixed number of AVs"),
    ]
    for extra, msg in errs:
        bad = [
            "train",
            "--backend",
            "rllib",
            "--task",
            "paper600",
            "--timesteps",
            "10",
            "--out",
            str(tmp_path / "x"),
            "--no-progress",
            *extra,
        ]
        assert main(bad) == 2
        assert msg in capsys.readouterr().err


@pytest.mark.slow
def test_tune_example_sweeps_learning_rates(ray_local, tmp_path):
    from examples.tune_ppo import METRIC, run_sweep

    df = run_sweep(
        tmp_path,
        lrs=(1e-4, 1e-3),
        gammas=(0.99,),
        timesteps=200,
        env_config={"control_steps": 100, "warmup_s": 10.0},
        train_batch_size=200,
        minibatch_size=100,
        num_epochs=1,
        hidden=(16, 16),
    )
    assert sorted(df["config/lr"]) == [1e-4, 1e-3] and (df["num_env_steps_sampled_lifetime"] >= 200).all()
    assert df[METRIC].notna().all() and list(df[METRIC]) == sorted(df[METRIC], reverse=True)
    assert (tmp_path / "tune_results.csv").exists()
