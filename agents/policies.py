"""Every kind of policy the protocol runs, behind one call: :func:`load_policy`.

A policy is a callable ``obs (E, obs_dim) -> actions (E, slots)`` with ``reset(mask=None)``,
optionally ``env_overrides`` (env keys it needs, e.g. ``human`` runs ``av_policy="human"``).
The spec given to the CLI or to :func:`load_policy` is one of

- a registered controller name (:data:`agents.controllers.CONTROLLERS`);
- ``module:callable`` or ``path/to/file.py:callable``: a Python controller
  (:mod:`agents.python_policy`: a function ``obs -> action`` or a class with ``act(obs)``).
  It runs in its own process that sees only observations (:mod:`agents.isolation`), unless
  the caller asks for ``isolate=False`` (trusted code only: in-process it can reach the
  engine);
- a trained policy folder (the safe format of :mod:`agents.policy_io`: from ``gsom-env
  train``, one of its ``checkpoints/step_*`` or its ``best`` folder);
- an RLlib training output (``gsom-env train --backend rllib``: ``policy_*/rllib_policy.safetensors``,
  one shared or one per agent);
- an SB3 ``model.zip`` (and a folder holding one): pickled, so only with ``trust_pickle``.

A trained policy's interface (observation keys, action mode, AV count) is read from its
folder's ``config.json`` (:func:`policy_interface`), never guessed; residual policies wrap
their base controller as in training.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from gsom_env.envs.config import EnvConfig as EnvConfigT
from gsom_env.envs.tasks import INTERFACE_KEYS as TASK_INTERFACE_KEYS
from gsom_env.errors import FileFormatError, GsomError

from .controllers import CONTROLLERS, make_controller
from .policy_io import LoadedPolicy, is_policy_folder, load_policy_folder
from .python_policy import PythonPolicy, make_python_policy

__all__ = ["load_policy", "policy_interface", "PythonPolicy", "INTERFACE_KEYS", "policy_kind", "policy_budget"]

# env keys that define a policy's interface (what it observes, how its action is read); the task
# owns everything else (gsom_env.envs.tasks)
INTERFACE_KEYS = TASK_INTERFACE_KEYS
PYTHON_INTERFACE = {
    "action_mode": "accel"
}  # a Python controller's actions are accelerations (a / max_accel, a / max_decel)


def policy_kind(spec: str) -> str:
    """``controller``, ``python``, ``trained``, ``rllib`` or ``sb3-zip`` (or raises a clear error)."""
    if spec in CONTROLLERS:
        return "controller"
    p = Path(spec)
    if p.exists():
        if is_policy_folder(p):
            return "trained"
        if p.is_dir() and any(p.glob("policy_*/rllib_policy.safetensors")):
            return "rllib"
        if p.is_dir() and (p / "model.zip").exists() or p.suffix == ".zip":
            return "sb3-zip"
        pickled = sorted(q.name for q in p.glob("*.pkl")) if p.is_dir() else []
        hint = (
            f"; it holds pickled file(s) {pickled}, which are never loaded on their own (an SB3 model.zip beside "
            "them loads with --trust-pickle; `gsom-env convert` rewrites one in the safe format)"
            if pickled
            else ""
        )
        raise GsomError(
            f"{spec} is neither a policy folder (policy.safetensors + config.json) nor an SB3 model.zip{hint}"
        )
    if ":" in spec:
        return "python"
    raise GsomError(
        f"unknown policy {spec!r}: not a controller ({', '.join(CONTROLLERS)}), no such file or folder, "
        "and not module:callable"
    )


def _folder(spec: str) -> Path:
    p = Path(spec)
    return p if p.is_dir() else p.parent


def _meta(spec: str) -> dict:
    cfg = _folder(spec) / "config.json"
    if not cfg.exists():
        return {}
    try:
        meta = json.loads(cfg.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise FileFormatError(f"{cfg} is not valid JSON ({err})") from None
    return meta if isinstance(meta, dict) else {}


def policy_interface(spec: str, task: str | None = None, physics: dict | None = None) -> dict:
    """The interface keys (:data:`INTERFACE_KEYS`) a policy declares: a controller's ``interface``
    (classic controllers: the ``accel`` action mode), a trained policy's from its ``config.json``
    (a Python controller: :data:`PYTHON_INTERFACE`, accelerations as the classic controllers';
    ``evaluate``'s ``--env.<key>`` interface flags change it). A trained policy's folder must not declare physics other than its task's: on its own
    ``task``, a physical key (:data:`gsom_env.envs.tasks.PHYSICAL_KEYS`) of its ``env_config`` that
    differs from the task's (with the caller's own ``physics`` overrides, if any) is refused, naming
    the key and the task's value; on another task (``--allow-task-mismatch``) only its interface is taken."""
    kind = policy_kind(spec)
    if kind == "controller":
        from .controllers import controller_interface

        return controller_interface(spec)
    if kind == "python":
        return dict(PYTHON_INTERFACE)
    if kind not in ("trained", "sb3-zip", "rllib"):
        return {}
    meta = _meta(spec)
    env_cfg = meta.get("env_config", {}) if isinstance(meta.get("env_config"), dict) else {}
    if task is not None and task == meta.get("task"):
        from gsom_env.envs.tasks import check_physics

        check_physics(task, env_cfg, where=f"{_folder(spec) / 'config.json'} (env_config)", base=physics)
    out = {k: env_cfg[k] for k in INTERFACE_KEYS if k in env_cfg}
    if out.get("gap_scale_m") is None and "ring_length_m" in env_cfg:
        out["gap_scale_m"] = float(max(np.atleast_1d(env_cfg["ring_length_m"])))  # the training scaling
    return out


