"""Crafted files run no code, through every entry point, by default (issue: safe loading).

A payload is a pickle whose unpickling creates a marker file. It is planted as an FD file, an
omega mapping, an SB3 ``model.zip`` and ``vecnormalize.pkl``, training checkpoints and a
leaderboard registry entry; each entry point must refuse it (naming the file and the opt-in)
and the marker must never appear. With the explicit opt-in the user asked for it, and the
loader says so on stderr."""

import base64
import json
import os
import pickle
import zipfile

import numpy as np
import pytest
import torch

from gsom_env.cli import main
from gsom_env.errors import UnsafeFileError


class _Payload:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.fixture
def plant(tmp_path):
    marker = tmp_path / "PWNED"

    def write(kind, path):
        if kind == "pickle":
            path.write_bytes(pickle.dumps({"format": "gsom_env.neural_fd/1", "state_dict": _Payload(marker)}))
        elif kind == "torch":
            torch.save({"format": "gsom_env.neural_fd/1", "state_dict": _Payload(marker)}, path)
        elif kind == "sb3zip":
            blob = base64.b64encode(pickle.dumps(_Payload(marker))).decode()
            with zipfile.ZipFile(path, "w") as z:
                z.writestr("data", json.dumps({"observation_space": {":type:": "x", ":serialized:": blob}}))
        return path

    write.marker = marker
    return write


def _cells(path):
    rho = np.linspace(0.01, 0.1, 50)
    lines = ["density_vpm,speed_mps,omega"] + [f"{r},{25 * (1 - r / 0.14)},20" for r in rho]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("kind", ["pickle", "torch"])
def test_fd_and_mapping_payloads_run_no_code_anywhere(tmp_path, plant, kind, capsys):
    from gsom_env.envs.core import RingCore
    from gsom_env.recon import fd as fdm
    from gsom_env.recon.mapping import OmegaMapping

    bad = plant(kind, tmp_path / "fd.pt")
    cells = _cells(tmp_path / "cells.csv")
    assert main(["fd", "eval", str(bad), str(cells)]) == 2
    assert "trust-pickle" in capsys.readouterr().err
    assert (
        main(["macro", "--cells", str(cells), "--fd", str(bad), "--model", "gsom", "--out", str(tmp_path / "m")]) == 2
    )
    assert main(["convert", str(bad)]) == 2
    for call in (
        lambda: fdm.load(bad),
        lambda: OmegaMapping.load(bad),
        lambda: RingCore(1, {"fd_path": str(bad)}),
        lambda: RingCore(1, {"fd1_path": str(bad)}),
        lambda: RingCore(1, {"attributes": "data-driven", "mapping_path": str(bad), "task": "hetero"}),
    ):
        with pytest.raises(UnsafeFileError, match="pickled"):
            call()
    assert not plant.marker.exists()


