"""The safe policy format: a folder that loads without unpickling anything.

A policy folder (written by ``gsom-env train``, its checkpoints and best model, or
``gsom-env convert``) holds

- ``policy.safetensors``: the network weights (an SB3 policy's ``state_dict``);
- ``normalization.json``: the observation (and return) normalisation statistics of
  VecNormalize (mean, var, count, clip, epsilon), or no file when there was none;
- ``config.json``: the run's metadata (task, train_config, env_config, versions, command) and a
  ``policy`` block: ``format`` (``gsom_env.sb3_policy/1``), ``algo``, ``net_arch``,
  ``activation``, ``log_std_init``, the observation and action spaces (shape, low, high) and
  ``normalization`` (true / false).

:func:`load_policy_folder` rebuilds the network from that block and loads the weights; a
folder whose ``config.json`` says it was trained with normalisation but has none is refused
(a policy fed unnormalised observations is a different policy). SB3 ``model.zip`` files and
``vecnormalize.pkl`` are pickles: they load only with ``trust_pickle=True`` (a line on stderr
says so) and :func:`convert_sb3_folder` rewrites them once in this format.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gsom_env.artifacts import PICKLE_KINDS, file_kind, load_tensors, save_tensors, warn_pickle
from gsom_env.errors import FileFormatError, UnsafeFileError
from gsom_env.fileio import write_json_atomic

__all__ = [
    "POLICY_FORMAT",
    "Normalization",
    "LoadedPolicy",
    "save_policy_folder",
    "load_policy_folder",
    "convert_sb3_folder",
    "is_policy_folder",
    "save_optimizer",
    "load_optimizer",
]

POLICY_FORMAT = "gsom_env.sb3_policy/1"
_ACTIVATIONS = ("tanh", "relu")


@dataclass
class Normalization:
    """VecNormalize observation statistics: o' = clip((o - mean) / sqrt(var + eps), -clip, clip)."""

    mean: np.ndarray
    var: np.ndarray
    count: float
    clip_obs: float
    epsilon: float
    ret_mean: float = 0.0
    ret_var: float = 1.0
    ret_count: float = 1e-4
    clip_reward: float = 10.0
    gamma: float = 0.99

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        return np.clip((obs - self.mean) / np.sqrt(self.var + self.epsilon), -self.clip_obs, self.clip_obs)

    @classmethod
    def from_vecnormalize(cls, vn) -> Normalization:
        return cls(
            np.asarray(vn.obs_rms.mean, float),
            np.asarray(vn.obs_rms.var, float),
            float(vn.obs_rms.count),
            float(vn.clip_obs),
            float(vn.epsilon),
            float(np.asarray(vn.ret_rms.mean)),
            float(np.asarray(vn.ret_rms.var)),
            float(vn.ret_rms.count),
            float(vn.clip_reward),
            float(vn.gamma),
        )

    def to_vecnormalize(self, vn) -> None:
        vn.obs_rms.mean[:] = self.mean
        vn.obs_rms.var[:] = self.var
        vn.obs_rms.count = self.count
        vn.ret_rms.mean = np.float64(self.ret_mean)
        vn.ret_rms.var = np.float64(self.ret_var)
        vn.ret_rms.count = self.ret_count

    def as_dict(self) -> dict:
        return {
            "format": "gsom_env.vecnormalize/1",
            "obs_mean": self.mean.tolist(),
            "obs_var": self.var.tolist(),
            "obs_count": self.count,
            "clip_obs": self.clip_obs,
            "epsilon": self.epsilon,
            "ret_mean": self.ret_mean,
            "ret_var": self.ret_var,
            "ret_count": self.ret_count,
            "clip_reward": self.clip_reward,
            "gamma": self.gamma,
        }

    @classmethod
    def from_dict(cls, d: dict, where: str, dim: int) -> Normalization:
        from gsom_env.validate import number

        try:
            mean = np.asarray(d["obs_mean"], dtype=np.float64)
            var = np.asarray(d["obs_var"], dtype=np.float64)
        except (KeyError, TypeError, ValueError):
            raise FileFormatError(f"{where}: obs_mean / obs_var missing or not numbers") from None
        if mean.shape != (dim,) or var.shape != (dim,) or not np.all(np.isfinite(mean)) or not np.all(var >= 0):
            raise FileFormatError(f"{where}: obs_mean / obs_var must be {dim} finite values (var >= 0)")
        f = {
            k: number(d.get(k, dv), f"{where} {k}", error=FileFormatError)
            for k, dv in (
                ("obs_count", 1.0),
                ("clip_obs", 10.0),
                ("epsilon", 1e-8),
                ("ret_mean", 0.0),
                ("ret_var", 1.0),
                ("ret_count", 1e-4),
                ("clip_reward", 10.0),
                ("gamma", 0.99),
            )
        }
        return cls(
            mean,
            var,
            f["obs_count"],
            f["clip_obs"],
            f["epsilon"],
            f["ret_mean"],
            f["ret_var"],
            f["ret_count"],
            f["clip_reward"],
            f["gamma"],
        )


