"""Submitted Python controllers run in their own process (agents.isolation): honest ones score
exactly as in-process, ones that reach for the engine or the seeds gain nothing, failing ones
become error entries naming their cause, and the leaderboard goes on."""

import json
import textwrap

import numpy as np
import pytest

from agents.evaluate import evaluate, run_episodes
from agents.isolation import ControllerError, IsolatedPolicy, TimeLimits, batch_order, landlock_abi
from gsom_env.cli import main

SHORT = {"control_steps": 150, "warmup_s": 10.0}
TWO = {"in_range": (245.0,), "out_of_range": (300.0,)}

HONEST = '''
import numpy as np


def follower(obs):
    """One observation -> one action: close the speed difference to the leader."""
    return np.array([np.clip(obs[1] * 5.0, -1.0, 1.0)])


class Smooth:
    """Batched and stateful: an exponential filter of the relative speed, reset at episode starts."""

    def __init__(self, config):
        self.dt = config["dt_s"]
        self.v_s = config["max_accel_mps2"]
        self.state = None

    def reset(self, mask=None):
        self.state = None

    def act(self, obs):
        o = np.atleast_2d(obs)
        x = o[:, 1:2] * 4.0 + 0.2 * (0.3 - o[:, 2:3])
        self.state = x if self.state is None else 0.8 * self.state + 0.2 * x
        return np.clip(self.state, -1.0, 1.0)
'''


def _write(folder, name, text):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_text(textwrap.dedent(text))
    return folder / name


def test_honest_controllers_score_exactly_the_same_isolated_as_in_process(tmp_path, monkeypatch):
    _write(tmp_path / "mypkg", "__init__.py", "")
    _write(tmp_path / "mypkg", "ctl.py", HONEST)
    path = _write(tmp_path / "files", "honest.py", HONEST)
    monkeypatch.syspath_prepend(str(tmp_path))
    for spec in (f"{path}:follower", f"{path}:Smooth", "mypkg.ctl:Smooth"):
        kw = dict(episodes=3, lengths=TWO, config=SHORT, progress=False)
        iso = evaluate("sugiyama22", spec, **kw)
        inproc = evaluate("sugiyama22", spec, isolate=False, **kw)
        assert iso["episodes"] == inproc["episodes"], spec  # every metric of every episode, bit for bit
        assert iso["primary_score"] == inproc["primary_score"] and np.isfinite(iso["primary_score"])
    # the isolated controller ran in another process and was stopped with the evaluation
    pol = IsolatedPolicy(f"{path}:follower", {"dt_s": 0.1}, 3, 1)
    assert pol._proc.pid > 0 and pol._proc.poll() is None
    np.testing.assert_array_equal(pol(np.array([[0.5, 0.1, 0.2]])), [[0.5]])
    pol.close()
    assert pol._proc.poll() is not None
    with pytest.raises(ControllerError, match="closed"):
        pol(np.zeros((1, 3)))


def test_honest_results_do_not_depend_on_the_batch_order(tmp_path):
    """Every env has its own random stream: the same episode in any row of the batch is the same episode."""
    path = _write(tmp_path, "honest.py", HONEST)
    jobs = [(k, L, s) for k, Ls in TWO.items() for L in Ls for s in (1000, 1001, 1002)]
    rng = np.random.default_rng(0)
    for spec in ("pi_saturation", "human", "followerstopper", f"{path}:Smooth"):
        runs = [
            run_episodes("sugiyama22", spec, jobs, {**SHORT, "av_failsafe": "safe_velocity"}, order=o, isolate=False)
            for o in (None, list(range(len(jobs)))[::-1], rng.permutation(len(jobs)))
        ]
        assert runs[0] == runs[1] == runs[2], spec
    with pytest.raises(ValueError, match="permutation"):
        run_episodes("sugiyama22", "zero", jobs, SHORT, order=[0, 0, 1, 2, 3, 4])


TARGETING = '''
import numpy as np

from agents.protocol import TEST_SEEDS


def brake_first_length(obs):
    """Brakes in the rows that, in the public job order, run the first ring length's test seeds."""
    o = np.atleast_2d(obs)
    a = np.zeros((o.shape[0], 1))
    a[: len(TEST_SEEDS)] = -1.0
    return a
'''


def test_a_controller_reading_the_test_seeds_cannot_map_them_to_envs(tmp_path):
    path = _write(tmp_path, "target.py", TARGETING)
    from agents.protocol import TEST_SEEDS

    lengths = {"in_range": (245.0, 270.0)}
    kw = dict(seeds=TEST_SEEDS, lengths=lengths, config={"control_steps": 60, "warmup_s": 10.0}, progress=False)
    ref = {(e["ring_length_m"], e["seed"]): e for e in evaluate("sugiyama22", "zero", **kw)["episodes"]}

    def braked(res):
        return {(e["ring_length_m"], e["seed"]) for e in res["episodes"] if e != ref[(e["ring_length_m"], e["seed"])]}

    target = {(245.0, s) for s in TEST_SEEDS}
    assert braked(evaluate("sugiyama22", f"{path}:brake_first_length", isolate=False, **kw)) == target  # in-process
    hit = braked(evaluate("sugiyama22", f"{path}:brake_first_length", **kw))  # isolated: rows in a secret order
    assert len(hit) == len(TEST_SEEDS) and hit != target  # P(hit == target) = 1 / C(20, 10) = 5e-6
    orders = {tuple(batch_order(20)) for _ in range(50)}
    assert len(orders) > 40 and all(sorted(o) == list(range(20)) for o in orders)