def policy_budget(spec: str) -> dict:
    """Training budget of a trained policy; zeros for controllers.

    ``decisions``: policy decisions of the training run (SB3's timesteps: one per ring per
    step() call, or one per AV with ``--multi-agent``); ``simulator_steps``: steps of dt_s the
    training rings were simulated, decisions / AVs per ring x ``action_repeat`` (a policy with
    action_repeat 10 trained for 2 M decisions used 20 M simulator steps); ``agents_per_ring``,
    ``action_repeat``, ``wall_time_s`` and the training ``seeds``."""
    if policy_kind(spec) not in ("trained", "sb3-zip"):
        return {
            "simulator_steps": 0,
            "decisions": 0,
            "action_repeat": None,
            "agents_per_ring": None,
            "wall_time_s": 0.0,
            "seeds": [],
            "kind": "no training",
        }
    meta = _meta(spec)
    tc = meta.get("train_config", {}) if isinstance(meta.get("train_config"), dict) else {}
    env = meta.get("env_config", {}) if isinstance(meta.get("env_config"), dict) else {}
    summ = _folder(spec) / "train_summary.json"
    try:
        s = json.loads(summ.read_text()) if summ.exists() else {}
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise FileFormatError(f"{summ} is not valid JSON ({err})") from None
    decisions = int(s.get("timesteps", tc.get("timesteps", 0)) or 0)
    repeat = int(env.get("action_repeat", tc.get("env_config", {}).get("action_repeat", 1)) or 1)
    agents = _entries_per_ring(meta, env) if tc.get("multi_agent") else 1
    return {
        "simulator_steps": decisions // agents * repeat,
        "decisions": decisions,
        "action_repeat": repeat,
        "agents_per_ring": agents,
        "wall_time_s": float(s.get("seconds", 0.0) or 0.0),
        "seeds": [tc.get("seed")] if "seed" in tc else [],
        "kind": "trained",
    }


def _entries_per_ring(meta: dict, env: dict) -> int:
    """Entries per ring of a shared per-AV training run: its AV slots (the largest AV count)."""
    from gsom_env.envs.config import ConfigError, make_env_config

    try:
        names = {f.name for f in dataclasses.fields(EnvConfigT)}
        known = {k: v for k, v in env.items() if k in names}
        return make_env_config({**known, "task": None}, meta.get("task")).slots
    except (ConfigError, TypeError, ValueError):
        return max(int(env.get("num_avs") or 1), 1)