class LoadedPolicy:
    """A trained network acting deterministically on raw observations (normalised inside).
    ``per_slot``: a shared multi-agent policy applied to every AV slot's observation."""

    stateful = False

    def __init__(self, policy, norm: Normalization | None, per_slot: int, meta: dict, folder: Path):
        self.policy, self.norm, self.per_slot, self.meta, self.folder = policy, norm, per_slot, meta, folder

    def reset(self, mask=None):
        pass

    def __call__(self, obs):
        import torch

        o = np.asarray(obs, dtype=np.float32)
        single = o.ndim == 1
        o = np.atleast_2d(o)
        n = o.shape[0]
        if self.per_slot:
            o = o.reshape(n * self.per_slot, -1)
        if self.norm is not None:
            o = self.norm.normalize(o).astype(np.float32)
        with torch.no_grad():
            act, _ = self.policy.predict(o, deterministic=True)
        act = np.asarray(act, dtype=np.float32).reshape(n, -1)
        return act[0] if single else act


def _space(s) -> dict:
    return {
        "shape": list(s.shape),
        "low": np.asarray(s.low, float).ravel().tolist(),
        "high": np.asarray(s.high, float).ravel().tolist(),
    }


def _box(d, where):
    from gymnasium import spaces

    try:
        shape = tuple(int(x) for x in d["shape"])
        low = np.asarray(d["low"], dtype=np.float32).reshape(shape)
        high = np.asarray(d["high"], dtype=np.float32).reshape(shape)
    except (KeyError, TypeError, ValueError):
        raise FileFormatError(f"{where}: a space needs shape, low and high") from None
    if len(shape) != 1 or not 1 <= shape[0] <= 100_000 or not np.all(low <= high):
        raise FileFormatError(f"{where}: unsupported space {shape}")
    return spaces.Box(low, high, dtype=np.float32)


def policy_block(
    model, *, algo: str, net_arch, activation: str = "tanh", log_std_init: float = 0.0, normalization: bool
) -> dict:
    return {
        "format": POLICY_FORMAT,
        "algo": algo,
        "net_arch": list(net_arch),
        "activation": activation,
        "log_std_init": float(log_std_init),
        "observation_space": _space(model.observation_space),
        "action_space": _space(model.action_space),
        "normalization": bool(normalization),
    }


