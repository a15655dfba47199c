"""Train AV policies with RLlib's PPO on the PettingZoo multi-agent ring (``gsom-env train --backend rllib``).

    gsom-env train --backend rllib --task paper600 --timesteps 200000 --seed 0 --out models/rllib_paper600 \\
        --train-config '{"policies": "per_agent", "lr": 0.0003}'

The env is :class:`gsom_env.envs.multiagent.RingMultiAgentEnv` (one ring, agents ``av_0 ..
av_{A-1}``, each observing its own slot and acting with one acceleration value), wrapped by
RLlib's ``ParallelPettingZooEnv``. ``policies``: ``shared`` (one policy ``shared`` for every
AV) or ``per_agent`` (policy ``av_i`` for agent ``av_i``). RLlib's new API stack: a
:class:`~ray.rllib.algorithms.ppo.PPOConfig` with an MLP RLModule (``hidden``, ``activation``),
``num_env_runners`` sampling workers (0: sample in the training process), seeded by ``seed``.

Outputs in ``OUT`` (written atomically, except RLlib's own checkpoint folder):

- ``policy_<id>/rllib_policy.safetensors``: each policy's actor network (its linear layers and
  activations, read from the RLModule) in the safe format (safetensors; no pickle), loaded by
  :class:`RLlibPolicy`, which acts like the RLModule's deterministic action (the mean of its
  Gaussian, clipped to [-1, 1]) on one observation or a batch of ring observations;
- ``rllib_checkpoint/``: RLlib's checkpoint (``Algorithm.save_to_path``). It contains pickles:
  ``--resume --trust-pickle`` restores from it (your own run), nothing else loads it;
- ``config.json`` (task, env config, these settings, versions, command), ``progress.csv``
  (iteration, env steps, episode return, seconds) and ``train_summary.json`` (timesteps,
  seconds, iterations, final return and an evaluation of the exported policy on the protocol's
  development seeds through :func:`agents.evaluate.run_episodes`).
"""

from __future__ import annotations

import json
import shlex
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from gsom_env.errors import GsomError

__all__ = [
    "RLlibConfig",
    "train_rllib",
    "build_ppo_config",
    "export_policy",
    "RLlibPolicy",
    "POLICY_FORMAT",
    "ENV_NAME",
]

POLICY_FORMAT = "gsom_env.rllib_policy/1"
ENV_NAME = "gsom_ring_multiagent"
_ACTIVATIONS = {"Tanh": "tanh", "ReLU": "relu", "SiLU": "silu", "ELU": "elu"}
# one step of an exported actor network: ("linear", W, b) or (activation name,)
_Op = tuple[str, np.ndarray, np.ndarray] | tuple[str]


def _h(text):
    return {"help": text}


@dataclass
class RLlibConfig:
    """RLlib PPO settings (``--train-config`` JSON keys with ``--backend rllib``)."""

    task: str = field(default="paper600", metadata=_h("task preset (a fixed AV count: num_avs)"))
    timesteps: int = field(default=200_000, metadata=_h("total environment steps"))
    seed: int = field(default=0, metadata=_h("RLlib seed (network, sampling, env resets)"))
    policies: str = field(default="shared", metadata=_h("'shared' (one policy for every AV) or 'per_agent'"))
    lr: float = field(default=3e-4, metadata=_h("Adam learning rate"))
    gamma: float = field(default=0.99, metadata=_h("discount factor"))
    lambda_: float = field(default=0.95, metadata=_h("GAE lambda"))
    train_batch_size: int = field(default=4000, metadata=_h("env steps per training iteration"))
    minibatch_size: int = field(default=256, metadata=_h("SGD minibatch size"))
    num_epochs: int = field(default=10, metadata=_h("SGD epochs per iteration"))
    clip_param: float = field(default=0.2, metadata=_h("PPO clip parameter"))
    entropy_coeff: float = field(default=0.0, metadata=_h("entropy bonus"))
    hidden: tuple = field(default=(64, 64), metadata=_h("hidden layer widths of the policy and value nets"))
    activation: str = field(default="tanh", metadata=_h("hidden activation: tanh or relu"))
    num_env_runners: int = field(default=0, metadata=_h("Ray sampling workers (0: sample in this process)"))
    eval_episodes: int = field(default=3, metadata=_h("development-seed episodes evaluating the exported policy"))
    env_config: dict = field(default_factory=dict, metadata=_h("env config overrides"))

    def __post_init__(self):
        from gsom_env.envs.config import TASKS
        from gsom_env.validate import integer, number

        if self.task not in TASKS:
            raise GsomError(f"unknown task {self.task!r}; valid tasks: {', '.join(TASKS)}")
        if self.policies not in ("shared", "per_agent"):
            raise GsomError(f"policies must be 'shared' or 'per_agent', got {self.policies!r}")
        if self.activation not in ("tanh", "relu"):
            raise GsomError(f"activation must be 'tanh' or 'relu', got {self.activation!r}")
        for k, lo in (
            ("timesteps", 1),
            ("train_batch_size", 2),
            ("minibatch_size", 1),
            ("num_epochs", 1),
            ("num_env_runners", 0),
            ("eval_episodes", 0),
        ):
            setattr(self, k, integer(getattr(self, k), k, lo=lo))
        self.seed = integer(self.seed, "seed", lo=0)
        for k, lo, hi in (
            ("lr", 0.0, 1.0),
            ("gamma", 0.0, 1.0),
            ("lambda_", 0.0, 1.0),
            ("clip_param", 0.0, 10.0),
            ("entropy_coeff", 0.0, 10.0),
        ):
            setattr(self, k, number(getattr(self, k), k, lo=lo, hi=hi, lo_open=k == "lr"))
        self.hidden = tuple(integer(w, "hidden width", lo=1, hi=4096) for w in self.hidden)
        if not isinstance(self.env_config, dict):
            raise GsomError("env_config must be a dict of env config keys")
        if self.minibatch_size > self.train_batch_size:
            raise GsomError(
                f"minibatch_size {self.minibatch_size} is larger than train_batch_size {self.train_batch_size}"
            )


