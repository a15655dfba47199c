"""Leaderboard hygiene (agents.leaderboard, agents.board_cache): the cache is keyed by content and
verified, errors are not cached, names are not taken over silently, other episode counts are
unranked previews, budgets count simulator steps and decisions, and memorising the public test
seeds shows up on fresh seeds. All on the tiny protocol of conftest.py."""

import json

import pytest

from agents.board_cache import CacheStore, content_hash
from agents.leaderboard import draw_fresh_seeds, run_leaderboard, submit
from gsom_env.cli import main

CTRL = "import numpy as np\n\n\ndef act(obs):\n    return np.array([{value}])\n"


def _ctrl(folder, value):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "ctrl.py").write_text(CTRL.format(value=value))
    return f"{folder / 'ctrl.py'}:act"


def _board(out):
    return {(e["task"], e["name"]): e for e in json.loads((out / "leaderboard.json").read_text())}


def _cache_files(out):
    return sorted((out / ".cache").rglob("*.json"))


def test_resubmitting_a_name_needs_replace_and_an_edited_controller_gets_its_new_score(tmp_path, tiny_protocol, capsys):
    spec = _ctrl(tmp_path / "mine", "0.0")
    out = tmp_path / "board"
    sub = ["submit", "--task", "sugiyama22", "--policy", spec, "--name", "mine", "--out", str(out)]
    assert main(sub) == 0, capsys.readouterr().err
    first = _board(out)[("sugiyama22", "mine")]
    assert first["rank"] is not None and first["preview"] is False and first["kind"] == "python"
    assert first["primary_score"] == _board(out)[("sugiyama22", "zero")]["primary_score"]  # action 0 = zero
    capsys.readouterr()
    _ctrl(tmp_path / "mine", "-1.0")  # edited: now it brakes
    assert main(sub) == 2
    assert "--name 'mine' is already on the sugiyama22 leaderboard" in capsys.readouterr().err
    assert _board(out)[("sugiyama22", "mine")] == first  # untouched
    assert main(sub + ["--replace"]) == 0, capsys.readouterr().err
    second = _board(out)[("sugiyama22", "mine")]
    assert second["primary_score"] < first["primary_score"] - 0.05  # the edit's score, not the cached one
    assert sum(n == "mine" for _, n in _board(out)) == 1
    # a committed entry's name is protected the same way
    assert main(["submit", "--task", "sugiyama22", "--policy", spec, "--name", "zero", "--out", str(out)]) == 2
    assert "built-in controller's name" in capsys.readouterr().err


def test_the_cache_key_follows_the_content_of_the_controllers_folder(tmp_path):
    folder = tmp_path / "pkg"
    spec = _ctrl(folder, "0.0")
    h0 = content_hash(spec, "python")
    (folder / "helper.py").write_text("GAIN = 2\n")
    h1 = content_hash(spec, "python")
    (folder / "__pycache__").mkdir()
    (folder / "__pycache__" / "x.pyc").write_bytes(b"junk")
    (folder / ".hidden").write_text("x")
    assert h0 != h1 == content_hash(spec, "python")  # a helper beside it counts; caches and hidden files do not
    assert content_hash(str(tmp_path / "missing.py") + ":act", "python") is None  # not hashable: not cached
    assert content_hash("pi_saturation", "controller") == "builtin"


def test_a_hand_edited_cache_entry_is_not_published_and_errors_are_not_cached(
    tmp_path, tiny_protocol, capsys, monkeypatch
):
    out = tmp_path / "board"
    kw = dict(registry=tmp_path / "none.json", tasks=["sugiyama22"], progress=False)
    entries = run_leaderboard(out, **kw)
    zero = next(e for e in entries if e["name"] == "zero")
    files = _cache_files(out)
    assert len(files) == 9  # the 9 built-ins (baselines with failsafe_only, classic controllers)
    path = next(f for f in files if f.name.startswith("sugiyama22-zero-"))
    blob = json.loads(path.read_text())
    blob["entry"]["primary_score"] = 999.0
    path.write_text(json.dumps(blob))
    again = run_leaderboard(out, force=True, **kw)
    assert "fails its integrity check" in capsys.readouterr().err
    assert next(e for e in again if e["name"] == "zero")["primary_score"] == zero["primary_score"]
    assert _board(out)[("sugiyama22", "zero")]["rank"] is not None
    assert all(e["primary_score"] != 999.0 for e in _board(out).values())
    assert json.loads(path.read_text())["entry"]["primary_score"] == zero["primary_score"]  # rewritten, verified
    store = CacheStore(path.parent)
    assert store.get(blob["key"]) is not None
    # a cache file from elsewhere (another key): refused too
    other = tmp_path / "other.key"
    other.write_bytes(b"k" * 32)
    monkeypatch.setenv("GSOM_ENV_CACHE_KEY", str(other))
    assert store.get(blob["key"], warn=lambda *a, **k: None) is None
    # errors are not cached: a fixed controller gets its new result
    bad = tmp_path / "fix"
    bad.mkdir()
    (bad / "ctrl.py").write_text("def act(obs):\n    return 1 / 0\n")
    spec = f"{bad / 'ctrl.py'}:act"
    with pytest.raises(ValueError, match="ZeroDivisionError"):
        submit("sugiyama22", spec, "fixme", out_dir=out, progress=False)
    assert not [f for f in _cache_files(out) if "fixme" in f.name]
    _ctrl(bad, "0.0")
    assert submit("sugiyama22", spec, "fixme", out_dir=out, progress=False)["primary_score"] == zero["primary_score"]


