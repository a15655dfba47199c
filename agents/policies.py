"""Every kind of policy the protocol runs, behind one call: :func:`load_policy`.

A policy is a callable ``obs (E, obs_dim) -> actions (E, slots)`` with ``reset(mask=None)``,
optionally ``env_overrides`` (env keys it needs, e.g. ``human`` runs ``av_policy="human"``).
The spec given to the CLI or to :func:`load_policy` is one of

- a registered controller name (:data:`agents.controllers.CONTROLLERS`);
- ``module:callable`` or ``path/to/file.py:callable``: a Python controller. A function is
  called with one observation (obs_dim,) and returns the action (slots,) (a function that
  handles a batch (E, obs_dim) -> (E, slots) is called once per step with the whole batch); a
  class is instantiated (with the env config if its constructor takes an argument) and its
  ``act(obs)`` (or ``__call__``) is used the same way, ``reset()`` if it has one;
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

import importlib
import importlib.util
import inspect
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from gsom_env.errors import FileFormatError, GsomError

from .controllers import CONTROLLERS, make_controller
from .policy_io import LoadedPolicy, is_policy_folder, load_policy_folder

__all__ = ["load_policy", "policy_interface", "PythonPolicy", "INTERFACE_KEYS", "policy_kind", "policy_budget"]

# env keys that define a trained policy's interface (what it observes, what its action means, how
# many AVs it drives): taken from its config.json so it is evaluated as it was trained. The
# physics and the protocol (ring lengths, seeds, humans) stay the task's.
INTERFACE_KEYS = (
    "obs",
    "macro_cells",
    "obs_mean_speed_s",
    "max_speed_mps",
    "gap_scale_m",
    "action_mode",
    "action_repeat",
    "speed_tracking_s",
    "speed_offset_mps",
    "max_accel_mps2",
    "max_decel_mps2",
    "failsafe_min_gap_m",
    "num_avs",
    "av_share",
)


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


def policy_interface(spec: str, task: str | None = None) -> dict:
    """The :data:`INTERFACE_KEYS` a trained policy was trained with ({} for controllers and Python
    policies). On a ``task`` other than its own, the AV count stays the task's."""
    if policy_kind(spec) not in ("trained", "sb3-zip", "rllib"):
        return {}
    meta = _meta(spec)
    env_cfg = meta.get("env_config", {}) if isinstance(meta.get("env_config"), dict) else {}
    keys = (
        INTERFACE_KEYS
        if task in (None, meta.get("task"))
        else tuple(k for k in INTERFACE_KEYS if k not in ("num_avs", "av_share"))
    )
    out = {k: env_cfg[k] for k in keys if k in env_cfg}
    if out.get("gap_scale_m") is None and "ring_length_m" in env_cfg:
        out["gap_scale_m"] = float(max(np.atleast_1d(env_cfg["ring_length_m"])))  # the training scaling
    return out


def policy_budget(spec: str) -> dict:
    """Training budget of a trained policy (env steps, wall time, seeds); zeros for controllers."""
    if policy_kind(spec) not in ("trained", "sb3-zip"):
        return {"env_steps": 0, "wall_time_s": 0.0, "seeds": [], "kind": "no training"}
    meta = _meta(spec)
    tc = meta.get("train_config", {})
    summ = _folder(spec) / "train_summary.json"
    s = json.loads(summ.read_text()) if summ.exists() else {}
    return {
        "env_steps": int(s.get("timesteps", tc.get("timesteps", 0)) or 0),
        "wall_time_s": float(s.get("seconds", 0.0) or 0.0),
        "seeds": [tc.get("seed")] if "seed" in tc else [],
        "kind": "trained",
    }