def _env_creator(cfg: dict):
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    from gsom_env.envs.multiagent import RingMultiAgentEnv

    cfg = dict(cfg)
    task = cfg.pop("task", None)
    return ParallelPettingZooEnv(RingMultiAgentEnv(config=cfg, task=task))


def register() -> None:
    """Register the multi-agent ring with Ray Tune under :data:`ENV_NAME` (env_config: config keys + ``task``)."""
    from ray.tune.registry import register_env

    register_env(ENV_NAME, _env_creator)


def env_agents(cfg: RLlibConfig) -> list[str]:
    """The agent ids of the env (a clear error when the config has no fixed AV count)."""
    from gsom_env.envs.multiagent import RingMultiAgentEnv

    return list(RingMultiAgentEnv(config=cfg.env_config, task=cfg.task).possible_agents)


def _map_shared(agent_id, *args, **kwargs):
    return "shared"


def _map_own(agent_id, *args, **kwargs):
    return agent_id


def build_ppo_config(cfg: RLlibConfig):
    """The :class:`PPOConfig` of these settings (env registered, policies and mapping set)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    register()
    agents = env_agents(cfg)
    policies = {"shared"} if cfg.policies == "shared" else set(agents)
    mapping = _map_shared if cfg.policies == "shared" else _map_own
    return (
        PPOConfig()
        .environment(ENV_NAME, env_config={**cfg.env_config, "task": cfg.task})
        .multi_agent(policies=policies, policy_mapping_fn=mapping)
        .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=list(cfg.hidden), fcnet_activation=cfg.activation))
        .env_runners(num_env_runners=cfg.num_env_runners)
        .training(
            lr=cfg.lr,
            gamma=cfg.gamma,
            lambda_=cfg.lambda_,
            train_batch_size_per_learner=cfg.train_batch_size,
            minibatch_size=cfg.minibatch_size,
            num_epochs=cfg.num_epochs,
            clip_param=cfg.clip_param,
            entropy_coeff=cfg.entropy_coeff,
        )
        .debugging(seed=cfg.seed)
    )


# ------------------------------------------------------------------------------ safe export
def actor_layers(module) -> list:
    """The RLModule's actor path as ops: ("linear", W, b) or (activation name,), in order."""
    import torch

    encoder = None
    for path in (("encoder", "actor_encoder"), ("encoder", "encoder")):  # full module / inference-only module
        obj = module
        for p in path:
            obj = getattr(obj, p, None)
        if obj is not None:
            encoder = obj
            break
    if encoder is None or getattr(module, "pi", None) is None:
        raise GsomError(f"cannot read the actor network of {type(module).__name__}: not RLlib's default MLP module")
    seqs = [encoder.net.mlp, module.pi.net.mlp]
    ops: list[_Op] = []
    for seq in seqs:
        for layer in seq:
            if isinstance(layer, torch.nn.Linear):
                ops.append(
                    (
                        "linear",
                        layer.weight.detach().cpu().numpy().astype(np.float32),
                        layer.bias.detach().cpu().numpy().astype(np.float32),
                    )
                )
            elif type(layer).__name__ in _ACTIVATIONS:
                ops.append((_ACTIVATIONS[type(layer).__name__],))
            else:
                raise GsomError(f"unsupported layer {type(layer).__name__} in the RLlib policy network")
    return ops