def test_other_episode_counts_are_unranked_previews(tmp_path, tiny_protocol):
    out = tmp_path / "board"
    spec = _ctrl(tmp_path / "c", "0.0")
    new = submit("sugiyama22", spec, "quick", out_dir=out, episodes=1, progress=False)
    assert new["preview"] is True and new["rank"] is None and new["preview_rank"] == 1
    assert set(_board(out)) == {("sugiyama22", "quick")}  # a preview does not refresh the built-in entries
    submit("sugiyama22", spec, "full", out_dir=out, progress=False)
    board = _board(out)
    assert board[("sugiyama22", "full")]["rank"] is not None and board[("sugiyama22", "quick")]["rank"] is None
    ranked = sorted(e["rank"] for e in board.values() if e["rank"] is not None)
    assert ranked == list(range(1, 11))  # 9 built-ins + full; the preview is not among them
    md = (out / "leaderboard.md").read_text()
    assert "Unranked previews (1 episode(s) per length, not the protocol's 2)" in md
    assert "| entry | episodes per length |" in md and " ± " in md.split("Per ring length")[1]


def test_budget_counts_simulator_steps_and_decisions(tmp_path):
    from agents.leaderboard import _budget
    from agents.policies import policy_budget

    pol = tmp_path / "pol"
    pol.mkdir()
    (pol / "policy.safetensors").write_bytes(b"")
    for multi, avs, sim in ((False, 1, 20_000_000), (True, 2, 10_000_000)):
        cfg = {"train_config": {"seed": 1, "multi_agent": multi}, "env_config": {"action_repeat": 10, "num_avs": avs}}
        (pol / "config.json").write_text(json.dumps(cfg))
        (pol / "train_summary.json").write_text(json.dumps({"timesteps": 2_000_000, "seconds": 120.0}))
        b = policy_budget(str(pol))
        assert (b["simulator_steps"], b["decisions"], b["action_repeat"], b["agents_per_ring"]) == (
            sim,
            2_000_000,
            10,
            avs,
        )
    assert _budget(b) == "10.0 M simulator steps (2.0 M AV decisions, 2 AVs, action repeat 10), 2 min, seeds [1]"
    assert policy_budget("pi_saturation")["simulator_steps"] == 0


MEMO = '''
import json

import numpy as np

SEEN = set(map(tuple, json.load(open(TABLE))))


def fingerprint(obs):
    return [tuple(np.round(row, 5).tolist()) for row in np.atleast_2d(obs)]


class Recorder:
    """Run in-process once on the test seeds: writes the first observation of every episode."""

    def __init__(self):
        self.first = True

    def act(self, obs):
        if self.first:
            json.dump(fingerprint(obs), open(TABLE, "w"))
            self.first = False
        return np.zeros((len(obs), 1))


class Memoriser:
    """Drives well (action 0) in the episodes it recognises from the public test seeds, brakes elsewhere."""

    def __init__(self):
        self.known = None

    def reset(self, mask=None):
        self.known = None

    def act(self, obs):
        if self.known is None:
            self.known = np.array([f in SEEN for f in fingerprint(obs)])
        return np.where(self.known, 0.0, -1.0)[:, None]
'''


def test_memorising_the_test_seeds_is_flagged_by_fresh_seeds(tmp_path, tiny_protocol, capsys):
    from agents.evaluate import evaluate

    table = tmp_path / "memo" / "table.json"
    table.parent.mkdir()
    table.write_text("[]")
    (table.parent / "memo.py").write_text(MEMO.replace("TABLE", repr(str(table))))
    spec = f"{table.parent / 'memo.py'}"
    lengths = {k: list(v) for k, v in tiny_protocol.LENGTHS["sugiyama22"].items()}
    evaluate(
        "sugiyama22", f"{spec}:Recorder", seeds=tiny_protocol.TEST_SEEDS, lengths=lengths, isolate=False, progress=False
    )
    assert len(json.loads(table.read_text())) == 4
    reg = tmp_path / "reg.json"
    reg.write_text(json.dumps([{"name": "memo", "path": f"{spec}:Memoriser", "task": "sugiyama22"}]))
    out = tmp_path / "board"
    args = ["leaderboard", "--out", str(out), "--registry", str(reg), "--tasks", "sugiyama22", "--trust-code"]
    assert main(args + ["--fresh-seeds", "2"]) == 0, capsys.readouterr().err
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    board = _board(out)
    memo, zero = board[("sugiyama22", "memo")], board[("sugiyama22", "zero")]
    assert memo["primary_score"] == zero["primary_score"]  # on the test seeds it is exactly `zero`
    fresh = memo["fresh_seeds"]
    assert set(fresh) >= {"seeds", "score", "ci95", "test_interval", "outside_test_interval", "intervals_overlap"}
    assert (
        len(fresh["seeds"]) == 2
        and all(s >= 10_000 for s in fresh["seeds"])
        and fresh["seeds"] == summary["fresh_seeds"]
    )
    assert fresh["outside_test_interval"] is True and fresh["score"] < fresh["test_interval"][0]
    assert fresh["intervals_overlap"] is False  # not chance: the fresh interval lies wholly below the test one
    assert "sugiyama22/memo" in summary["outside_test_interval"]
    assert all(e["fresh_seeds"]["seeds"] == fresh["seeds"] for e in board.values())  # one draw for every entry
    md = (out / "leaderboard.md").read_text()
    assert "fresh-seed score" in md
    assert "**outside test interval** **(intervals disjoint)**" in md.split("| memo |")[1].splitlines()[0]
    assert ", ".join(map(str, fresh["seeds"])) in md
    a, b = draw_fresh_seeds(5), draw_fresh_seeds(5)
    assert a != b and len(set(a)) == 5