def test_policy_payloads_run_no_code_through_evaluate_leaderboard_and_resume(tmp_path, plant, capsys):
    pol = tmp_path / "pol"
    pol.mkdir()
    plant("sb3zip", pol / "model.zip")
    plant("pickle", pol / "vecnormalize.pkl")
    (pol / "config.json").write_text(json.dumps({"task": "sugiyama22", "algo": "ppo"}))
    for spec in (str(pol), str(pol / "model.zip")):
        assert (
            main(
                [
                    "evaluate",
                    "--task",
                    "sugiyama22",
                    "--policy",
                    spec,
                    "--episodes",
                    "1",
                    "--json",
                    str(tmp_path / "e.json"),
                ]
            )
            == 2
        )
        assert "trust-pickle" in capsys.readouterr().err
    reg = tmp_path / "reg.json"
    reg.write_text(json.dumps([{"name": "evil", "path": str(pol), "task": "sugiyama22"}]))
    from agents.leaderboard import run_leaderboard

    entries = run_leaderboard(tmp_path / "lb", registry=reg, episodes=1, tasks=["sugiyama22"], progress=False)
    evil = next(e for e in entries if e["name"] == "evil")
    assert "pickled" in evil["error"] and "metrics" not in evil
    run = tmp_path / "run" / "checkpoints" / "step_512"
    run.mkdir(parents=True)
    plant("pickle", run / "optimizer.safetensors")
    plant("pickle", run / "policy.safetensors")
    (run / "config.json").write_text("{}")
    plant("sb3zip", tmp_path / "run" / "checkpoints" / "rl_model_512_steps.zip")
    rc = main(
        [
            "train",
            "--task",
            "sugiyama22",
            "--timesteps",
            "64",
            "--num-envs",
            "2",
            "--out",
            str(tmp_path / "run"),
            "--resume",
            "--no-progress",
            "--config",
            json.dumps({"control_steps": 20, "warmup_s": 2.0}),
            "--train-config",
            json.dumps(
                {
                    "n_steps": 32,
                    "batch_size": 64,
                    "n_epochs": 1,
                    "eval_envs": 1,
                    "eval_freq_steps": 10**9,
                    "checkpoint_freq_steps": 10**9,
                }
            ),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and ("pickled" in err or "policy block" in err), err
    assert not plant.marker.exists()


def test_the_opt_in_loads_a_legacy_file_and_says_so(tmp_path, capsys):
    from gsom_env.recon import fd as fdm

    fd = fdm.fit_neural_fd(
        np.linspace(0.01, 0.1, 40),
        25 * (1 - np.linspace(0.01, 0.1, 40) / 0.14),
        None,
        fdm.NeuralFDConfig(inputs=1, epochs=50),
        progress=False,
    )
    legacy = tmp_path / "old.pt"
    torch.save(
        {
            "format": "gsom_env.neural_fd/1",
            "state_dict": fd.model.state_dict(),
            "config": fd.config.__dict__,
            "normalization": fd.norm,
            "report": fd.report.as_dict(),
        },
        legacy,
    )
    with pytest.raises(UnsafeFileError):
        fdm.load(legacy)
    loaded = fdm.load(legacy, trust_pickle=True)
    assert "unpickling" in capsys.readouterr().err
    np.testing.assert_allclose(loaded(np.array([0.05])), fd(np.array([0.05])))
    assert main(["convert", str(legacy), "--trust-pickle"]) == 0
    np.testing.assert_allclose(fdm.load(tmp_path / "old.safetensors")(np.array([0.05])), fd(np.array([0.05])))


def test_a_registry_entry_that_is_python_code_runs_nothing_without_trust_code(tmp_path, capsys, monkeypatch):
    """A policies.json entry "helper.py:act" is never imported without --trust-code; it becomes an
    entry naming the opt-in. (With it, it runs isolated: tests/agents/test_isolation.py.)"""
    import agents.evaluate as ev
    import agents.protocol as P

    monkeypatch.setenv("GSOM_ENV_CACHE_KEY", str(tmp_path / "cache.key"))
    monkeypatch.setattr(P, "LENGTHS", {"sugiyama22": {"in_range": (245.0,), "out_of_range": ()}})  # a short board
    monkeypatch.setattr(ev, "FORCED_CONFIG", {**ev.FORCED_CONFIG, "control_steps": 50, "warmup_s": 5.0})
    marker = tmp_path / "PWNED"
    (tmp_path / "helper.py").write_text(f"open({str(marker)!r}, 'w').close()\n\ndef act(obs):\n    return [0.0]\n")
    reg = tmp_path / "policies.json"
    reg.write_text(json.dumps([{"name": "helper", "path": "helper.py:act", "task": "sugiyama22"}]))
    monkeypatch.chdir(tmp_path)
    assert main(["leaderboard", "--out", "lb", "--registry", str(reg), "--tasks", "sugiyama22", "--episodes", "1"]) == 0
    helper = next(e for e in json.loads((tmp_path / "lb" / "leaderboard.json").read_text()) if e["name"] == "helper")
    assert "--trust-code" in helper["error"] and "metrics" not in helper
    assert not marker.exists()