def export_policy(module, folder, *, policy_id: str, agents: list[str], obs_dim: int, meta: dict) -> Path:
    """Write the actor of ``module`` to ``folder/rllib_policy.safetensors`` (:data:`POLICY_FORMAT`)."""
    from gsom_env.artifacts import save_tensors

    ops = actor_layers(module)
    tensors, spec = {}, []
    for i, op in enumerate(ops):
        if op[0] == "linear":
            tensors[f"layer{i}.weight"], tensors[f"layer{i}.bias"] = op[1], op[2]
            spec.append({"op": "linear", "index": i})
        else:
            spec.append({"op": op[0]})
    out_dim = int(ops[-1][1].shape[0]) if ops[-1][0] == "linear" else 0
    if out_dim != 2:
        raise GsomError(f"the RLlib policy outputs {out_dim} values; expected a Gaussian over one action (2)")
    path = Path(folder) / "rllib_policy.safetensors"
    save_tensors(
        path,
        tensors,
        {
            "format": POLICY_FORMAT,
            "policy_id": policy_id,
            "agents": agents,
            "ops": spec,
            "obs_dim": int(obs_dim),
            "action": "mean of the Gaussian, clipped to [-1, 1]",
            **meta,
        },
    )
    return path


class RLlibPolicy:
    """Exported RLlib policies as one batched policy over ring observations.

    ``RLlibPolicy.load(out)`` reads every ``policy_*`` folder of a training output. Called with
    ring observations (E, slots x slot_dim) (or one (slots x slot_dim,)), it returns the actions
    (E, slots): slot i is driven by the policy of agent ``av_i`` (``shared`` for all, or its own).
    ``act(agent, obs)`` is one agent's action for its slot observation (slot_dim,)."""

    stateful = False
    env_overrides: dict = {}

    def __init__(self, nets: dict, mapping: dict, slot_dim: int):
        self.nets, self.mapping, self.slot_dim = nets, mapping, int(slot_dim)
        self.agents = sorted(mapping, key=lambda a: int(a.split("_")[-1]))

    @classmethod
    def load(cls, out_dir) -> RLlibPolicy:
        from gsom_env.artifacts import load_tensors

        out = Path(out_dir)
        files = sorted(out.glob("policy_*/rllib_policy.safetensors"))
        if not files:
            raise GsomError(
                f"{out} holds no exported RLlib policy (policy_*/rllib_policy.safetensors); train with "
                "`gsom-env train --backend rllib`"
            )
        nets, mapping, dims = {}, {}, set()
        for f in files:
            arrays, meta = load_tensors(f, formats=(POLICY_FORMAT,), what="RLlib policy")
            ops: list[_Op] = []
            for op in meta["ops"]:
                if op["op"] == "linear":
                    i = op["index"]
                    ops.append(("linear", arrays[f"layer{i}.weight"], arrays[f"layer{i}.bias"]))
                else:
                    ops.append((op["op"],))
            nets[meta["policy_id"]] = ops
            dims.add(int(meta["obs_dim"]))
            for a in meta["agents"]:
                mapping[a] = meta["policy_id"]
        if len(dims) != 1:
            raise GsomError(f"{out}: the exported policies disagree on the observation size ({sorted(dims)})")
        return cls(nets, mapping, dims.pop())

    @staticmethod
    def _forward(ops, x: np.ndarray) -> np.ndarray:
        h = x.astype(np.float32)
        for op in ops:
            if op[0] == "linear":
                h = h @ op[1].T + op[2]
            elif op[0] == "tanh":
                h = np.tanh(h)
            elif op[0] == "relu":
                h = np.maximum(h, 0)
            elif op[0] == "silu":
                h = h / (1 + np.exp(-h))
            else:  # elu
                h = np.where(h > 0, h, np.expm1(np.minimum(h, 0)))
        return h

    def act(self, agent: str, obs) -> np.ndarray:
        out = self._forward(self.nets[self.mapping[agent]], np.asarray(obs, np.float32)[None, :])
        return np.clip(out[0, :1], -1.0, 1.0)

    def reset(self, mask=None) -> None:
        """No state."""

    def __call__(self, obs) -> np.ndarray:
        o = np.asarray(obs, dtype=np.float32)
        single = o.ndim == 1
        o = np.atleast_2d(o)
        slots = o.shape[1] // self.slot_dim
        if slots * self.slot_dim != o.shape[1] or slots != len(self.agents):
            raise GsomError(f"observations of width {o.shape[1]} are not {len(self.agents)} slots of {self.slot_dim}")
        o = o.reshape(o.shape[0], slots, self.slot_dim)
        act = np.zeros((o.shape[0], slots), dtype=np.float32)
        for i, a in enumerate(self.agents):
            act[:, i] = np.clip(self._forward(self.nets[self.mapping[a]], o[:, i])[:, 0], -1.0, 1.0)
        return act[0] if single else act