def save_policy_folder(
    folder,
    model,
    norm: Normalization | None,
    meta: dict,
    *,
    algo: str,
    net_arch,
    activation: str = "tanh",
    log_std_init: float = 0.0,
) -> Path:
    """Write ``policy.safetensors``, ``normalization.json`` (if any) and ``config.json`` atomically."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    state = {k: v for k, v in model.policy.state_dict().items()}
    block = policy_block(
        model,
        algo=algo,
        net_arch=net_arch,
        activation=activation,
        log_std_init=log_std_init,
        normalization=norm is not None,
    )
    save_tensors(folder / "policy.safetensors", state, {"format": POLICY_FORMAT, "algo": algo})
    if norm is not None:
        write_json_atomic(folder / "normalization.json", norm.as_dict())
    elif (folder / "normalization.json").exists():
        (folder / "normalization.json").unlink()
    write_json_atomic(folder / "config.json", json.loads(json.dumps({**meta, "policy": block}, default=str)))
    return folder


def _folder_tensors(path: Path, fmt: str, what: str):
    """``load_tensors`` of a file of a policy folder or checkpoint, with messages that say what
    such a file is: it is always safetensors (gsom_env never writes a pickle into a folder), so one
    that is not is damaged or replaced, and ``--trust-pickle`` cannot and does not load it."""
    try:
        return load_tensors(path, formats=(fmt,), what=what)
    except UnsafeFileError:
        raise FileFormatError(
            f"{what} {path} is not a safetensors file: it is corrupt, truncated or was replaced (its first bytes "
            "look like a pickled file, which a policy folder never holds). It was not loaded, and --trust-pickle "
            "does not apply to it; restore the folder from its training run (or train again), or convert an SB3 "
            "model.zip once with `gsom-env convert --trust-pickle`"
        ) from None
    except FileFormatError as err:
        raise FileFormatError(
            f"{err}; a policy folder holds the safetensors written by `gsom-env train` or `gsom-env convert`: "
            "restore it from its training run (or train again)"
        ) from None


def is_policy_folder(path) -> bool:
    p = Path(path)
    return p.is_dir() and (p / "policy.safetensors").exists()


def _read_meta(folder: Path) -> dict:
    cfg = folder / "config.json"
    if not cfg.exists():
        raise FileFormatError(
            f"policy folder {folder} has no config.json (its interface: observation, action mode, "
            "AV count); it must come from `gsom-env train` or `gsom-env convert`"
        )
    try:
        meta = json.loads(cfg.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise FileFormatError(f"{cfg} is not valid JSON ({err})") from None
    if not isinstance(meta, dict):
        raise FileFormatError(f"{cfg} must hold a JSON object")
    return meta


def build_policy(block: dict, where: str):
    """An untrained SB3 policy network of the architecture in a ``policy`` block."""
    import stable_baselines3 as sb3
    import torch

    from gsom_env.validate import integer

    algo = block.get("algo", "ppo")
    if not isinstance(algo, str) or not hasattr(sb3, algo.upper()):
        raise FileFormatError(f"{where}: unknown algo {algo!r}")
    act = block.get("activation", "tanh")
    if act not in _ACTIVATIONS:
        raise FileFormatError(f"{where}: activation must be one of {_ACTIVATIONS}, got {act!r}")
    arch = block.get("net_arch", [64, 64])
    if not isinstance(arch, list) or not 0 < len(arch) <= 16:
        raise FileFormatError(f"{where}: net_arch must be a list of layer widths")
    arch = [integer(w, f"{where} net_arch", lo=1, hi=8192, error=FileFormatError) for w in arch]
    obs_space = _box(block.get("observation_space", {}), where)
    act_space = _box(block.get("action_space", {}), where)
    cls = getattr(sb3, algo.upper()).policy_aliases["MlpPolicy"]
    kwargs = {"net_arch": arch, "activation_fn": {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[act]}
    if algo.lower() in ("ppo", "a2c"):
        kwargs["log_std_init"] = float(block.get("log_std_init", 0.0))
    return cls(obs_space, act_space, lambda _: 0.0, **kwargs)


def load_policy_folder(folder, *, slots: int | None = None, multi_agent: bool | None = None) -> LoadedPolicy:
    """Rebuild and load a policy folder (no unpickling); checks every field (module doc)."""
    import torch

    folder = Path(folder)
    meta = _read_meta(folder)
    block = meta.get("policy")
    where = f"policy folder {folder}"
    if not isinstance(block, dict) or block.get("format") != POLICY_FORMAT:
        raise FileFormatError(
            f"{where}: config.json has no {POLICY_FORMAT!r} policy block; convert the folder with "
            "`gsom-env convert --trust-pickle` if it holds an SB3 model.zip"
        )
    policy = build_policy(block, where)
    arrays, _ = _folder_tensors(folder / "policy.safetensors", POLICY_FORMAT, "policy weights")
    bad = {k: int(np.size(v) - np.isfinite(v).sum()) for k, v in arrays.items() if not np.all(np.isfinite(v))}
    if bad:
        k = next(iter(bad))
        raise FileFormatError(
            f"{where}: policy.safetensors holds non-finite weights ({bad[k]} NaN/inf values in {k!r}"
            + (f" and {len(bad) - 1} more tensors" if len(bad) > 1 else "")
            + "): a policy that diverged; use an earlier checkpoint or train again"
        )
    try:
        policy.load_state_dict({k: torch.as_tensor(v) for k, v in arrays.items()})
    except (RuntimeError, TypeError, ValueError) as err:
        raise FileFormatError(
            f"{where}: weights do not match the architecture in config.json ({str(err).splitlines()[0]})"
        ) from None
    policy.set_training_mode(False)
    norm = None
    dim = int(policy.observation_space.shape[0])
    npath = folder / "normalization.json"
    if block.get("normalization"):
        if not npath.exists():
            raise FileFormatError(
                f"{where} was trained with observation normalisation but normalization.json is "
                "missing: evaluating without it would feed the network other inputs than it learned "
                "on; restore the file"
            )
        try:
            nd = json.loads(npath.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise FileFormatError(f"{npath} is not valid JSON ({err})") from None
        norm = Normalization.from_dict(nd if isinstance(nd, dict) else {}, str(npath), dim)
    ma = bool(meta.get("train_config", {}).get("multi_agent")) if multi_agent is None else multi_agent
    per_slot = int(slots) if ma and slots else 0
    return LoadedPolicy(policy, norm, per_slot, meta, folder)


# ------------------------------------------------------------------------------ optimizer state
def save_optimizer(path, optimizer, extra: dict) -> Path:
    """An optimizer's state (tensors + JSON param groups) in safetensors, with ``extra`` metadata."""
    sd = optimizer.state_dict()
    tensors, scalars = {}, {}
    for pid, st in sd["state"].items():
        for k, v in st.items():
            if hasattr(v, "detach"):
                tensors[f"state.{pid}.{k}"] = v
            else:
                scalars[f"{pid}.{k}"] = v
    meta = {"format": "gsom_env.optimizer/1", "param_groups": sd["param_groups"], "scalars": scalars, **extra}
    return save_tensors(path, tensors, json.loads(json.dumps(meta, default=float)))


