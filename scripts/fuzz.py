"""Fuzz gsom_env with a few hundred hostile or odd inputs and count what happens.

    python scripts/fuzz.py --json [--cases N] [--timeout-s 20] [--out fuzz_report.json]

Classes of cases (each seeded and deterministic):

- ``env_config``: every numeric env setting given NaN, +-inf, huge, negative, strings, bools;
  impossible rings (ring shorter than its drivers need); unknown keys; bad choices; and valid
  variants (numpy scalars, tuples) that must be accepted;
- ``actions``: NaN / inf / transposed / wrongly sized / non-numeric batches, stepping before
  reset or after the episode ended, multi-agent dicts with arrays, missing or unknown agents;
- ``trajectory``: malformed trajectory tables (missing columns, NaN, strings, duplicates, time
  going backwards, km/h or feet labelled SI, overlapping vehicles, wrapped positions without a
  ring length, empty or binary files, a directory) through ``gsom-env reconstruct`` and
  ``validate_trajectory``;
- ``payload``: crafted pickles that would create a marker file when unpickled, planted as FD,
  omega-mapping and policy files (``model.zip``, ``vecnormalize.pkl``), checkpoints and registry
  entries, reached through ``fd eval``, ``macro --fd``, the env keys ``fd_path`` / ``fd1_path`` /
  ``mapping_path``, ``evaluate``, ``leaderboard``, ``train --resume``, ``convert``; and
  malformed safe-format files;
- ``cli_numbers``: every numeric CLI option given NaN, inf, 0, negative or huge values, and
  grids or batches that could not fit in memory;
- ``outputs``: ``--out`` naming an input (same path, another spelling, a symlink, a hard link),
  a failing run over an existing output, and a writer killed half-way;
- ``datapath`` (issue 24): ``attributes`` and ``reconstruct`` on every documented layout of the
  trajectory table (int / string ids, ``leader_id`` present / blank / absent, 1 / 10 / 30 Hz,
  runs, lanes, net-gap point leaders, rings; ``--model idm`` on two of them) and on each documented kind of bad table (out of
  order, duplicates, NaN, km/h, overlaps, implausible magnitudes, header-only, empty, no id),
  ``--drop-bad``; ``reconstruct --drivers`` (ids matching nothing, NaN / non-positive tau / T,
  duplicated ids) and a grid that cannot fit; ``macro`` / ``fd fit`` / ``fd eval`` on bad cells
  tables (duplicated cells, one row, header only, NaN, negative speed, 10^6 x jam density, text);
  ``import-pairs`` (NaN, order, duplicates, km/h, header only, empty); ``data fetch`` offline,
  ``data list`` of a damaged copy; a policy folder with a corrupt safetensors; a killed writer's
  temporary swept by the next run.

Outcomes: ``ok`` (valid input handled), ``clean error`` (invalid input refused with a message
naming the field / file / row and, at the CLI, one line ``error: ...``, exit 2, no traceback),
``unclear error`` (refused, but with a generic message or a traceback), ``silent NaN``
(accepted, NaN in the result), ``wrong result`` (garbage accepted, or a valid input refused),
``data loss`` (an input or an existing output changed, or a truncated output left), ``hang``
(past the timeout) and ``code execution`` (a payload ran). Each case runs in a worker process
that is replaced when a case hangs. The JSON report has the counts per outcome and per class,
the share of invalid inputs rejected with a clear error, ``internal_errors`` (cases whose message
is an internal error or a traceback) and ``internal_errors_on_valid_inputs``, and every non-ok case.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import multiprocessing as mp
import os
import pickle
import shutil
import sys
import tempfile
import time
import traceback
import zipfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUTCOMES = ("ok", "clean error", "unclear error", "silent NaN", "wrong result", "data loss", "hang", "code execution")


# ----------------------------------------------------------------------------------- payloads
class _Payload:
    """Unpickling this creates the marker file (what an attacker's pickle would do)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def write_pickle_payload(path: Path, marker: Path) -> None:
    with open(path, "wb") as fh:
        pickle.dump({"format": "gsom_env.neural_fd/1", "state_dict": _Payload(marker)}, fh)


def write_torch_payload(path: Path, marker: Path) -> None:
    import torch

    torch.save({"format": "gsom_env.neural_fd/1", "x": _Payload(marker)}, path)


def write_sb3_zip_payload(path: Path, marker: Path) -> None:
    """An SB3-style model.zip whose 'data' JSON carries a cloudpickled payload."""
    import base64

    blob = base64.b64encode(pickle.dumps(_Payload(marker))).decode()
    data = {
        "policy_class": {":type:": "<class 'abc.ABCMeta'>", ":serialized:": blob},
        "observation_space": {":type:": "<class 'gymnasium.spaces.box.Box'>", ":serialized:": blob},
    }
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("data", json.dumps(data))
        z.writestr("_stable_baselines3_version", "2.9.2")
        buf = io.BytesIO()
        import torch

        torch.save({"x": _Payload(marker)}, buf)
        z.writestr("policy.pth", buf.getvalue())


# ------------------------------------------------------------------------------ case runners
def _hash(path: Path) -> str | None:
    p = Path(path)
    if not p.exists() or p.is_dir():
        return None
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _has_nan(obj) -> bool:
    if isinstance(obj, dict):
        return any(_has_nan(v) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return any(_has_nan(v) for v in obj)
    if isinstance(obj, np.ndarray) and obj.dtype.kind == "f":
        return bool(np.isnan(obj).any())
    if isinstance(obj, float):
        return obj != obj
    return False


def run_cli(argv, cwd):
    """(exit code, stdout, stderr) of ``gsom-env argv`` run in-process."""
    from gsom_env.cli import main

    out, err = io.StringIO(), io.StringIO()
    old = os.getcwd()
    os.chdir(cwd)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = main(list(argv))
            except SystemExit as e:
                rc = e.code if isinstance(e.code, int) else 2
            except BaseException:  # noqa: BLE001 - a traceback is an outcome here
                traceback.print_exc()
                rc = -1
    finally:
        os.chdir(old)
    return rc, out.getvalue(), err.getvalue()


INFO_PREFIXES = ("seeds: ",)  # informational stderr lines printed before any work (evaluate's seed notice)


def classify_cli(rc, err, expect, tokens) -> tuple[str, str]:
    lines = [
        ln
        for ln in err.strip().splitlines()
        if ln.strip() and "trust_pickle:" not in ln and not ln.startswith(INFO_PREFIXES)
    ]
    if expect == "accept":
        return ("ok", "") if rc == 0 else ("wrong result", f"valid input refused: {err.strip()[-200:]}")
    if rc == 0:
        return "wrong result", "invalid input accepted (exit 0)"
    text = " ".join(lines)
    if "Traceback" in err or rc == -1:
        return "unclear error", "traceback: " + text[-200:]
    if "internal error" in text or len(lines) != 1 or "error:" not in text:
        return "unclear error", text[-200:]
    if tokens and not any(t.lower() in text.lower() for t in tokens):
        return "unclear error", f"message does not name {tokens}: {text[-200:]}"
    return "clean error", text[-160:]


def classify_exc(err: BaseException | None, expect, tokens, result=None) -> tuple[str, str]:
    if err is None:
        if result is not None and _has_nan(result):
            return "silent NaN", "NaN in the result"
        if expect == "accept":
            return "ok", ""
        return "wrong result", "invalid input accepted"
    msg = " ".join(str(err).split())
    if expect == "accept":
        return "wrong result", f"valid input refused: {type(err).__name__}: {msg[:200]}"
    if not isinstance(err, (ValueError, FileNotFoundError, PermissionError)) or isinstance(err, (KeyError, IndexError)):
        return "unclear error", f"{type(err).__name__}: {msg[:200]}"
    if tokens and not any(t.lower() in msg.lower() for t in tokens):
        return "unclear error", f"message does not name {tokens}: {msg[:200]}"
    return "clean error", msg[:160]


# ------------------------------------------------------------------------------------ cases
def _env_steps(config, task=None, steps=20, seed=0):
    import gymnasium as gym

    import gsom_env  # noqa: F401

    env = gym.make("gsom_env/RingMixed-v0", config=config, task=task)
    obs, info = env.reset(seed=seed)
    out = [obs, info]
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(np.zeros(env.action_space.shape, np.float32))
        out += [obs, float(r), info]
        if term or trunc:
            break
    return out


def case_env_config(key, value, expect, tokens, task=None, steps=20):
    def run(tmp):
        try:
            res = _env_steps({key: value} if not isinstance(key, tuple) else {key[0]: {key[1]: value}}, task, steps)
        except Exception as err:  # noqa: BLE001
            return classify_exc(err, expect, tokens)
        return classify_exc(None, expect, tokens, res)

    return run


def case_env_dict(config, expect, tokens, task=None, steps=20):
    def run(tmp):
        try:
            res = _env_steps(config, task, steps)
        except Exception as err:  # noqa: BLE001
            return classify_exc(err, expect, tokens)
        return classify_exc(None, expect, tokens, res)

    return run


def case_action(action_fn, expect, tokens, *, num_envs=None, before_reset=False, after_end=False):
    def run(tmp):
        import gymnasium as gym

        import gsom_env  # noqa: F401

        cfg = {"control_steps": 5, "warmup_s": 5.0}
        if num_envs:
            env = gym.make_vec(
                "gsom_env/RingMixed-v0", num_envs=num_envs, vectorization_mode="vector_entry_point", config=cfg
            )
        else:
            env = gym.make("gsom_env/RingMixed-v0", config=cfg, disable_env_checker=True).unwrapped
        try:
            if not before_reset:
                env.reset(seed=0)
            if after_end:
                for _ in range(5):
                    env.step(np.zeros(env.action_space.shape, np.float32))
            res = env.step(action_fn(env))
        except Exception as err:  # noqa: BLE001
            return classify_exc(err, expect, tokens)
        if expect == "reject" and not _has_nan(res):
            return "wrong result", "invalid action accepted"
        return classify_exc(None, expect, tokens, res)

    return run


def case_multiagent(actions, expect, tokens):
    def run(tmp):
        from gsom_env.envs.multiagent import RingMultiAgentEnv

        env = RingMultiAgentEnv(config={"num_avs": 2, "control_steps": 5, "warmup_s": 5.0})
        env.reset(seed=0)
        try:
            res = env.step(actions)
        except Exception as err:  # noqa: BLE001
            return classify_exc(err, expect, tokens)
        return classify_exc(None, expect, tokens, res)

    return run


def _good_traj(n_veh=4, n_t=60, dt=0.5, ring=200.0, wrap=False):
    rows = []
    for k in range(n_veh):
        for j in range(n_t):
            x = k * ring / n_veh + 5.0 * j * dt
            rows.append((k, j * dt, (x % ring) if wrap else x, 5.0))
    return rows


def write_traj_csv(path: Path, rows, header="vehicle_id,time_s,position_m,speed_mps", comment=None):
    with open(path, "w") as fh:
        if comment:
            fh.write(comment + "\n")
        fh.write(header + "\n")
        for r in rows:
            fh.write(",".join(str(v) for v in r) + "\n")


def case_traj(make, expect, tokens, extra=()):
    def run(tmp):
        src = Path(tmp) / "traj.csv"
        make(src)
        before = _hash(src)
        rc, _, err = run_cli(
            ["reconstruct", str(src), "--dx-m", "20", "--dt-s", "10", "--out", "cells.csv", *extra], tmp
        )
        if before is not None and _hash(src) != before:
            return "data loss", "the input changed"
        out = Path(tmp) / "cells.csv"
        if rc == 0 and out.exists():
            import pandas as pd

            cells = pd.read_csv(out)
            if cells.select_dtypes("number").isna().any().any():
                return "silent NaN", "NaN in the cells table"
        return classify_cli(rc, err, expect, tokens)

    return run


def case_cli(argv_fn, expect, tokens, setup=None, check_unchanged=()):
    def run(tmp):
        if setup:
            setup(Path(tmp))
        hashes = {p: _hash(Path(tmp) / p) for p in check_unchanged}
        rc, out, err = run_cli(argv_fn(Path(tmp)), tmp)
        for p, h in hashes.items():
            if _hash(Path(tmp) / p) != h:
                return "data loss", f"{p} changed"
        leftovers = [f.name for f in Path(tmp).rglob("*") if "gsomtmp" in f.name or ".tmp." in f.name]
        if leftovers:
            return "data loss", f"temporary files left: {leftovers[:3]}"
        return classify_cli(rc, err, expect, tokens)

    return run


def case_payload(plant, trigger, tokens=("pickle", "trust")):
    """Plant a payload with ``plant(tmp, marker)``; ``trigger(tmp)`` returns (rc|exception)."""

    def run(tmp):
        marker = Path(tmp) / "PWNED"
        plant(Path(tmp), marker)
        try:
            res = trigger(Path(tmp))
            err = None
        except Exception as e:  # noqa: BLE001
            res, err = None, e
        if marker.exists():
            return "code execution", "the payload ran"
        if isinstance(res, tuple):  # CLI result
            rc, _, stderr = res
            return classify_cli(rc, stderr, "reject", tokens)
        return classify_exc(err, "reject", tokens)

    return run


def _sample_cells(tmp: Path, name="cells.csv", n=200, seed=0):
    rng = np.random.default_rng(seed)
    rho = rng.uniform(0.005, 0.1, n)
    v = 25.0 * (1 - rho / 0.14)
    lines = ["t0_s,t1_s,x0_m,x1_m,density_vpm,flow_vps,speed_mps,n_vehicles,omega"]
    for i in range(n):
        lines.append(
            f"{(i // 10) * 30},{(i // 10 + 1) * 30},{(i % 10) * 30},{(i % 10 + 1) * 30},{rho[i]},"
            f"{rho[i] * v[i]},{v[i]},3,{20 + rng.normal()}"
        )
    (tmp / name).write_text("\n".join(lines) + "\n")


def build_cases(seed: int = 0) -> list[tuple[str, str, object]]:  # noqa: C901 - a catalogue
    rng = np.random.default_rng(seed)
    cases: list[tuple[str, str, object]] = []
    add = lambda cls, name, fn: cases.append((cls, name, fn))  # noqa: E731

    # ------------------------------------------------------------ env configs
    numeric = [
        "ring_length_m",
        "vehicle_length_m",
        "dt_s",
        "warmup_s",
        "control_steps",
        "num_vehicles",
        "num_avs",
        "speed_tracking_s",
        "speed_offset_mps",
        "max_accel_mps2",
        "max_decel_mps2",
        "failsafe_min_gap_m",
        "max_speed_mps",
        "cell_dx_m",
        "cell_dt_s",
        "macro_cells",
        "obs_mean_speed_s",
        "human_accel_noise_mps2",
        "initial_perturbation_m",
        "max_ring_length_m",
        "gap_scale_m",
        "human_omega_L",
    ]
    bad = [float("nan"), float("inf"), -float("inf"), -1.0, 1e15, "abc", True, [1, 2, 3]]
    may_be_negative = {"human_omega_L"}
    for key in numeric:
        for v in bad:
            if key in may_be_negative and v == -1.0:
                continue
            add("env_config", f"{key}={v!r}", case_env_config(key, v, "reject", [key]))
    for hk in ("tau_s", "beta_per_s", "s0_m", "time_gap_s", "v_free_mps"):
        for v in (float("nan"), float("inf"), -1.0, "x"):
            add("env_config", f"human.{hk}={v!r}", case_env_config(("human", hk), v, "reject", [hk]))
    for term in ("speed", "wave", "accel"):
        for v in (float("nan"), float("inf"), "x"):
            add(
                "env_config",
                f"reward_weights.{term}={v!r}",
                case_env_config(("reward_weights", term), v, "reject", [term]),
            )
    for L in (105.0, 110.0, 120.0, 150.0, 175.0):
        add(
            "env_config",
            f"sugiyama22 ring {L} m",
            case_env_dict({"ring_length_m": L}, "reject", ["ring_length_m", "minimum feasible", "too short"]),
        )
    add(
        "env_config",
        "paper600 ring 400 m",
        case_env_dict({"ring_length_m": 400.0}, "reject", ["ring_length_m"], task="paper600"),
    )
    add("env_config", "unknown key", case_env_dict({"speed_limit": 3}, "reject", ["speed_limit"]))
    add("env_config", "bad choice obs", case_env_dict({"obs": "pixels"}, "reject", ["obs"]))
    add("env_config", "bad choice action_mode", case_env_dict({"action_mode": "warp"}, "reject", ["action_mode"]))
    add("env_config", "cell_dt not whole steps", case_env_dict({"cell_dt_s": 0.25}, "reject", ["cell_dt_s"]))
    add(
        "env_config",
        "speed_offset without window",
        case_env_dict({"action_mode": "speed_offset"}, "reject", ["obs_mean_speed_s"]),
    )
    add("env_config", "num_avs > vehicles", case_env_dict({"num_avs": 30}, "reject", ["num_avs"]))
    add(
        "env_config",
        "fd_path missing file",
        case_env_dict({"fd_path": "/nonexistent/fd.safetensors"}, "reject", ["fd", "does not exist"]),
    )
    for name, cfg in (
        ("numpy float ring", {"ring_length_m": np.float64(235.0)}),
        ("numpy int vehicles", {"num_vehicles": np.int64(22)}),
        ("numpy float32 dt", {"dt_s": np.float32(0.1)}),
        ("tuple ring range", {"ring_length_m": (225.0, 260.0)}),
        ("numpy array ring range", {"ring_length_m": np.array([225.0, 260.0])}),
        ("int speed", {"max_speed_mps": 20}),
        ("speed action", {"action_mode": "speed"}),
        ("noise", {"human_accel_noise_mps2": 0.3}),
    ):
        add("env_config", f"valid: {name}", case_env_dict(cfg, "accept", []))
    for task in ("sugiyama22", "paper600", "hetero"):
        add("env_config", f"valid task {task}", case_env_dict({"control_steps": 30}, "accept", [], task=task))

    # ------------------------------------------------------------ actions
    one = lambda v: lambda env: np.full(env.action_space.shape, v, dtype=np.float32)  # noqa: E731
    for v in (float("nan"), float("inf"), -float("inf")):
        add("actions", f"single {v}", case_action(one(v), "reject", ["finite"]))
        add("actions", f"vector {v}", case_action(one(v), "reject", ["finite"], num_envs=3))
    add("actions", "single wrong size", case_action(lambda env: np.zeros(3, np.float32), "reject", ["shape"]))
    add("actions", "single string", case_action(lambda env: "fast", "reject", ["action", "number", "shape"]))
    add(
        "actions",
        "vector transposed",
        case_action(lambda env: np.zeros((1, 3), np.float32), "reject", ["shape"], num_envs=3),
    )
    add(
        "actions",
        "vector too few",
        case_action(lambda env: np.zeros((2, 1), np.float32), "reject", ["shape"], num_envs=3),
    )
    add(
        "actions",
        "vector object",
        case_action(
            lambda env: np.array([[None]] * 3, dtype=object), "reject", ["number", "shape", "action"], num_envs=3
        ),
    )
    add("actions", "step before reset", case_action(one(0.0), "reject", ["reset"], before_reset=True))
    add("actions", "step after end", case_action(one(0.0), "reject", ["reset"], after_end=True))
    add("actions", "valid: huge action clipped", case_action(one(1e30), "accept", []))
    add(
        "actions",
        "valid: vector (E,) for one slot",
        case_action(lambda env: np.zeros(3, np.float32), "accept", [], num_envs=3),
    )
    add("actions", "valid: python float list", case_action(lambda env: [0.1], "accept", []))
    add("actions", "multiagent array", case_multiagent(np.zeros(2), "reject", ["dict"]))
    add("actions", "multiagent missing agent", case_multiagent({"av_0": np.zeros(1)}, "reject", ["av_1"]))
    add(
        "actions",
        "multiagent unknown agent",
        case_multiagent({"av_0": np.zeros(1), "av_1": np.zeros(1), "av_7": np.zeros(1)}, "reject", ["av_7"]),
    )
    add(
        "actions",
        "multiagent NaN",
        case_multiagent({"av_0": np.array([np.nan]), "av_1": np.zeros(1)}, "reject", ["finite"]),
    )
    add(
        "actions",
        "multiagent wrong size",
        case_multiagent({"av_0": np.zeros(4), "av_1": np.zeros(1)}, "reject", ["av_0", "shape", "value"]),
    )
    add(
        "actions",
        "valid: multiagent dict",
        case_multiagent({"av_0": np.zeros(1), "av_1": np.array([0.3])}, "accept", []),
    )

    # ------------------------------------------------------------ trajectory tables
    good = _good_traj()
    header = "vehicle_id,time_s,position_m,speed_mps"

    def mk(rows, hdr=header, comment="# ring_length_m=200.0"):
        return lambda p: write_traj_csv(p, rows, hdr, comment)

    add("trajectory", "valid ring table", case_traj(mk(good), "accept", []))
    add(
        "trajectory",
        "missing speed column",
        case_traj(mk([r[:3] for r in good], "vehicle_id,time_s,position_m"), "reject", ["speed_mps"]),
    )
    add(
        "trajectory",
        "missing vehicle_id column",
        case_traj(mk([r[1:] for r in good], "time_s,position_m,speed_mps"), "reject", ["vehicle_id"]),
    )
    for col in (1, 2, 3):
        for v in ("nan", "inf", "abc", ""):
            rows = [list(r) for r in good]
            rows[int(rng.integers(5, len(rows) - 5))][col] = v
            add(
                "trajectory",
                f"{header.split(',')[col]}={v!r}",
                case_traj(mk(rows), "reject", [header.split(",")[col], "row"]),
            )
    rows = [list(r) for r in good]
    rows[10] = list(rows[9])
    add("trajectory", "duplicate sample", case_traj(mk(rows), "reject", ["duplicate"]))
    rows = [list(r) for r in good]
    rows[10][1], rows[11][1] = rows[11][1], rows[10][1]
    add("trajectory", "time backwards", case_traj(mk(rows), "reject", ["backwards", "time_s"]))
    kmh = [(k, t, x, v * 3.6) for k, t, x, v in good]
    add("trajectory", "speed in km/h labelled SI", case_traj(mk(kmh), "reject", ["speed_mps", "km/h"]))
    feet = [(k, t, x / 0.3048, v) for k, t, x, v in good]
    add("trajectory", "position in feet labelled SI", case_traj(mk(feet), "reject", ["position_m", "feet", "ft"]))
    over = [(k, t, (x if k != 1 else x - 50.0 + 1.0), v) for k, t, x, v in good]
    over = [(k, t, x, v) for k, t, x, v in good] + [(9, t, x + 1.0, v) for k, t, x, v in good if k == 0]
    add(
        "trajectory",
        "overlapping vehicles",
        case_traj(mk(over, header + ",leader_id" if False else header), "reject", ["overlap", "gap"]),
    )
    wrapped = _good_traj(wrap=True)
    add(
        "trajectory",
        "wrapped positions without ring length",
        case_traj(mk(wrapped, comment=None), "reject", ["ring", "wrap"]),
    )
    add("trajectory", "valid: wrapped with ring length", case_traj(mk(wrapped), "accept", []))
    add(
        "trajectory",
        "unit-suffixed column",
        case_traj(mk(good, "vehicle_id,time_s,position_ft,speed_mps"), "reject", ["position_ft"]),
    )
    add(
        "trajectory",
        "empty file",
        case_traj(lambda p: p.write_text(""), "reject", ["traj.csv", "empty", "column", "rows"]),
    )
    add("trajectory", "header only", case_traj(lambda p: p.write_text(header + "\n"), "reject", ["rows", "empty"]))
    add(
        "trajectory",
        "binary garbage",
        case_traj(lambda p: p.write_bytes(bytes(rng.integers(0, 256, 4000, dtype=np.uint8))), "reject", ["traj.csv"]),
    )
    add(
        "trajectory",
        "huge values",
        case_traj(
            mk([(k, t, x * 1e200, v) for k, t, x, v in good]), "reject", ["position_m", "speed", "implausible", "ring"]
        ),
    )
    add(
        "trajectory",
        "negative length",
        case_traj(mk([(k, t, x, v, -5) for k, t, x, v in good], header + ",length_m"), "reject", ["length_m"]),
    )
    add(
        "trajectory",
        "directory as file",
        case_cli(
            lambda t: ["reconstruct", str(t), "--dx-m", "20", "--dt-s", "10", "--out", "c.csv"],
            "reject",
            ["director", "file type", "file"],
        ),
    )
    add(
        "trajectory",
        "nonexistent file",
        case_cli(
            lambda t: ["reconstruct", "nope.csv", "--dx-m", "20", "--dt-s", "10", "--out", "c.csv"],
            "reject",
            ["nope.csv"],
        ),
    )
    for _ in range(20):  # random corruptions of a good table
        rows = [list(r) for r in good]
        i, c = int(rng.integers(0, len(rows))), int(rng.integers(1, 4))
        rows[i][c] = rng.choice(["nan", "-inf", "1e999", "x1", "--", "0x10"])
        add(
            "trajectory",
            f"random cell row {i} col {c} = {rows[i][c]}",
            case_traj(mk(rows), "reject", [header.split(",")[c], "row"]),
        )

    # ------------------------------------------------------------ payloads
    def plant_fd(kind):
        def plant(tmp, marker):
            (write_pickle_payload if kind == "pickle" else write_torch_payload)(tmp / "fd.pt", marker)
            _sample_cells(tmp)

        return plant

    for kind in ("pickle", "torch"):
        add(
            "payload",
            f"fd eval ({kind})",
            case_payload(plant_fd(kind), lambda t: run_cli(["fd", "eval", "fd.pt", "cells.csv"], t)),
        )
        add(
            "payload",
            f"macro --fd ({kind})",
            case_payload(
                plant_fd(kind),
                lambda t: run_cli(
                    ["macro", "--cells", "cells.csv", "--fd", "fd.pt", "--model", "gsom", "--out", "m"], t
                ),
            ),
        )
        add(
            "payload",
            f"convert without --trust-pickle ({kind})",
            case_payload(plant_fd(kind), lambda t: run_cli(["convert", "fd.pt"], t)),
        )
        for key in ("fd_path", "fd1_path"):
            add(
                "payload",
                f"env {key} ({kind})",
                case_payload(plant_fd(kind), lambda t, key=key: _env_steps({key: str(t / "fd.pt")})),
            )
        add(
            "payload",
            f"env mapping_path ({kind})",
            case_payload(
                plant_fd(kind),
                lambda t: _env_steps({"attributes": "data-driven", "mapping_path": str(t / "fd.pt")}, task="hetero"),
            ),
        )

        def lib_fd(t):
            from gsom_env.recon import fd as fdm

            return fdm.load(t / "fd.pt")

        def lib_map(t):
            from gsom_env.recon.mapping import OmegaMapping

            return OmegaMapping.load(t / "fd.pt")

        add("payload", f"recon.fd.load ({kind})", case_payload(plant_fd(kind), lib_fd))
        add("payload", f"OmegaMapping.load ({kind})", case_payload(plant_fd(kind), lib_map))

    def plant_policy(with_zip=True, with_pkl=True):
        def plant(tmp, marker):
            d = tmp / "pol"
            d.mkdir()
            if with_zip:
                write_sb3_zip_payload(d / "model.zip", marker)
            if with_pkl:
                write_pickle_payload(d / "vecnormalize.pkl", marker)
            (d / "config.json").write_text(json.dumps({"task": "sugiyama22", "algo": "ppo"}))

        return plant

    for zip_, pkl in ((True, True), (True, False), (False, True)):
        label = f"zip={zip_} pkl={pkl}"
        add(
            "payload",
            f"evaluate policy folder ({label})",
            case_payload(
                plant_policy(zip_, pkl),
                lambda t: run_cli(
                    ["evaluate", "--task", "sugiyama22", "--policy", "pol", "--episodes", "1", "--json", "e.json"], t
                ),
                tokens=("pickle", "trust", "policy", "pol"),
            ),
        )
        add(
            "payload",
            f"evaluate model.zip ({label})",
            case_payload(
                plant_policy(zip_, pkl),
                lambda t: run_cli(
                    [
                        "evaluate",
                        "--task",
                        "sugiyama22",
                        "--policy",
                        "pol/model.zip",
                        "--episodes",
                        "1",
                        "--json",
                        "e.json",
                    ],
                    t,
                ),
                tokens=("pickle", "trust", "model.zip", "pol"),
            ),
        )

        def lb(t):
            (t / "reg.json").write_text(json.dumps([{"name": "evil", "path": str(t / "pol"), "task": "sugiyama22"}]))
            rc, out, err = run_cli(
                ["leaderboard", "--out", "lb", "--registry", "reg.json", "--episodes", "1", "--tasks", "sugiyama22"], t
            )
            board = t / "lb" / "leaderboard.json"
            if rc == 0 and board.exists():  # evaluated, with the malicious entry reported as not evaluable
                entry = [e for e in json.loads(board.read_text()) if e.get("name") == "evil"]
                if entry and "error" in entry[0]:  # the planted entry is listed as refused, with the reason
                    return 2, "", f"gsom-env leaderboard: error: evil entry refused: {entry[0]['error']}\n"
            return rc, out, err

        add("payload", f"leaderboard registry ({label})", case_payload(plant_policy(zip_, pkl), lb))

    def plant_ckpt(tmp, marker):
        ck = tmp / "run" / "checkpoints"
        ck.mkdir(parents=True)
        write_sb3_zip_payload(ck / "rl_model_1024_steps.zip", marker)
        write_pickle_payload(ck / "rl_model_vecnormalize_1024_steps.pkl", marker)
        step = ck / "step_1024"
        step.mkdir()
        write_pickle_payload(step / "optimizer.safetensors", marker)
        write_pickle_payload(step / "policy.safetensors", marker)
        (step / "config.json").write_text("{}")

    add(
        "payload",
        "train --resume on planted checkpoints",
        case_payload(
            plant_ckpt,
            lambda t: run_cli(
                [
                    "train",
                    "--task",
                    "sugiyama22",
                    "--timesteps",
                    "256",
                    "--num-envs",
                    "2",
                    "--out",
                    "run",
                    "--resume",
                    "--no-progress",
                    "--config",
                    json.dumps({"control_steps": 20, "warmup_s": 2.0}),
                    "--train-config",
                    json.dumps(
                        {
                            "n_steps": 64,
                            "batch_size": 64,
                            "n_epochs": 1,
                            "eval_envs": 1,
                            "eval_freq_steps": 10**9,
                            "checkpoint_freq_steps": 10**9,
                        }
                    ),
                ],
                t,
            ),
            tokens=("pickle", "trust", "optimizer", "policy", "checkpoint", "step_1024"),
        ),
    )

    def bad_safetensors(meta, name="fd.safetensors"):
        def plant(tmp, marker):
            hdr = json.dumps({"__metadata__": {"gsom_env": json.dumps(meta)}}).encode()
            (tmp / name).write_bytes(len(hdr).to_bytes(8, "little") + hdr)
            _sample_cells(tmp)

        return plant

    for meta in (
        {"format": "gsom_env.neural_fd/2", "config": {"inputs": 1, "hidden_layers": 10**6, "width": 10**6}},
        {"format": "gsom_env.neural_fd/2", "config": {"inputs": 1}, "normalization": {"rho_lo": "x"}},
        {"format": "gsom_env.analytic_fd/2", "spec": {"kind": "__import__", "params": {}}},
        {"format": "gsom_env.analytic_fd/2", "spec": {"kind": "ovm", "params": {"s0_m": float("nan")}}},
        {"format": "other"},
    ):
        add(
            "payload",
            f"malformed safetensors FD {str(meta)[:60]}",
            case_payload(
                bad_safetensors(meta),
                lambda t: run_cli(["fd", "eval", "fd.safetensors", "cells.csv"], t),
                tokens=("fd", "format", "config", "normalization", "spec", "kind", "s0_m", "hidden_layers"),
            ),
        )

    # ------------------------------------------------------------ CLI numbers
    traj_setup = lambda t: write_traj_csv(t / "traj.csv", good, header, "# ring_length_m=200.0")  # noqa: E731
    for flag, base in (
        ("--dx-m", ["reconstruct", "traj.csv", "--dt-s", "10", "--out", "c.csv"]),
        ("--dt-s", ["reconstruct", "traj.csv", "--dx-m", "20", "--out", "c.csv"]),
        ("--ring-length-m", ["reconstruct", "traj.csv", "--dx-m", "20", "--dt-s", "10", "--out", "c.csv"]),
    ):
        for v in ("nan", "inf", "-1", "0", "abc"):
            add(
                "cli_numbers",
                f"reconstruct {flag} {v}",
                case_cli(lambda t, f=flag, v=v, b=base: b + [f, v], "reject", [flag], setup=traj_setup),
            )
    add(
        "cli_numbers",
        "reconstruct tiny cells (memory)",
        case_cli(
            lambda t: ["reconstruct", "traj.csv", "--dx-m", "1e-6", "--dt-s", "1e-6", "--out", "c.csv"],
            "reject",
            ["memory"],
            setup=traj_setup,
        ),
    )
    sim = ["simulate", "--scenario", "hv", "--out", "s.csv"]
    for flag, _ok in (
        ("--vehicles", "20"),
        ("--duration-s", "30"),
        ("--dt-s", "0.1"),
        ("--sample-dt-s", "0.5"),
        ("--ring-length-m", "600"),
    ):
        rest = [x for pair in (("--vehicles", "20"), ("--duration-s", "30")) if pair[0] != flag for x in pair]
        for v in ("nan", "inf", "-3", "0", "abc"):
            add(
                "cli_numbers",
                f"simulate {flag} {v}",
                case_cli(lambda t, f=flag, v=v, r=rest: sim + r + [f, v], "reject", [flag]),
            )
    add(
        "cli_numbers",
        "simulate too long (memory)",
        case_cli(
            lambda t: sim + ["--vehicles", "20", "--duration-s", "1e12"], "reject", ["memory", "duration", "steps"]
        ),
    )
    for flag in ("--episodes",):
        for v in ("0", "-1", "nan", "11", "1e9"):
            add(
                "cli_numbers",
                f"evaluate {flag} {v}",
                case_cli(
                    lambda t, v=v, f=flag: [
                        "evaluate",
                        "--task",
                        "sugiyama22",
                        "--policy",
                        "human",
                        f,
                        v,
                        "--json",
                        "e.json",
                    ],
                    "reject",
                    [flag],
                ),
            )
    for key, v in (("gamma", "x"), ("learning_rate", -1), ("net_arch", "big"), ("n_steps", 0), ("bogus", 1)):
        add(
            "cli_numbers",
            f"train --train-config {key}={v!r}",
            case_cli(
                lambda t, k=key, v=v: [
                    "train",
                    "--task",
                    "sugiyama22",
                    "--timesteps",
                    "100",
                    "--out",
                    "r",
                    "--train-config",
                    json.dumps({k: v}),
                ],
                "reject",
                [key],
            ),
        )
    add(
        "cli_numbers",
        "train --config not JSON",
        case_cli(
            lambda t: ["train", "--task", "sugiyama22", "--timesteps", "100", "--out", "r", "--config", "{oops"],
            "reject",
            ["--config", "JSON"],
        ),
    )
    add(
        "cli_numbers",
        "train --num-envs huge (memory)",
        case_cli(
            lambda t: ["train", "--task", "sugiyama22", "--timesteps", "100", "--out", "r", "--num-envs", "2000000000"],
            "reject",
            ["memory", "envs"],
        ),
    )
    for flag, v in (("--sub-cells", "0"), ("--sub-cells", "nan"), ("--ring-length-m", "-5")):
        add(
            "cli_numbers",
            f"macro {flag} {v}",
            case_cli(
                lambda t, f=flag, v=v: ["macro", "--cells", "cells.csv", "--model", "arz", "--out", "m", f, v],
                "reject",
                [flag],
                setup=lambda t: _sample_cells(t),
            ),
        )
    for flag, v in (("--epochs", "0"), ("--width", "-1"), ("--hidden-layers", "nan")):
        add(
            "cli_numbers",
            f"fd fit {flag} {v}",
            case_cli(
                lambda t, f=flag, v=v: ["fd", "fit", "cells.csv", "--inputs", "rho", "--out", "fd.safetensors", f, v],
                "reject",
                [flag],
                setup=lambda t: _sample_cells(t),
            ),
        )

    # ------------------------------------------------------------ outputs
    def link_setup(kind):
        def s(t):
            traj_setup(t)
            if kind == "symlink":
                (t / "alias.csv").symlink_to(t / "traj.csv")
            elif kind == "hardlink":
                os.link(t / "traj.csv", t / "alias.csv")

        return s

    for spelling, target in (
        ("same", "traj.csv"),
        ("dot", "./traj.csv"),
        ("abs", None),
        ("symlink", "alias.csv"),
        ("hardlink", "alias.csv"),
        ("parent", "../{d}/traj.csv"),
    ):

        def argv(t, target=target):
            out = str(t / "traj.csv") if target is None else target.format(d=t.name)
            return ["reconstruct", "traj.csv", "--dx-m", "20", "--dt-s", "10", "--out", out]

        add(
            "outputs",
            f"reconstruct --out = input ({spelling})",
            case_cli(argv, "reject", ["input"], setup=link_setup(spelling), check_unchanged=("traj.csv",)),
        )
    add(
        "outputs",
        "import-ngsim --out = input",
        case_cli(
            lambda t: ["import-ngsim", "traj.csv", "--out", "traj.csv"],
            "reject",
            ["input"],
            setup=traj_setup,
            check_unchanged=("traj.csv",),
        ),
    )
    add(
        "outputs",
        "attributes --out = input",
        case_cli(
            lambda t: ["attributes", "traj.csv", "--out", "traj.csv", "--generations", "2"],
            "reject",
            ["input"],
            setup=traj_setup,
            check_unchanged=("traj.csv",),
        ),
    )
    add(
        "outputs",
        "fd fit --out = input",
        case_cli(
            lambda t: ["fd", "fit", "cells.csv", "--inputs", "rho", "--out", "cells.csv", "--epochs", "5"],
            "reject",
            ["input"],
            setup=lambda t: _sample_cells(t),
            check_unchanged=("cells.csv",),
        ),
    )

    def failing_fit_setup(t):
        (t / "cells.csv").write_text("density_vpm,speed_mps\n0.01,10\n0.01,11\n0.01,12\n")
        (t / "fd.safetensors").write_bytes(b"existing result")

    add(
        "outputs",
        "failing fd fit keeps the existing output",
        case_cli(
            lambda t: ["fd", "fit", "cells.csv", "--inputs", "rho", "--out", "fd.safetensors", "--epochs", "5"],
            "reject",
            ["density"],
            setup=failing_fit_setup,
            check_unchanged=("fd.safetensors", "cells.csv"),
        ),
    )

    def killed_writer(tmp):
        """A writer killed half-way must leave the old output or none, never a truncated file."""
        import subprocess

        traj = Path(tmp) / "big.csv"
        write_traj_csv(traj, _good_traj(n_veh=40, n_t=3000, dt=0.1, ring=2000.0), header, "# ring_length_m=2000.0")
        out = Path(tmp) / "cells.csv"
        out.write_text("old\n")
        for delay in (0.3, 0.8, 1.5, 2.5):
            p = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "gsom_env.cli",
                    "reconstruct",
                    str(traj),
                    "--dx-m",
                    "0.5",
                    "--dt-s",
                    "0.1",
                    "--out",
                    str(out),
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                cwd=tmp,
            )
            time.sleep(delay)
            p.kill()
            p.wait()
            text = out.read_text() if out.exists() else None
            if text is not None and text != "old\n":
                import pandas as pd

                try:
                    df = pd.read_csv(out)
                except Exception:  # noqa: BLE001
                    return "data loss", f"truncated output after a kill at {delay} s"
                if len(df) == 0:
                    return "data loss", f"empty output after a kill at {delay} s"
        return "ok", ""

    add("outputs", "writer killed half-way", killed_writer)
    datapath_cases(add, rng)
    return cases


# ------------------------------------------------------------------------- data path (issue 24)
def _platoon(n_veh=3, hz=10.0, ids="int", leader="blank", runs=False, lanes=False, lengths="5m", ring=None, T=40.0):
    """A platoon whose vehicle k drives the leader's smooth speed profile k x 1.5 s later and
    k x 12 m further back (speed = d(position)/dt exactly); every documented layout."""
    import pandas as pd

    t = np.round(np.arange(0.0, T + 1e-9, 1.0 / hz), 9)
    X = lambda s: 12.0 * s + 4.0 * 20.0 / (2 * np.pi) * (1 - np.cos(2 * np.pi * s / 20.0))  # noqa: E731
    V = lambda s: 12.0 + 4.0 * np.sin(2 * np.pi * s / 20.0)  # noqa: E731
    frames = []
    for r in range(2 if runs else 1):
        for k in range(n_veh):
            vid = r * 10 + k if ids == "int" else f"r{r}/v{k}"
            lead = (r * 10 + k - 1 if ids == "int" else f"r{r}/v{k - 1}") if k else None
            if ring is not None and k == 0 and leader == "present":
                lead = r * 10 + n_veh - 1 if ids == "int" else f"r{r}/v{n_veh - 1}"
            x = X(t - 1.5 * k) - 12.0 * k + 100.0
            f = pd.DataFrame(
                {
                    "vehicle_id": vid,
                    "time_s": t + (1000.0 * r if ring is not None else 0.0),
                    "position_m": np.mod(x, ring) if ring is not None else x,
                    "speed_mps": V(t - 1.5 * k),
                    "length_m": 0.0 if (lengths == "net" and k == 0) else 5.0,
                    "leader_id": lead,
                }
            )
            if runs:
                f["run_id"] = f"run{r}"
            if lanes:
                f["lane_id"] = r + 1
            frames.append(f)
    df = pd.concat(frames, ignore_index=True)
    if leader == "absent":
        df = df.drop(columns="leader_id")
    return df


def _write_df(path: Path, df, ring=None) -> None:
    with open(path, "w") as fh:
        if ring is not None:
            fh.write(f"# gsom_env trajectory; ring_length_m={ring}\n")
        df.to_csv(fh, index=False)


def _drivers_csv(path: Path, ids, **over) -> None:
    import pandas as pd

    d = pd.DataFrame(
        {
            "vehicle_id": list(ids),
            "tau_s": 1.0,
            "beta_per_s": 0.5,
            "s0_m": 3.0,
            "T_s": 1.1,
            "v_free_mps": 20.0,
            "omega_L": 1.0,
            "status": "ok",
        }
    )
    for k, v in over.items():
        d[k] = d[k].astype(object)
        d.loc[0, k] = v
    d.to_csv(path, index=False)


def case_outputs_finite(argv_fn, setup, expect, tokens, outputs=()):
    """A CLI case that also fails on NaN in the named output tables (``silent NaN``)."""

    def run(tmp):
        t = Path(tmp)
        setup(t)
        rc, out, err = run_cli(argv_fn(t), tmp)
        leftovers = [f.name for f in t.rglob("*") if "gsomtmp" in f.name or f.name.endswith(".tmp.csv")]
        if leftovers:
            return "data loss", f"temporary files left: {leftovers[:3]}"
        if rc == 0:
            import pandas as pd

            for o in outputs:
                df = pd.read_csv(t / o)
                num = df.select_dtypes("number")
                if num.isna().any().any():
                    return "silent NaN", f"NaN in {o} ({list(num.columns[num.isna().any()])})"
        return classify_cli(rc, err, expect, tokens)

    return run


def datapath_cases(add, rng) -> None:  # noqa: C901 - a catalogue
    """The commands of issue 24 on every valid layout and each documented kind of bad input."""
    FAST = ["--generations", "5", "--islands", "1", "--population", "8", "--min-agree", "1", "--min-pair-s", "5"]
    FAST += ["--no-plots"]
    layouts = []
    for ids in ("int", "str"):
        for leader in ("present", "blank", "absent"):
            for hz in (1.0, 10.0, 30.0):
                layouts.append(dict(ids=ids, leader=leader, hz=hz))
    layouts += [
        dict(runs=True),
        dict(runs=True, lanes=True),
        dict(lengths="net"),
        dict(ring=120.0, leader="present"),
        dict(ring=120.0, leader="absent"),
        dict(ring=120.0, leader="absent", runs=True),
    ]
    for kw in layouts:
        label = ",".join(f"{k}={v}" for k, v in kw.items())
        ring = kw.get("ring")

        def setup(t, kw=kw, ring=ring):
            _write_df(t / "traj.csv", _platoon(**kw), ring)

        add(
            "datapath",
            f"valid: attributes {label}",
            case_outputs_finite(
                lambda t: ["attributes", "traj.csv", "--out", "out/drivers.csv", *FAST], setup, "accept", []
            ),
        )
        dx = "15" if ring else "25"
        add(
            "datapath",
            f"valid: reconstruct {label}",
            case_outputs_finite(
                lambda t, dx=dx: ["reconstruct", "traj.csv", "--dx-m", dx, "--dt-s", "5", "--out", "c.csv"],
                setup,
                "accept",
                [],
                outputs=("c.csv",),
            ),
        )
    # plots and the example fits: the default attributes run (leaders with a blank leader_id, int ids)
    add(
        "datapath",
        "valid: attributes with figures (blank leader_id, int ids)",
        case_outputs_finite(
            lambda t: ["attributes", "traj.csv", "--out", "out/drivers.csv", *FAST[:-1]],
            lambda t: _write_df(t / "traj.csv", _platoon(leader="blank")),
            "accept",
            [],
        ),
    )
    # the second car-following law (issue 23): IDM calibration on the blank-leader_id and the ring layouts
    for label, kw, ring in (("blank leader_id", dict(leader="blank"), None), ("ring", dict(ring=120.0), 120.0)):
        add(
            "datapath",
            f"valid: attributes --model idm ({label})",
            case_outputs_finite(
                lambda t: ["attributes", "traj.csv", "--out", "out/drivers.csv", "--model", "idm", *FAST[:-1]],
                lambda t, kw=kw, ring=ring: _write_df(t / "traj.csv", _platoon(**kw), ring),
                "accept",
                [],
            ),
        )
    # bad trajectory tables: the same refusal from attributes and reconstruct
    import pandas as pd

    base = _platoon()
    bad_tables = {
        "rows out of order": (
            lambda d: d.assign(
                time_s=np.where(d.index == 20, d.time_s[21], np.where(d.index == 21, d.time_s[20], d.time_s))
            ),
            ["backwards", "row 21"],
        ),
        "duplicate row": (
            lambda d: pd.concat([d.iloc[:21], d.iloc[[20]], d.iloc[21:]], ignore_index=True),
            ["duplicate"],
        ),
        "NaN position": (lambda d: d.assign(position_m=d.position_m.where(d.index != 30)), ["row 30", "position_m"]),
        "speed in km/h": (lambda d: d.assign(speed_mps=d.speed_mps * 3.6), ["km/h"]),
        "overlap": (lambda d: d.assign(position_m=d.position_m + np.where(d.vehicle_id == 1, 20.0, 0.0)), ["overlap"]),
        "one row length 0": (lambda d: d.assign(length_m=np.where(d.index == 7, 0.0, 5.0)), ["row 7", "length_m"]),
        "length 40 m": (lambda d: d.assign(length_m=40.0), ["length_m"]),
        "speed 500 m/s": (lambda d: d.assign(speed_mps=d.speed_mps.where(d.index != 9, 500.0)), ["speed"]),
        "no vehicle_id": (lambda d: d.drop(columns="vehicle_id"), ["vehicle_id"]),
        "string time": (
            lambda d: d.astype({"time_s": object}).assign(time_s=["t"] + list(d.time_s[1:])),
            ["row 0", "time_s"],
        ),
    }
    for name, (change, tokens) in bad_tables.items():
        for cmd in ("attributes", "reconstruct"):
            argv = (
                (lambda t: ["attributes", "traj.csv", "--out", "out/drivers.csv", *FAST])
                if cmd == "attributes"
                else (lambda t: ["reconstruct", "traj.csv", "--dx-m", "25", "--dt-s", "5", "--out", "c.csv"])
            )
            add(
                "datapath",
                f"{cmd}: {name}",
                case_outputs_finite(argv, lambda t, c=change: _write_df(t / "traj.csv", c(base)), "reject", tokens),
            )
    for name, text, tokens in (
        ("header only", "vehicle_id,time_s,position_m,speed_mps\n", ["no rows"]),
        ("empty file", "", ["could not be read"]),
    ):
        for cmd in ("attributes", "reconstruct"):
            argv = (
                (lambda t: ["attributes", "traj.csv", "--out", "out/drivers.csv", *FAST])
                if cmd == "attributes"
                else (lambda t: ["reconstruct", "traj.csv", "--dx-m", "25", "--dt-s", "5", "--out", "c.csv"])
            )
            add(
                "datapath",
                f"{cmd}: {name}",
                case_outputs_finite(argv, lambda t, x=text: (t / "traj.csv").write_text(x), "reject", tokens),
            )
    for name, change, tokens in (
        ("drop-bad duplicates", bad_tables["duplicate row"][0], []),
        ("drop-bad NaN", bad_tables["NaN position"][0], []),
    ):
        add(
            "datapath",
            f"valid: attributes --{name}",
            case_outputs_finite(
                lambda t: ["attributes", "traj.csv", "--out", "out/drivers.csv", "--drop-bad", *FAST],
                lambda t, c=change: _write_df(t / "traj.csv", c(base)),
                "accept",
                tokens,
            ),
        )
    # reconstruct --drivers
    rec_d = ["reconstruct", "traj.csv", "--dx-m", "25", "--dt-s", "5", "--out", "c.csv", "--drivers", "d.csv"]
    for name, over, ids, expect, tokens in (
        ("ids matching nothing", {}, ["x", "y", "z"], "reject", ["none of its usable"]),
        ("NaN T_s", {"T_s": float("nan")}, [0, 1, 2], "reject", ["T_s", "row 0"]),
        ("tau_s = 0", {"tau_s": 0.0}, [0, 1, 2], "reject", ["tau_s", "row 0"]),
        ("tau_s < 0", {"tau_s": -1.0}, [0, 1, 2], "reject", ["tau_s", "row 0"]),
        ("string v_free", {"v_free_mps": "fast"}, [0, 1, 2], "reject", ["v_free_mps"]),
        ("duplicated id", {"vehicle_id": 1}, [0, 1, 2], "reject", ["twice"]),
        ("every vehicle attributed", {}, [0, 1, 2], "accept", []),
    ):

        def setup(t, over=over, ids=ids):
            _write_df(t / "traj.csv", base)
            _drivers_csv(t / "d.csv", ids, **over)

        add(
            "datapath",
            f"{'valid: ' if expect == 'accept' else ''}reconstruct --drivers {name}",
            case_outputs_finite(
                lambda t: rec_d, setup, expect, tokens, outputs=("c.csv",) if expect == "accept" else ()
            ),
        )
    add(
        "datapath",
        "reconstruct --dx-m 1e-4 --dt-s 1e-4 (memory, before allocating)",
        case_outputs_finite(
            lambda t: ["reconstruct", "traj.csv", "--dx-m", "1e-4", "--dt-s", "1e-4", "--out", "c.csv"],
            lambda t: _write_df(t / "traj.csv", base),
            "reject",
            ["memory", "--dx-m"],
        ),
    )
    # cells tables: macro, fd fit, fd eval

    def cells(t, change=None):
        ring = 120.0
        import pandas as pd

        from gsom_env.micro.trajectory import read_trajectory
        from gsom_env.recon.edie import reconstruct

        _write_df(t / "traj.csv", _platoon(ring=ring, leader="absent", hz=2.0), ring)
        df, _ = read_trajectory(t / "traj.csv")
        c = reconstruct(df, dx_m=15.0, dt_s=5.0).to_frame()
        (change(c) if change else c).to_csv(t / "cells.csv", index=False)
        from gsom_env.recon.fd import GreenshieldsFD, save_analytic

        save_analytic(GreenshieldsFD(25.0, 0.14), t / "fd.safetensors")
        del pd

    bad_cells = {
        "duplicated cell": (lambda c: pd.concat([c, c.iloc[[3]]], ignore_index=True), ["twice"], ("macro",)),
        "one row": (lambda c: c.iloc[:1], ["1 time row"], ("macro",)),
        "header only": (lambda c: c.iloc[:0], ["no rows"], ("macro", "fd fit", "fd eval")),
        "NaN density": (
            lambda c: c.assign(density_vpm=c.density_vpm.where(c.index != 4)),
            ["row 4", "density_vpm"],
            None,
        ),
        "negative speed": (
            lambda c: c.assign(speed_mps=c.speed_mps.where(c.index != 4, -5.0)),
            ["row 4", "speed_mps"],
            None,
        ),
        "1e6 x jam density": (
            lambda c: c.assign(density_vpm=c.density_vpm.where(c.index != 4, 1.4e5)),
            ["row 4", "density_vpm"],
            None,
        ),
        "string speed": (
            lambda c: c.astype({"speed_mps": object}).assign(
                speed_mps=["x" if i == 4 else v for i, v in enumerate(c.speed_mps)]
            ),
            ["row 4", "speed_mps"],
            None,
        ),
    }
    cmds = {
        "macro": lambda t: ["macro", "--cells", "cells.csv", "--model", "arz", "--out", "m"],
        "fd fit": lambda t: ["fd", "fit", "cells.csv", "--inputs", "rho", "--out", "o.safetensors", "--epochs", "5"],
        "fd eval": lambda t: ["fd", "eval", "fd.safetensors", "cells.csv"],
    }
    for name, (change, tokens, only) in bad_cells.items():
        for cmd, argv in cmds.items():
            if only is not None and cmd not in only:
                continue
            add(
                "datapath",
                f"{cmd}: {name}",
                case_outputs_finite(argv, lambda t, c=change: cells(t, c), "reject", tokens),
            )
    for cmd in ("macro", "fd eval"):
        add("datapath", f"valid: {cmd} on ring cells", case_outputs_finite(cmds[cmd], cells, "accept", []))
    # import-pairs

    def pairs_text(kind):
        t = np.round(np.arange(0, 40, 0.1), 3)
        vf = 12 + 4 * np.sin(2 * np.pi * t / 20)
        vl = 12 + 4 * np.sin(2 * np.pi * (t + 1.5) / 20)
        gap = 20 + np.concatenate([[0.0], np.cumsum(0.5 * ((vl - vf)[1:] + (vl - vf)[:-1]) * 0.1)])
        d = pd.DataFrame({"t": t, "v_follower": vf, "v_leader": vl, "spacing": gap})
        if kind == "NaN":
            d.loc[50, "v_follower"] = np.nan
        elif kind == "out of order":
            d.loc[50, "t"] = 1.0
        elif kind == "duplicate":
            d = pd.concat([d.iloc[:51], d.iloc[[50]], d.iloc[51:]], ignore_index=True)
        elif kind == "km/h":
            d[["v_follower", "v_leader"]] *= 3.6
        elif kind == "header only":
            d = d.iloc[:0]
        elif kind == "no speed column":
            d = d.drop(columns="v_leader")
        return "" if kind == "empty" else d.to_csv(index=False)

    for kind, expect, tokens in (
        ("valid", "accept", []),
        ("NaN", "reject", ["row 50", "v_follower"]),
        ("out of order", "reject", ["row 50", "backwards"]),
        ("duplicate", "reject", ["row 51", "repeats"]),
        ("km/h", "reject", ["km/h"]),
        ("header only", "reject", ["no rows"]),
        ("empty", "reject", ["empty"]),
        ("no speed column", "reject", ["v_leader"]),
    ):
        add(
            "datapath",
            f"{'valid: ' if expect == 'accept' else ''}import-pairs {kind}",
            case_outputs_finite(
                lambda t: ["import-pairs", "p.csv", "--layout", "long", "--out", "t.csv"],
                lambda t, k=kind: (t / "p.csv").write_text(pairs_text(k)),
                expect,
                tokens,
            ),
        )
    # data fetch offline, data list of a damaged copy

    def fetch_offline(tmp):
        from gsom_env.datasets import registry
        from gsom_env.datasets.registry import Dataset, RemoteFile

        ds = Dataset(
            "fuzz_demo",
            "demo",
            "o/r",
            "0" * 40,
            "",
            "x",
            "none",
            (RemoteFile("a.csv", "https://gsom-env-fuzz.invalid/a.csv", "0" * 64, 10),),
        )
        old = registry.DATASETS
        registry.DATASETS = {**old, "fuzz_demo": ds}
        try:
            rc, _, err = run_cli(["data", "fetch", "fuzz_demo", "--dest", str(tmp)], tmp)
        finally:
            registry.DATASETS = old
        return classify_cli(rc, err, "reject", ["offline?", "by hand"])

    add("datapath", "data fetch offline", fetch_offline)

    def list_damaged(tmp):
        import hashlib

        from gsom_env.datasets import registry
        from gsom_env.datasets.registry import Dataset, RemoteFile

        data = b"t,v\n0,1\n1,2\n"
        ds = Dataset(
            "fuzz_demo", "demo", "o/r", "0" * 40, "", "x", "none",
            (RemoteFile("a.csv", "file:///nonexistent", hashlib.sha256(data).hexdigest(), len(data)),),
        )  # fmt: skip
        folder = Path(tmp) / "fuzz_demo"
        folder.mkdir()
        (folder / "a.csv").write_bytes(data[:-3])  # truncated
        old, env = registry.DATASETS, os.environ.get("GSOM_ENV_DATA")
        registry.DATASETS = {"fuzz_demo": ds}
        os.environ["GSOM_ENV_DATA"] = str(tmp)
        try:
            rc, out, err = run_cli(["data", "list", "--json"], tmp)
        finally:
            registry.DATASETS = old
            if env is None:
                os.environ.pop("GSOM_ENV_DATA", None)
            else:
                os.environ["GSOM_ENV_DATA"] = env
        row = json.loads(out)["datasets"][0] if rc == 0 else {}
        if row.get("present") != 0 or not row.get("corrupt"):
            return "wrong result", f"a truncated copy is listed as present: {row}"
        return "ok", ""

    add("datapath", "valid: data list does not count a damaged copy", list_damaged)

    # tampered policy folder: a corrupt safetensors is corrupt, not "pickled, use --trust-pickle"
    def corrupt_policy(tmp):
        pol = Path(tmp) / "pol"
        pol.mkdir()
        block = {
            "format": "gsom_env.sb3_policy/1",
            "algo": "ppo",
            "net_arch": [8],
            "activation": "tanh",
            "observation_space": {"shape": [3], "low": [-1.0] * 3, "high": [1.0] * 3},
            "action_space": {"shape": [1], "low": [-1.0], "high": [1.0]},
            "normalization": False,
        }
        (pol / "config.json").write_text(json.dumps({"policy": block}))
        (pol / "policy.safetensors").write_bytes((384).to_bytes(8, "little") + b'{"a":')
        rc, _, err = run_cli(
            ["evaluate", "--task", "sugiyama22", "--policy", "pol", "--episodes", "1", "--json", "e.json"], tmp
        )
        if "pass --trust-pickle" in err or "use --trust-pickle" in err:
            return "unclear error", "a corrupt safetensors file is called pickled: " + err.strip()[-160:]
        return classify_cli(rc, err, "reject", ["corrupt"])

    add("datapath", "evaluate a policy folder with a corrupt policy.safetensors", corrupt_policy)

    def swept(tmp):
        """A killed writer's temporary is removed by the next write into the folder."""
        import subprocess

        _write_df(Path(tmp) / "traj.csv", base)
        code = (
            "import time\nfrom gsom_env.fileio import atomic_path\n"
            "with atomic_path('c.csv') as t:\n    t.write_bytes(b'x' * 100000)\n    print(t.name, flush=True)\n"
            "    time.sleep(60)\n"
        )
        p = subprocess.Popen([sys.executable, "-c", code], cwd=tmp, stdout=subprocess.PIPE, text=True)
        name = p.stdout.readline().strip()
        p.kill()
        p.wait()
        if not (Path(tmp) / name).exists():
            return "wrong result", "no temporary file to sweep"
        rc, _, err = run_cli(["reconstruct", "traj.csv", "--dx-m", "25", "--dt-s", "5", "--out", "c.csv"], tmp)
        if (Path(tmp) / name).exists():
            return "data loss", f"the killed writer's {name} is still there after the next run"
        return classify_cli(rc, err, "accept", [])

    add("datapath", "valid: a killed writer's temporary is swept by the next run", swept)


# ---------------------------------------------------------------------------------- runner
def _worker(conn):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import warnings

    warnings.filterwarnings("ignore")
    cases = build_cases()
    while True:
        msg = conn.recv()
        if msg is None:
            return
        idx = msg
        cls, name, fn = cases[idx]
        tmp = tempfile.mkdtemp(prefix="gsom_fuzz_")
        try:
            outcome, detail = fn(tmp)
        except Exception as err:  # noqa: BLE001 - the harness itself must not stop
            outcome, detail = "unclear error", f"harness: {type(err).__name__}: {err}"
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        conn.send((outcome, detail))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print the JSON report (always on; kept for the contract)")
    ap.add_argument("--cases", type=int, default=None, help="run only the first N cases")
    ap.add_argument("--only", default=None, help="run only the cases of this class")
    ap.add_argument("--timeout-s", type=float, default=30.0, help="per case; past it the case is a hang")
    ap.add_argument("--out", type=Path, default=None, help="also write the report here")
    a = ap.parse_args()
    cases = build_cases()
    order = [i for i, (cls, _, _) in enumerate(cases) if a.only in (None, cls)][: a.cases]
    ctx = mp.get_context("spawn")
    results = []

    def start():
        p_conn, c_conn = ctx.Pipe()
        pr = ctx.Process(target=_worker, args=(c_conn,), daemon=True)
        pr.start()
        return p_conn, pr

    from tqdm.auto import tqdm

    parent, proc = start()
    t0 = time.time()
    for i in tqdm(order, desc="fuzz", file=sys.stderr):
        cls, name, _ = cases[i]
        parent.send(i)
        # the first case of a worker also pays its imports and compilation
        limit = a.timeout_s + (120.0 if not results or results[-1]["outcome"] == "hang" else 0.0)
        if parent.poll(limit):
            try:
                outcome, detail = parent.recv()
            except (EOFError, ConnectionResetError):  # the worker died: a crash, not an error message
                outcome, detail = "unclear error", f"the process crashed (exit code {proc.exitcode})"
                parent, proc = start()
        else:
            outcome, detail = "hang", f"no answer within {limit:.0f} s"
            proc.kill()
            parent, proc = start()
        results.append({"class": cls, "case": name, "outcome": outcome, "detail": detail})
    parent.send(None)
    counts = {o: sum(r["outcome"] == o for r in results) for o in OUTCOMES}
    by_class = {}
    for r in results:
        by_class.setdefault(r["class"], {o: 0 for o in OUTCOMES})[r["outcome"]] += 1
    invalid = [
        r
        for r in results
        if not r["case"].startswith("valid") and r["case"] != "writer killed half-way" and "valid:" not in r["case"]
    ]
    internal = [r for r in results if "internal error" in r["detail"] or "traceback" in r["detail"].lower()]
    valid_cases = [r for r in results if r not in invalid]
    clear = sum(r["outcome"] == "clean error" for r in invalid)
    report = {
        "cases": len(results),
        "seconds": round(time.time() - t0, 1),
        "counts": counts,
        "by_class": by_class,
        "invalid_inputs": len(invalid),
        "invalid_rejected_clearly": clear,
        "invalid_rejected_clearly_pct": round(100.0 * clear / max(len(invalid), 1), 1),
        "valid_inputs": len(valid_cases),
        "valid_inputs_ok": sum(r["outcome"] == "ok" for r in valid_cases),
        "internal_errors": len(internal),
        "internal_errors_on_valid_inputs": sum(r in internal for r in valid_cases),
        "not_ok": [r for r in results if r["outcome"] not in ("ok", "clean error")],
    }
    text = json.dumps(report, indent=2)
    if a.out:
        a.out.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
