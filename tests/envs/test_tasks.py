"""The task registry is the one source of the tasks: env presets, protocol lengths, CLI choices and
the docs agree with it; a policy that declares other physics is refused; Flow's IDM ring runs and
its uniform-flow speeds are IDM's."""

import json
import re
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from scipy.optimize import brentq

import gsom_env  # noqa: F401 - registers the env id
from gsom_env.envs.config import ConfigError, make_env_config
from gsom_env.envs.tasks import PHYSICAL_KEYS, TASK_REGISTRY, TASKS, check_physics

ROOT = Path(__file__).resolve().parents[2]


def test_presets_protocol_cli_and_docs_derive_from_the_registry():
    from agents.protocol import LENGTHS
    from gsom_env.cli.agents_cmds import _tasks

    names = list(TASK_REGISTRY)
    assert list(TASKS) == names == list(LENGTHS) == list(_tasks())
    doc = (ROOT / "docs" / "protocol.md").read_text()
    for name, task in TASK_REGISTRY.items():
        cfg = make_env_config(None, name)
        lo, hi = cfg.ring_range
        assert all(lo <= L <= hi for L in task.in_range_m), name  # in range means inside the training range
        assert all(L < lo or L > hi for L in task.out_of_range_m), name
        assert LENGTHS[name] == {"in_range": task.in_range_m, "out_of_range": task.out_of_range_m}
        row = next(line for line in doc.splitlines() if line.startswith(f"| `{name}` |"))
        cells = [c.strip() for c in row.split("|")]
        assert cells[3] == ", ".join(f"{L:g}" for L in task.in_range_m), row
        assert cells[4] == ", ".join(f"{L:g}" for L in task.out_of_range_m), row
        assert set(task.physics) <= set(PHYSICAL_KEYS)
    env_doc = (ROOT / "docs" / "env.md").read_text()
    assert all(f"`{name}`" in env_doc for name in names)


def test_a_policy_folder_declaring_other_physics_is_refused_naming_the_key(tmp_path):
    from agents.evaluate import evaluate

    src = ROOT / "models" / "ppo_hetero"
    for key, value in (("num_avs", 15), ("failsafe_min_gap_m", 0.0), ("max_accel_mps2", 4.0)):
        dst = tmp_path / f"copy_{key}"
        shutil.copytree(src, dst)
        meta = json.loads((dst / "config.json").read_text())
        task_physics = make_env_config(None, "hetero").as_dict()
        meta["env_config"].update({k: task_physics[k] for k in PHYSICAL_KEYS})  # the task's own physics ...
        meta["env_config"][key] = value  # ... but for one key
        (dst / "config.json").write_text(json.dumps(meta))
        want = make_env_config(None, "hetero").as_dict()[key]
        with pytest.raises(
            ConfigError, match=re.escape(f"sets {key} = {value!r}, but task 'hetero' fixes {key} = {want!r}")
        ):
            evaluate("hetero", str(dst), episodes=1, progress=False)
    # the task's own value, and a derived default given explicitly, pass
    check_physics("sugiyama22", {"num_avs": 1, "max_speed_mps": 15.0, "obs": "local"}, where="test")
    with pytest.raises(ConfigError, match="fixes num_avs = 1"):
        check_physics("sugiyama22", {"num_avs": 11}, where="test")


def test_flow_ring22_runs_and_reports_idms_uniform_flow_speed():
    from agents.evaluate import evaluate

    env = gym.make("gsom_env/RingMixed-v0", task="flow_ring22")
    obs, info = env.reset(seed=0)
    for _ in range(20):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
    assert np.isfinite(r) and not term and env.unwrapped.config.car_following == "idm"
    task = TASK_REGISTRY["flow_ring22"]
    res = evaluate("flow_ring22", "human", episodes=1, progress=False, config={"control_steps": 20})
    p = task.physics["human"]
    v0, T, s0, d = p["v_free_mps"], p["time_gap_s"], p["s0_m"], p["delta"]

    def gap_at(u):  # IDM's equilibrium gap at speed u
        return (s0 + u * T) / np.sqrt(1 - (u / v0) ** d)

    for ep in res["episodes"]:
        s = ep["ring_length_m"] / 22 - 5.0
        ref = brentq(lambda u, s=s: gap_at(u) - s, 0.0, v0 * (1 - 1e-12), xtol=1e-14)
        assert ep["equilibrium_speed_mps"] == pytest.approx(ref, abs=1e-6)
    assert {ep["ring_length_m"] for ep in res["episodes"]} == set(task.all_lengths_m)