def load_optimizer(path, optimizer) -> dict:
    """Load :func:`save_optimizer` output into ``optimizer``; returns the extra metadata."""
    import torch

    arrays, meta = _folder_tensors(Path(path), "gsom_env.optimizer/1", "optimizer state")
    bad = [k for k, v in arrays.items() if not np.all(np.isfinite(v))]
    if bad:
        raise FileFormatError(
            f"optimizer state {path} holds non-finite values (in {bad[0]!r}"
            + (f" and {len(bad) - 1} more tensors" if len(bad) > 1 else "")
            + "): resume from an earlier checkpoint"
        )
    state: dict = {}
    for k, v in arrays.items():
        _, pid, name = k.split(".", 2)
        state.setdefault(int(pid), {})[name] = torch.as_tensor(v)
    for k, v in meta.get("scalars", {}).items():
        pid, name = k.split(".", 1)
        state.setdefault(int(pid), {})[name] = v
    try:
        optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
    except (KeyError, ValueError, RuntimeError) as err:
        raise FileFormatError(f"optimizer state {path} does not match the model ({err})") from None
    return meta


# ------------------------------------------------------------------------------------ conversion
def load_sb3_pickled(zip_path: Path, algo: str, *, trust_pickle: bool):
    """(SB3 model, Normalization or None) from an SB3 ``model.zip`` and the ``vecnormalize.pkl``
    beside it: both are pickles, so this refuses unless the user opted in (``trust_pickle``), and
    says what it loads. The one place a policy is unpickled (``--policy`` and ``convert``)."""
    import pickle

    import stable_baselines3 as sb3

    if not zip_path.exists():
        raise FileNotFoundError(f"no SB3 model at {zip_path}")
    if not trust_pickle:
        raise UnsafeFileError(
            f"{zip_path} is an SB3 model.zip: its entries are pickled and loading it would run any "
            "code they carry; pass --trust-pickle (trust_pickle=True) only if you trust its source, "
            "or convert it once with `gsom-env convert --trust-pickle`"
        )
    warn_pickle(zip_path, "SB3 model")
    model = getattr(sb3, algo.upper()).load(zip_path, device="cpu")
    norm = None
    vn = zip_path.parent / "vecnormalize.pkl"
    if vn.exists():
        if file_kind(vn) not in PICKLE_KINDS:
            raise FileFormatError(f"{vn} is not a pickle")
        warn_pickle(vn, "VecNormalize statistics")
        with open(vn, "rb") as fh:
            norm = Normalization.from_vecnormalize(pickle.load(fh))  # noqa: S301 - the user opted in
    return model, norm


def convert_sb3_folder(src, out=None, *, trust_pickle: bool = False) -> Path:
    """Rewrite an SB3 ``model.zip`` (+ ``vecnormalize.pkl``, + ``config.json``) as a policy folder."""
    src = Path(src)
    folder = src if src.is_dir() else src.parent
    zip_path = src / "model.zip" if src.is_dir() else src
    out = Path(out) if out is not None else folder
    meta = json.loads((folder / "config.json").read_text()) if (folder / "config.json").exists() else {}
    algo = str(meta.get("algo", "ppo")).lower()
    model, norm = load_sb3_pickled(zip_path, algo, trust_pickle=trust_pickle)
    tc = meta.get("train_config", {})
    net_arch = tc.get("net_arch") or model.policy_kwargs.get("net_arch") or [64, 64]
    act = model.policy_kwargs.get("activation_fn")
    activation = "relu" if act is not None and getattr(act, "__name__", "") == "ReLU" else "tanh"
    return save_policy_folder(
        out,
        model,
        norm,
        meta,
        algo=algo,
        net_arch=net_arch,
        activation=activation,
        log_std_init=tc.get("log_std_init", model.policy_kwargs.get("log_std_init", 0.0)),
    )