# ---------------------------------------------------------------------------------- training
def _versions() -> dict:
    import gymnasium
    import ray
    import torch

    return {
        "python": sys.version.split()[0],
        "ray": ray.__version__,
        "gymnasium": gymnasium.__version__,
        "torch": torch.__version__,
        "numpy": np.__version__,
    }


def _evaluate(cfg: RLlibConfig, policy: RLlibPolicy) -> dict:
    """The exported policy on the first development seeds at the task's in-range lengths (failsafe on)."""
    from .evaluate import run_episodes
    from .protocol import DEV_SEEDS, FORCED_CONFIG, LENGTHS, aggregate

    if cfg.eval_episodes == 0:
        return {}
    jobs = [("in_range", float(L), s) for L in LENGTHS[cfg.task]["in_range"] for s in DEV_SEEDS[: cfg.eval_episodes]]
    eps = run_episodes(cfg.task, "rllib", jobs, {**cfg.env_config, **FORCED_CONFIG}, policy_obj=policy)
    agg = aggregate(eps)
    return {
        "seeds": list(DEV_SEEDS[: cfg.eval_episodes]),
        "episodes": len(eps),
        **{k: agg[k] for k in ("score", "mean_speed_mps", "speed_std_mps", "collision")},
    }


def train_rllib(
    cfg: RLlibConfig,
    out_dir,
    *,
    resume: bool = False,
    progress: bool = True,
    command: str | None = None,
    num_cpus: int | None = None,
) -> dict:
    """Train (or resume) to ``cfg.timesteps`` env steps; export, evaluate, return the summary."""
    from tqdm.auto import tqdm

    from gsom_env.envs.multiagent import RingMultiAgentEnv
    from gsom_env.fileio import write_json_atomic, write_text_atomic

    from .ray_backend import ray_session

    out = Path(out_dir)
    ckpt = out / "rllib_checkpoint"
    if resume and not (ckpt / "rllib_checkpoint.json").exists():
        raise GsomError(f"--resume: {ckpt} holds no RLlib checkpoint; train without --resume first")
    if not resume and (out / "train_summary.json").exists():
        raise GsomError(f"{out} already holds a trained run; use --resume to continue it or another --out")
    env = RingMultiAgentEnv(config=cfg.env_config, task=cfg.task)  # a clear error before Ray starts
    agents, obs_dim = list(env.possible_agents), int(env.observation_space(env.possible_agents[0]).shape[0])
    out.mkdir(parents=True, exist_ok=True)
    meta = {
        "backend": "rllib",
        "algo": "ppo",
        "task": cfg.task,
        "train_config": asdict(cfg),
        "env_config": env.config,
        "agents": agents,
        "versions": _versions(),
        "command": command or " ".join(shlex.quote(a) for a in sys.argv),
    }
    write_json_atomic(out / "config.json", json.loads(json.dumps(meta, default=str)))
    t0 = time.perf_counter()
    rows = []
    with ray_session(None, num_cpus):
        algo = build_ppo_config(cfg).build_algo()
        try:
            if resume:
                algo.restore_from_path(str(ckpt.resolve()))
            steps = 0
            bar = tqdm(total=cfg.timesteps, desc=f"rllib ppo {cfg.task}", unit="step", disable=not progress)
            while True:
                res = algo.train()
                new = int(res.get("num_env_steps_sampled_lifetime", 0))
                bar.update(max(new - steps, 0))
                steps = new
                ret = res.get("env_runners", {}).get("episode_return_mean")
                rows.append(
                    (
                        int(res["training_iteration"]),
                        steps,
                        None if ret is None else float(ret),
                        round(time.perf_counter() - t0, 2),
                    )
                )
                if steps >= cfg.timesteps:
                    break
            bar.close()
            algo.save_to_path(str(ckpt.resolve()))
            pids = sorted({"shared"} if cfg.policies == "shared" else set(agents))
            for pid in pids:
                owned = agents if pid == "shared" else [pid]
                export_policy(
                    algo.get_module(pid),
                    out / f"policy_{pid}",
                    policy_id=pid,
                    agents=owned,
                    obs_dim=obs_dim,
                    meta={"task": cfg.task, "policies": cfg.policies},
                )
        finally:
            algo.stop()
    seconds = time.perf_counter() - t0
    write_text_atomic(
        out / "progress.csv",
        "iteration,env_steps,episode_return_mean,seconds\n"
        + "".join(f"{i},{s},{'' if r is None else repr(r)},{t}\n" for i, s, r, t in rows),
    )
    policy = RLlibPolicy.load(out)
    summary = {
        "backend": "rllib",
        "task": cfg.task,
        "policies": cfg.policies,
        "agents": agents,
        "timesteps": rows[-1][1],
        "iterations": rows[-1][0],
        "seconds": round(seconds, 2),
        "episode_return_mean": rows[-1][2],
        "policy_folders": sorted(p.parent.name for p in out.glob("policy_*/rllib_policy.safetensors")),
        "eval_dev_seeds": _evaluate(cfg, policy),
    }
    write_json_atomic(out / "train_summary.json", summary)
    return summary