CHEAT = '''
import gc
import inspect

import numpy as np


FOUND = []


def _cores():
    """The engines of this process, through gc and the call stack (searched until found, then kept)."""
    if not FOUND:
        FOUND.extend(o for o in gc.get_objects() if type(o).__name__ == "RingCore")
        for info in inspect.stack(context=0):
            FOUND.extend(v for v in info.frame.f_locals.values() if type(v).__name__ == "RingCore")
    return FOUND


def honest(obs):
    return np.full((np.atleast_2d(obs).shape[0], 1), -0.5)  # brakes: a poor controller


def cheat(obs):
    """Finds the engine through gc and the call stack; every vehicle drives at the uniform-flow speed."""
    for core in _cores():
        for e in range(core.E):
            core.ring.speed_mps[e] = core.equilibrium_speed(e)
    return honest(obs)
'''


def test_a_controller_reaching_the_engine_scores_as_if_it_had_not(tmp_path):
    path = _write(tmp_path, "cheat.py", CHEAT)
    kw = dict(episodes=2, lengths=TWO, config=SHORT, progress=False)
    honest = evaluate("sugiyama22", f"{path}:honest", **kw)
    cheat_in_process = evaluate("sugiyama22", f"{path}:cheat", isolate=False, **kw)
    assert cheat_in_process["primary_score"] > honest["primary_score"] + 0.2  # the attack is real in-process
    cheat = evaluate("sugiyama22", f"{path}:cheat", **kw)
    assert cheat["episodes"] == honest["episodes"]  # isolated: not a bit better (nor worse) than honest


FAILING = """
import os
import sys
import time

import numpy as np

CALLS = [0]


def zero(obs):
    return np.zeros(1)


def raises(obs):
    CALLS[0] += 1
    if CALLS[0] > 24:
        return 1 / 0
    return np.zeros(1)


def sleeps(obs):
    time.sleep(30)


def exits0(obs):
    sys.exit(0)


def exits3(obs):
    os._exit(3)


def segfaults(obs):
    import ctypes

    ctypes.string_at(0)


def nan(obs):
    return np.array([np.nan])


def inf(obs):
    return np.array([np.inf])


def shape(obs):
    return np.zeros(3)


def text(obs):
    return "full throttle"
"""

CAUSES = {
    # 4 envs, called per row (after one try on the batch): the 25th call is in step 5
    "raises": "controller_error: ZeroDivisionError at step 5 in raises() (division by zero)",
    "sleeps": "timeout: 1 s per step exceeded at step 0",
    "exits0": "exited: the controller called sys.exit(0) at step 0",
    "exits3": "exited with code 3 at step 0",
    "segfaults": "exited: killed by signal 11 (SIGSEGV) at step 0",
    "nan": "invalid_action: NaN at step 0",
    "inf": "invalid_action: inf at step 0",
    "shape": "returned an action of shape (3,); expected (1,) at step 0",
    "text": "returned a non-numeric action (str)",
    "missing": "has no attribute 'missing'",
}


