"""Classic AV controllers as policies on the ring env's observation (single or batched).

Every controller reads the ``local`` part of each AV slot of the observation (v / v_s,
(v_leader - v) / v_s, gap / L_max; see ``gsom_env.envs.observe``), turns it back into SI units
with the env config (v_s = ``EnvConfig.speed_scale``), computes an acceleration and returns the
env action in [-1, 1] (a / max_accel_mps2 for a > 0, a / max_decel_mps2 for a < 0). They work
on one observation (obs_dim,) or a batch (E, obs_dim), for every AV slot; stateful ones (PI) keep
per-env state and must be ``reset(mask)`` when episodes restart (the evaluation does this).

Velocity commands are tracked as in Flow's implementations: a = (v_cmd - v) / dt, then bounded
by the action range. The env's own failsafe (``gsom_env.micro.safety``, on by default) caps
whatever a controller asks for; a controller may add the same law itself (``failsafe=True``,
default), as the controllers were published on simulators with such a layer (SUMO's safe speed).

- ``followerstopper`` (Stern et al. 2018, Sec. 4.1): with dv = v_lead - v, dv- = min(dv, 0),
  dx_k = dx0_k + dv-^2 / (2 d_k), dx0 = (4.5, 5.25, 6.0) m, d = (1.5, 1.0, 0.5) m/s^2, and
  v~ = min(max(v_lead, 0), U):  v_cmd = 0 (gap <= dx1); v~ (gap - dx1) / (dx2 - dx1) (<= dx2);
  v~ + (U - v~) (gap - dx2) / (dx3 - dx2) (<= dx3); U beyond. U = 7 m/s by default (about the
  uniform-flow speed of the sugiyama22 rings, 5-11 m/s).
- ``pi_saturation`` (Stern et al. 2018, Sec. 4.2): U = mean own speed over the last 38 s;
  v_target = U + v_catch min(max((gap - g_l) / (g_u - g_l), 0), 1), g_l = 7 m, g_u = 30 m,
  v_catch = 1 m/s; alpha = min(max((gap - max(2 dv, 4)) / gamma, 0), 1), gamma = 2 m;
  beta = 1 - alpha / 2; v_cmd <- beta (alpha v_target + (1 - alpha) v_lead) + (1 - beta) v_cmd.
- ``av1``, ``av2``: the paper's OVM AV types (Appendix C) as controllers.
- ``acc``: constant-time-gap ACC, a = k_s (gap - s0 - h v) + k_v (v_lead - v) capped at the
  set speed: h = 1.5 s, s0 = 3 m, k_s = 0.2 1/s^2, k_v = 0.6 1/s, set speed v_s.

Baselines (:data:`BASELINES`), the protocol's reference points:

- ``human``: uncontrolled traffic. The AV slots are driven by exactly their own human driver
  (the model and parameters of that slot's human, the drawn driver on ``hetero``), without any
  failsafe: the evaluation runs the env with ``av_policy="human"``, so the result is the
  all-human ring's. (An observation-based OVM controller cannot be that: the failsafe and the
  observation's rounding would change it.)
- ``zero``: action 0 (zero acceleration, the ``accel`` action mode), behind the failsafe;
- ``random``: uniform actions in [-1, 1] (``accel``), seeded, behind the failsafe;
- ``failsafe_only``: constant full throttle (action +1, ``accel``): what the safety layer alone
  scores; the protocol's safety classes must rank it below every controller that keeps its own gaps.

Every controller declares its ``interface`` (the env keys of how it reads observations and how
its actions are read): the classic ones act in the ``accel`` action mode, whatever the env's
default (``speed_offset``).

Registry: :data:`CONTROLLERS` (``make_controller(name, config)``); :func:`register_controller`
adds one without editing this file (the evaluation also takes ``module:callable``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gsom_env.envs.actions import pi_command
from gsom_env.envs.config import EnvConfig, make_env_config
from gsom_env.micro.ovm import OVMParams, ovm_accel
from gsom_env.micro.safety import safe_accel
from gsom_env.micro.scenarios import VEHICLE_TYPES

__all__ = [
    "CONTROLLERS",
    "BASELINES",
    "make_controller",
    "register_controller",
    "Controller",
    "FollowerStopper",
    "PISaturation",
    "OVMController",
    "ACC",
    "ZeroPolicy",
    "RandomPolicy",
    "HumanBaseline",
    "FullThrottle",
    "controller_interface",
]


class Controller:
    """Base: decode local observations, compute accelerations, encode actions.

    ``interface``: the env interface keys the controller needs (gsom_env.envs.tasks.INTERFACE_KEYS):
    classic controllers compute accelerations, so they act in the ``accel`` action mode."""

    stateful = False
    s_min_m = 2.0
    env_overrides: dict = {}
    interface: dict = {"action_mode": "accel"}

    def __init__(self, config, *, failsafe: bool = True):
        cfg = config if isinstance(config, EnvConfig) else make_env_config(config)
        self.config = cfg
        self.cfg = cfg.as_dict()
        self.failsafe = failsafe
        self.v_max = cfg.speed_scale
        self.l_max = cfg.gap_scale
        self.dt = float(cfg.dt_s)
        self.a_up = float(cfg.max_accel_mps2)
        self.a_down = float(cfg.max_decel_mps2)
        self.b_lead = cfg.human_decel_mps2
        self.slot: int | None = None

    def bind(self, obs_dim: int, slots: int) -> None:
        if obs_dim % slots:
            raise ValueError(f"observation size {obs_dim} is not a multiple of the {slots} AV slots")
        self.slot = obs_dim // slots
        self.slots = slots

    def _decode(self, obs):
        o = np.asarray(obs, dtype=np.float64)
        single = o.ndim == 1
        o = np.atleast_2d(o)
        if self.slot is None:
            raise RuntimeError("controller not bound to an env: use make_controller(name, config, env=...)")
        o = o.reshape(o.shape[0], self.slots, self.slot)
        if self.cfg["obs"] == "macro":
            raise ValueError("classic controllers need the local observation (obs='local', 'local+macro' or 'global')")
        v = o[..., 0] * self.v_max
        v_lead = v + o[..., 1] * self.v_max
        gap = o[..., 2] * self.l_max
        present = o[..., 0:3].any(axis=-1) if o.shape[-1] else np.ones(v.shape, bool)
        return single, v, v_lead, gap, present

    def _encode(self, accel, single, present):
        a = np.clip(accel, -self.a_down, self.a_up)
        act = np.where(a > 0, a / self.a_up, a / self.a_down)
        act = np.where(present, act, 0.0).astype(np.float32)
        return act[0] if single else act

    def reset(self, mask=None) -> None:
        """Forget per-episode state of the envs in ``mask`` (all by default)."""

    def accel(self, v, v_lead, gap):
        raise NotImplementedError

    def safe_accel(self, a, v, v_lead, gap):
        """``a`` capped by the safe-velocity law (:mod:`gsom_env.micro.safety`)."""
        return safe_accel(a, gap, v, v_lead, self.a_down, self.b_lead, self.s_min_m, self.dt, self.v_max)

    def __call__(self, obs):
        single, v, v_lead, gap, present = self._decode(obs)
        a = self.accel(v, v_lead, gap)
        if self.failsafe:
            a = self.safe_accel(a, v, v_lead, gap)
        return self._encode(a, single, present)


class FollowerStopper(Controller):
    dx0 = np.array([4.5, 5.25, 6.0])
    d = np.array([1.5, 1.0, 0.5])

    def __init__(self, config, u_mps: float = 7.0):
        super().__init__(config)
        self.u = float(u_mps)

    def command(self, v, v_lead, gap):
        dv_minus = np.minimum(v_lead - v, 0.0)
        dx1, dx2, dx3 = (self.dx0[k] + dv_minus**2 / (2 * self.d[k]) for k in range(3))
        v_tilde = np.minimum(np.maximum(v_lead, 0.0), self.u)
        with np.errstate(invalid="ignore", divide="ignore"):
            r2 = v_tilde * (gap - dx1) / (dx2 - dx1)
            r3 = v_tilde + (self.u - v_tilde) * (gap - dx2) / (dx3 - dx2)
        return np.where(gap <= dx1, 0.0, np.where(gap <= dx2, r2, np.where(gap <= dx3, r3, self.u)))

    def accel(self, v, v_lead, gap):
        return (self.command(v, v_lead, gap) - v) / self.dt


class PISaturation(Controller):
    """``offset_mps`` (0 by default; a number or one value per env and slot) is added to the
    speed command before it is tracked, not to the command state: the hook of residual policies
    (:mod:`agents.residual`)."""

    stateful = True
    window_s = 38.0

    def __init__(self, config):
        super().__init__(config)
        self.w = int(round(self.window_s / self.dt))
        self.hist = None
        self.offset_mps = 0.0

    def _ensure(self, shape):
        if self.hist is None or self.hist.shape[:2] != shape:
            self.hist = np.zeros(shape + (self.w,))
            self.count = np.zeros(shape[0], dtype=np.int64)
            self.head = 0
            self.v_cmd = np.zeros(shape)
            self.fresh = np.ones(shape[0], dtype=bool)

    def reset(self, mask=None) -> None:
        if self.hist is None:
            return
        m = slice(None) if mask is None else np.asarray(mask)
        self.hist[m] = 0.0
        self.count[m] = 0
        self.fresh[m] = True

    def accel(self, v, v_lead, gap):
        self._ensure(v.shape)
        self.v_cmd[self.fresh] = v[self.fresh]
        self.fresh[:] = False
        self.hist[:, :, self.head] = v
        self.head = (self.head + 1) % self.w
        self.count = np.minimum(self.count + 1, self.w)
        u = self.hist.sum(axis=2) / self.count[:, None]
        self.v_cmd = pi_command(v, v_lead, gap, u, self.v_cmd)  # the env's own PI law (gsom_env.envs.actions)
        return (np.maximum(self.v_cmd + self.offset_mps, 0.0) - v) / self.dt


@dataclass
class _OVM:
    tau_s: float
    beta_per_s: float
    s0_m: float
    time_gap_s: float
    v_free_mps: float


class OVMController(Controller):
    """An AV driving by the OVM law (:func:`gsom_env.micro.ovm.ovm_accel`) with given parameters."""

    def __init__(self, config, params: _OVM):
        super().__init__(config)
        self.p = OVMParams.of(
            tau_s=params.tau_s,
            beta_per_s=params.beta_per_s,
            s0_m=params.s0_m,
            time_gap_s=params.time_gap_s,
            v_free_mps=params.v_free_mps,
        )

    def accel(self, v, v_lead, gap):
        return ovm_accel(gap, v, v_lead, self.p)


class ACC(Controller):
    def __init__(self, config, time_gap_s=1.5, s0_m=3.0, k_gap=0.2, k_speed=0.6):
        super().__init__(config)
        self.h, self.s0, self.ks, self.kv = time_gap_s, s0_m, k_gap, k_speed

    def accel(self, v, v_lead, gap):
        a = self.ks * (gap - self.s0 - self.h * v) + self.kv * (v_lead - v)
        return np.minimum(a, (self.v_max - v) / 1.0)


class ZeroPolicy(Controller):
    """Action 0 for every AV: zero acceleration (the ``accel`` action mode), behind the failsafe."""

    def __call__(self, obs):
        o = np.asarray(obs)
        return np.zeros(o.shape[:-1] + (self.slots,), dtype=np.float32)


class RandomPolicy(Controller):
    """Uniform actions in [-1, 1], from a seeded generator (restarted by ``reset()``)."""

    stateful = True

    def __init__(self, config, seed: int = 0):
        super().__init__(config)
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)

    def reset(self, mask=None) -> None:
        if mask is None:
            self.rng = np.random.default_rng(self.seed)

    def __call__(self, obs):
        o = np.asarray(obs)
        return self.rng.uniform(-1.0, 1.0, o.shape[:-1] + (self.slots,)).astype(np.float32)


class FullThrottle(Controller):
    """Action +1 for every AV: full throttle (``accel``: max_accel_mps2), safe only because the env's
    failsafe caps it (the ``failsafe_only`` baseline: what the safety layer alone scores)."""

    def __call__(self, obs):
        o = np.asarray(obs)
        return np.ones(o.shape[:-1] + (self.slots,), dtype=np.float32)


class HumanBaseline(ZeroPolicy):
    """Uncontrolled traffic: the evaluation runs the env with ``av_policy="human"``, so the AV
    slots drive as their own humans (the actions, zeros, are ignored)."""

    env_overrides = {"av_policy": "human"}


def _ovm_type(name):
    t = VEHICLE_TYPES[name]
    return _OVM(t.tau_s, t.beta_per_s, t.s0_m, t.time_gap_s, t.v_free_mps)


CONTROLLERS: dict[str, Callable] = {
    "human": lambda cfg: HumanBaseline(cfg),
    "zero": lambda cfg: ZeroPolicy(cfg),
    "failsafe_only": lambda cfg: FullThrottle(cfg),
    "random": lambda cfg: RandomPolicy(cfg),
    "followerstopper": lambda cfg: FollowerStopper(cfg),
    "pi_saturation": lambda cfg: PISaturation(cfg),
    "av1": lambda cfg: OVMController(cfg, _ovm_type("AV1")),
    "av2": lambda cfg: OVMController(cfg, _ovm_type("AV2")),
    "acc": lambda cfg: ACC(cfg),
}
BASELINES = ("human", "zero", "random", "failsafe_only")


def register_controller(name: str, factory: Callable) -> None:
    """Add a controller ``factory(env_config) -> policy`` under ``name`` (refuses to shadow one)."""
    if name in CONTROLLERS:
        raise ValueError(f"controller {name!r} is already registered")
    CONTROLLERS[name] = factory


def controller_interface(name: str) -> dict:
    """The interface keys a registered controller declares (its ``interface`` attribute; {} if none)."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; registered: {', '.join(CONTROLLERS)}")
    return dict(getattr(CONTROLLERS[name](make_env_config()), "interface", {}) or {})


def make_controller(name: str, config, *, env=None, slots: int | None = None, obs_dim: int | None = None):
    """A registered controller bound to an env (or to ``obs_dim`` and ``slots``)."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; registered: {', '.join(CONTROLLERS)}")
    c = CONTROLLERS[name](config)
    if env is not None:
        space = getattr(env, "single_observation_space", None) or env.observation_space
        act = getattr(env, "single_action_space", None) or env.action_space
        obs_dim, slots = space.shape[-1], act.shape[-1]
    if obs_dim is not None:
        c.bind(obs_dim, slots or 1)
    return c