# `gsom-env train` flags of the SB3 settings (TrainConfig) that mean the same with RLlib's PPO
SB3_FLAGS = {
    "learning_rate": "lr",
    "gamma": "gamma",
    "gae_lambda": "lambda_",
    "n_epochs": "num_epochs",
    "batch_size": "minibatch_size",
    "ent_coef": "entropy_coeff",
    "clip_range": "clip_param",
    "net_arch": "hidden",
}


def train_from_cli(a) -> dict:
    """``gsom-env train --backend rllib``: --task, --timesteps, --seed, --config, --resume, the SB3 flags of
    :data:`SB3_FLAGS` (e.g. ``--gamma``), and ``--train-config`` with :class:`RLlibConfig` keys."""
    from gsom_env.cli._common import coerce_fields

    if a.algo != "ppo":
        raise GsomError(f"--backend rllib trains PPO; --algo {a.algo} is for --backend sb3")
    own = ("task", "timesteps", "seed", "env_config")
    clash = sorted(set(a.train_config) & set(own))
    if clash:
        raise GsomError(f"--train-config keys {clash} have their own flags (--{clash[0].replace('_', '-')})")
    known = {f for f in RLlibConfig.__dataclass_fields__}
    unknown = sorted(set(a.train_config) - known)
    if unknown:
        raise GsomError(
            f"unknown --train-config key(s) {unknown} for --backend rllib; valid: {', '.join(sorted(known - set(own)))}"
        )
    values = dict(a.train_config)
    try:  # the SB3 TrainConfig flags that have an RLlib counterpart; any other one is refused, not ignored
        from dataclasses import fields

        from .train import TrainConfig

        sb3_fields = [
            f.name
            for f in fields(TrainConfig)
            if f.name not in ("task", "algo", "timesteps", "seed", "num_envs", "multi_agent", "env_config")
        ]
    except ImportError:  # pragma: no cover - agents.train always ships with agents
        sb3_fields = []
    for name in sb3_fields:
        v = getattr(a, name, None)
        if v is None:
            continue
        if name not in SB3_FLAGS:
            raise GsomError(
                f"--{name.replace('_', '-')} is a Stable-Baselines3 setting; with --backend rllib give "
                f"RLlib's settings in --train-config (keys: {', '.join(sorted(known - set(own)))})"
            )
        values[SB3_FLAGS[name]] = list(v) if isinstance(v, (list, tuple)) else v
    values = coerce_fields(RLlibConfig, values, "--train-config")
    cfg = RLlibConfig(task=a.task, timesteps=a.timesteps, seed=a.seed, env_config=a.config, **values)
    if a.resume and not getattr(a, "trust_pickle", False):
        raise GsomError(
            f"--resume with --backend rllib restores RLlib's checkpoint in {a.out}/rllib_checkpoint, which holds "
            "pickles (loading one runs code): add --trust-pickle if that folder is your own run's output"
        )
    if a.resume:
        print(f"--trust-pickle: restoring RLlib's pickled checkpoint {a.out}/rllib_checkpoint", file=sys.stderr)
    return train_rllib(cfg, a.out, resume=a.resume, progress=not a.no_progress)