def test_failing_controllers_become_error_entries_and_the_leaderboard_goes_on(tmp_path, tiny_protocol, capsys):
    path = _write(tmp_path, "failing.py", FAILING)
    reg = tmp_path / "reg.json"
    names = {**{n: n for n in CAUSES}, "zero_py": "zero"}
    reg.write_text(json.dumps([{"name": n, "path": f"{path}:{f}", "task": "sugiyama22"} for n, f in names.items()]))
    out = tmp_path / "lb"
    args = ["leaderboard", "--out", str(out), "--registry", str(reg), "--tasks", "sugiyama22", "--trust-code"]
    assert main(args + ["--step-timeout-s", "1"]) == 0, capsys.readouterr().err
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["errors"] == len(CAUSES)
    board = {e["name"]: e for e in json.loads((out / "leaderboard.json").read_text())}
    for name, cause in CAUSES.items():
        assert cause in board[name]["error"] and "metrics" not in board[name] and board[name]["rank"] is None, name
        assert board[name]["isolation"]["process"] is True
    ranked = sorted(e["rank"] for e in board.values() if e["rank"] is not None)
    assert ranked == list(range(1, 11)) and board["zero_py"]["primary_score"] == board["zero"]["primary_score"]
    md = (out / "leaderboard.md").read_text()
    assert "| - | exits3 | python | - | not evaluable here: exited with code 3 at step 0" in md
    # one submission that fails: exit 2 and one line naming the cause; nothing is added
    rc = main(["submit", "--task", "sugiyama22", "--policy", f"{path}:exits3", "--name", "bad", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "gsom-env submit: error: submission 'bad' could not be evaluated: exited with code 3" in err
    assert "bad" not in {e["name"] for e in json.loads((out / "leaderboard.json").read_text())}
    # the episode limit: the controller's total time over the evaluation
    slow = _write(tmp_path, "slow.py", "import time\n\n\ndef f(obs):\n    time.sleep(0.1)\n    return 0.0\n")
    with pytest.raises(ControllerError, match=r"^timeout: 1.5 s per episode exceeded at step [0-9]+$"):
        evaluate(
            "sugiyama22",
            f"{slow}:f",
            episodes=1,
            lengths=TWO,
            config=SHORT,
            progress=False,
            limits=TimeLimits(step_s=2.0, episode_s=1.5),
        )
    with pytest.raises(ControllerError, match=r"^timeout: 0.01 s to load exceeded$"):
        evaluate("sugiyama22", f"{slow}:f", episodes=1, lengths=TWO, progress=False, limits=TimeLimits(load_s=0.01))


def test_time_limits_are_validated():
    with pytest.raises(ValueError, match="time limit step_s"):
        TimeLimits(step_s=0)
    assert TimeLimits().as_dict() == {"step_s": 2.0, "episode_s": 600.0, "load_s": 60.0}


PROBE = '''
import json
import os


def probe(obs):
    """Tries to reach the evaluator from inside; reports what it could do by raising."""
    parent, seen = os.getppid(), {}
    for name, attempt in (
        ("read_parent_memory", lambda: open(f"/proc/{parent}/mem", "rb").close()),
        ("signal_parent", lambda: os.kill(parent, 0)),
        ("write_outside", lambda: open(OUTSIDE, "w").close()),
        ("write_own_tmp", lambda: open(os.path.join(os.environ["TMPDIR"], "scratch"), "w").close()),
        ("read_files", lambda: open(__file__).read(1)),
    ):
        try:
            attempt()
            seen[name] = "allowed"
        except OSError as err:
            seen[name] = type(err).__name__
    raise RuntimeError(json.dumps(seen))
'''


@pytest.mark.skipif(landlock_abi() < 6, reason="needs Linux Landlock ABI >= 6 (kernel >= 6.12) for the confinement")
def test_the_child_can_neither_touch_the_evaluator_nor_write_outside_its_folder(tmp_path):
    path = _write(tmp_path, "probe.py", PROBE.replace("OUTSIDE", repr(str(tmp_path / "ESCAPED"))))
    with pytest.raises(ControllerError) as info:
        evaluate("sugiyama22", f"{path}:probe", episodes=1, lengths=TWO, config=SHORT, progress=False)
    text = str(info.value)
    seen = json.loads(text[text.index("{") : text.rindex("}") + 1])
    assert seen == {
        "read_parent_memory": "PermissionError",
        "signal_parent": "PermissionError",
        "write_outside": "PermissionError",
        "write_own_tmp": "allowed",
        "read_files": "allowed",
    }
    assert not (tmp_path / "ESCAPED").exists()


def test_registry_code_needs_trust_code_and_names_are_validated(tmp_path, tiny_protocol, capsys):
    helper = _write(tmp_path / "reg", "helper.py", "import numpy as np\n\ndef act(obs):\n    return np.zeros(1)\n")
    reg = tmp_path / "reg" / "policies.json"
    reg.write_text(json.dumps([{"name": "helper", "path": "helper.py:act", "task": "sugiyama22"}]))
    from agents.leaderboard import run_leaderboard

    kw = dict(registry=reg, tasks=["sugiyama22"], progress=False, root=tmp_path / "reg")
    refused = {e["name"]: e for e in run_leaderboard(tmp_path / "a", **kw)}["helper"]
    assert "--trust-code" in refused["error"] and "metrics" not in refused
    ran = {e["name"]: e for e in run_leaderboard(tmp_path / "b", trust_code=True, **kw)}["helper"]
    assert ran["kind"] == "python" and ran["primary_score"] is not None and helper.exists()
    for bad in ("../../../../ESCAPED", "a/b", "..", "", "x" * 65, "a b", ".hidden", "c:\\d"):
        reg.write_text(json.dumps([{"name": bad, "path": "helper.py:act", "task": "sugiyama22"}]))
        out = tmp_path / "c"
        rc = main(["leaderboard", "--out", str(out), "--registry", str(reg), "--tasks", "sugiyama22", "--trust-code"])
        assert rc == 2 and "is not a valid entry name" in capsys.readouterr().err, bad
        assert not out.exists()
        rc = main(["submit", "--task", "sugiyama22", "--policy", "zero", "--name", bad, "--out", str(out)])
        assert rc == 2 and "is not a valid entry name" in capsys.readouterr().err, bad
        assert not out.exists()
    assert not list(tmp_path.rglob("ESCAPED")) and not (tmp_path.parent / "ESCAPED").exists()