class PythonPolicy:
    """A user's ``obs -> action`` function (or an object's ``act``) as a batched policy."""

    def __init__(self, fn, slots: int, reset=None, name: str = "python policy"):
        self.fn, self.slots, self._reset, self.name = fn, int(slots), reset, name
        self.batched: bool | None = None

    @property
    def stateful(self) -> bool:
        return self._reset is not None

    def reset(self, mask=None):
        if self._reset is not None:
            try:
                self._reset(mask)
            except TypeError:
                self._reset()

    def _check(self, a, want):
        a = np.asarray(a, dtype=np.float64)
        if a.size == int(np.prod(want)):
            return a.reshape(want)
        raise GsomError(f"{self.name} returned an action of shape {a.shape}; expected {want}")

    def __call__(self, obs):
        o = np.asarray(obs, dtype=np.float32)
        single = o.ndim == 1
        o = np.atleast_2d(o)
        n = o.shape[0]
        if self.batched is None:
            try:
                out = np.asarray(self.fn(o), dtype=np.float64)
                self.batched = out.shape in ((n, self.slots),) + (((n,),) if self.slots == 1 else ())
            except Exception:  # noqa: BLE001 - a function written for one observation
                self.batched = False
        if self.batched:
            act = self._check(self.fn(o), (n, self.slots))
        else:
            act = np.stack([self._check(self.fn(row), (self.slots,)) for row in o])
        return act[0].astype(np.float32) if single else act.astype(np.float32)


def _import_callable(spec: str) -> Callable[..., Any]:
    mod_name, _, attr = spec.rpartition(":")
    if not mod_name or not attr:
        raise GsomError(f"policy {spec!r}: write module:callable (e.g. mypkg.controllers:Damper)")
    try:
        if mod_name.endswith(".py") or "/" in mod_name:
            path = Path(mod_name)
            if not path.exists():
                raise GsomError(f"policy {spec!r}: no such file {path}")
            module_spec = importlib.util.spec_from_file_location(path.stem, path)
            if module_spec is None or module_spec.loader is None:
                raise GsomError(f"policy {spec!r}: {path} cannot be imported as a Python module")
            module = importlib.util.module_from_spec(module_spec)
            module_spec.loader.exec_module(module)
        else:
            module = importlib.import_module(mod_name)
    except GsomError:
        raise
    except Exception as err:  # noqa: BLE001 - the user's module failed to import
        raise GsomError(f"policy {spec!r}: importing {mod_name} failed ({type(err).__name__}: {err})") from None
    obj = getattr(module, attr, None)
    if obj is None:
        raise GsomError(f"policy {spec!r}: {mod_name} has no attribute {attr!r}")
    if not callable(obj):
        raise GsomError(f"policy {spec!r}: {attr} is not callable")
    return obj


def _python_policy(spec: str, env_config: dict, slots: int):
    obj = _import_callable(spec)
    if inspect.isclass(obj):
        make: Callable[..., Any] = obj  # the user's class: it takes the env config or nothing
        try:
            params = [
                p
                for p in inspect.signature(obj).parameters.values()
                if p.default is p.empty and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
            ]
        except (TypeError, ValueError):
            params = []
        inst = make(env_config) if params else make()
        fn = getattr(inst, "act", None) or inst
        if not callable(fn):
            raise GsomError(f"policy {spec!r}: the class needs an act(obs) method")
        return PythonPolicy(fn, slots, getattr(inst, "reset", None), spec)
    return PythonPolicy(obj, slots, None, spec)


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
    env_config: dict,
    obs_dim: int,
    slots: int,
    *,
    task: str | None = None,
    allow_task_mismatch: bool = False,
    trust_pickle: bool = False,
):
    """The policy named by ``spec`` (module doc), checked against the env's spaces."""
    kind = policy_kind(spec)
    if kind == "controller":
        return make_controller(spec, env_config, obs_dim=obs_dim, slots=slots)
    if kind == "python":
        return _python_policy(spec, env_config, slots)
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
            raise GsomError(f"{spec} outputs {n_act} actions; the env has {slots} AV slots")
    tc = meta.get("train_config", {})
    if tc.get("residual_on"):
        from .residual import ResidualPolicy, make_base

        return ResidualPolicy(pol, make_base(tc["residual_on"], env_config, obs_dim, slots), tc["residual_mps"])
    return pol