def _sb3_zip(spec: str, slots: int, trust_pickle: bool) -> LoadedPolicy:
    from .policy_io import load_sb3_pickled

    folder = _folder(spec)
    zip_path = Path(spec) / "model.zip" if Path(spec).is_dir() else Path(spec)
    meta = _meta(spec)
    model, norm = load_sb3_pickled(zip_path, str(meta.get("algo", "ppo")), trust_pickle=trust_pickle)
    ma = bool(meta.get("train_config", {}).get("multi_agent"))
    return LoadedPolicy(model.policy, norm, slots if ma else 0, meta, folder)


def load_policy(
    spec: str,
    env_config: dict | EnvConfigT,
    obs_dim: int,
    slots: int,
    *,
    task: str | None = None,
    allow_task_mismatch: bool = False,
    trust_pickle: bool = False,
    isolate: bool = True,
    limits=None,
):
    """The policy named by ``spec`` (module doc), checked against the env's spaces.

    A Python controller runs isolated (:class:`agents.isolation.IsolatedPolicy`, ``limits``
    its :class:`~agents.isolation.TimeLimits`; close it with ``.close()``) unless ``isolate`` is
    False."""
    kind = policy_kind(spec)
    if isinstance(env_config, EnvConfigT):
        env_config = env_config.as_dict()
    if kind == "controller":
        return make_controller(spec, env_config, obs_dim=obs_dim, slots=slots)
    if kind == "python":
        if isolate:
            from .isolation import IsolatedPolicy

            return IsolatedPolicy(spec, env_config, obs_dim, slots, limits=limits)
        return make_python_policy(spec, env_config, slots)
    if kind == "rllib":
        from .rllib_train import RLlibPolicy

        rl = RLlibPolicy.load(spec)
        if rl.slot_dim * slots != obs_dim:
            raise GsomError(
                f"{spec} was trained on slot observations of {rl.slot_dim} values; the env gives "
                f"{obs_dim // max(slots, 1)} per AV slot: evaluate it with the config it was trained with"
            )
        return rl
    meta = _meta(spec)
    trained_task = meta.get("task")
    if task is not None and trained_task is not None and trained_task != task and not allow_task_mismatch:
        raise GsomError(
            f"{spec} was trained on task {trained_task!r}, not {task!r}; evaluate it on {trained_task!r} or "
            "pass allow_task_mismatch=True (--allow-task-mismatch)"
        )
    pol = (
        load_policy_folder(_folder(spec) if Path(spec).is_file() else spec, slots=slots)
        if kind == "trained"
        else _sb3_zip(spec, slots, trust_pickle)
    )
    shape = tuple(pol.policy.observation_space.shape)
    n_act = int(pol.policy.action_space.shape[0])
    if pol.per_slot:
        if shape[0] * slots != obs_dim or n_act != 1:
            raise GsomError(
                f"{spec} is a shared per-AV policy for slot observations of shape {shape}; the env's "
                f"{slots} slots give {obs_dim // max(slots, 1)} values each: it was trained with another "
                "observation config"
            )
    else:
        if shape != (obs_dim,):
            raise GsomError(
                f"{spec} expects observations of shape {shape} but the env gives ({obs_dim},): it was "
                "trained with another observation config (obs mode, macro_cells or AV count); evaluate it "
                f"with the config it was trained with ({_folder(spec) / 'config.json'})"
            )
        if n_act != slots:
            raise GsomError(
                f"{spec} outputs {n_act} actions but the task drives {slots} AV slot(s): a policy acts per AV "
                "(a shared per-AV policy, gsom-env train --multi-agent) or for exactly the task's AV count"
            )
    tc = meta.get("train_config", {})
    if tc.get("residual_on"):
        from .residual import ResidualPolicy, make_base

        return ResidualPolicy(pol, make_base(tc["residual_on"], env_config, obs_dim, slots), tc["residual_mps"])
    return pol
