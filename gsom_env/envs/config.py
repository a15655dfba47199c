"""Configuration of ``gsom_env/RingMixed-v0``: one typed, frozen :class:`EnvConfig` behind the dict API.

A config is a plain dict merged over :func:`default_config` (highway-env style), then over the
task preset when ``task=`` is given (the user's keys win over the preset's). :func:`make_config`
returns the merged dict; :class:`EnvConfig` is the same values as a frozen dataclass whose
derived quantities (cell counts, step counts, scales) are properties, never second defaults.
Unknown keys are rejected with the list of valid ones; every number is checked finite and in
its range (numpy scalars are accepted), and impossible configs (more vehicle length than ring,
a ring too short for its drivers to move, cells that do not align with the time step) are
refused with an error that names the key and the fix.

Task presets (:data:`TASKS`):

- ``sugiyama22``: 22 vehicles, 1 AV, ring length drawn per episode from [220, 270] m (the
  Flow ring task), dt 0.1 s, 75 s warm-up (AV drives as a human), 3000 control steps. Human
  OVM: tau 1.0 s, beta 1.2 1/s, s0 3 m, T 0.4 s, V_f 15 m/s, l 5 m. At the uniform gaps of these
  rings (5.0-7.3 m, equilibrium speed 5-11 m/s) V_opt' = 1/T = 2.5 1/s > 1/(2 tau) + beta =
  1.7 1/s: string-unstable (margin 0.8 1/s), so uncontrolled traffic develops stop-and-go
  waves. The strong relative-speed gain keeps these drivers from colliding when they brake
  into a stopped queue. It is also the default config.
- ``paper600``: the Appendix C ring: 600 m, paper HV parameters (tau 1.7, beta 0.9, s0 15,
  T 0.5, V_f 40), N = 24 (unstable range 16-29), 2 AVs by default (``num_avs`` configurable).
- ``hetero``: 30 vehicles on [400, 480] m, every HV with its own OVM parameters drawn each
  episode from :class:`gsom_env.micro.population.DriverDistribution` (or resampled from a
  calibrated ``drivers_csv``) with per-driver acceleration noise; AV share drawn per episode
  from [5 %, 50 %] (``av_share``).

Speeds are scaled by :attr:`EnvConfig.speed_scale`: ``max_speed_mps`` if given, else the
largest free-flow speed of the task's drivers (15, 40 and 25 m/s on the three tasks), which is
also the AV speed cap of the failsafe, so the observation never saturates.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass, field
from numbers import Integral, Real

from ..errors import GsomError
from ..micro.laws import LAWS
from ..validate import integer, number
from .reward import REWARD_TERMS, TERM_DOCS

__all__ = [
    "default_config",
    "TASKS",
    "make_config",
    "make_env_config",
    "ConfigError",
    "REWARD_TERMS",
    "EnvConfig",
    "HUMAN_KEYS",
    "RewardWeights",
    "human_keys",
]

HUMAN_KEYS = LAWS["ovm"].fields  # the OVM humans' keys (config["human"] holds the fields of car_following's law)


def human_keys(law: str) -> tuple[str, ...]:
    """The keys of ``config["human"]`` for the car-following law ``law`` (its parameter fields)."""
    return LAWS[law].fields


@dataclass(frozen=True)
class RewardWeights:
    """The weight of every reward term (gsom_env.envs.reward): one field per term, in kernel order."""

    speed: float = field(default=1.0, metadata={"help": TERM_DOCS["speed"]})
    wave: float = field(default=0.5, metadata={"help": TERM_DOCS["wave"]})
    heterogeneity: float = field(default=0.0, metadata={"help": TERM_DOCS["heterogeneity"]})
    accel: float = field(default=0.05, metadata={"help": TERM_DOCS["accel"]})
    collision: float = field(default=10.0, metadata={"help": TERM_DOCS["collision"]})
    uniformity: float = field(default=0.0, metadata={"help": TERM_DOCS["uniformity"]})
    failsafe: float = field(default=0.0, metadata={"help": TERM_DOCS["failsafe"]})
    recon: float = field(default=0.0, metadata={"help": TERM_DOCS["recon"]})
    fd_spread: float = field(default=0.0, metadata={"help": TERM_DOCS["fd_spread"]})
    speed_std: float = field(default=0.0, metadata={"help": TERM_DOCS["speed_std"]})
    action: float = field(default=0.0, metadata={"help": TERM_DOCS["action"]})
    time_gap: float = field(default=0.0, metadata={"help": TERM_DOCS["time_gap"]})

    def as_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)}


class ConfigError(GsomError):
    """An invalid env config; the message names the key and the fix."""


def _h(text: str, **kw) -> dict:
    return {"help": text, **kw}


@dataclass(frozen=True)
class EnvConfig:
    """Every env setting, with its unit and meaning (``field.metadata["help"]``); see module doc."""

    # ring and vehicles
    ring_length_m: float | tuple[float, float] = field(
        default=(220.0, 270.0), metadata=_h("ring length (m): a number, or [low, high] drawn uniformly per episode")
    )
    max_ring_length_m: float | None = field(
        default=None, metadata=_h("longest ring a reset may ask for (sizes the cell arrays; default the high end)")
    )
    gap_scale_m: float | None = field(
        default=None,
        metadata=_h("gap normalisation of the local observation (m; default the high end of ring_length_m)"),
    )
    num_vehicles: int = field(default=22, metadata=_h("vehicles on the ring"))
    num_avs: int | None = field(default=1, metadata=_h("AVs (evenly spaced); None when av_share varies it"))
    av_share: tuple[float, float] | None = field(
        default=None, metadata=_h("[low, high]: draw the AV count per episode as a share of num_vehicles")
    )
    av_policy: str = field(
        default="external",
        metadata=_h(
            "'external': the actions drive the AVs; 'human': the AV slots drive as their own human driver",
            choices=("external", "human"),
        ),
    )
    vehicle_length_m: float = field(default=5.0, metadata=_h("vehicle length (m)"))
    # human drivers
    car_following: str = field(
        default="ovm",
        metadata=_h("the humans' car-following law (gsom_env.micro.laws)", choices=tuple(LAWS)),
    )
    human: dict[str, float] = field(
        default_factory=lambda: {"tau_s": 1.0, "beta_per_s": 1.2, "s0_m": 3.0, "time_gap_s": 0.4, "v_free_mps": 15.0},
        metadata=_h("parameters of every human: the fields of car_following's law (OVM: DESIGN 2.1)"),
    )
    human_distribution: str | dict[str, tuple[float, float]] | None = field(
        default=None, metadata=_h("'default' or a dict of DriverDistribution ranges: per-driver draws (OVM)")
    )
    drivers_csv: str | None = field(
        default=None,
        metadata=_h("calibrated drivers (gsom-env attributes) to resample the humans from (its HV rows if it has any)"),
    )
    av_drivers_csv: str | None = field(
        default=None,
        metadata=_h(
            "calibrated drivers to resample the AV slots' own OVM parameters from (used while they drive as themselves: "
            "the warm-up and av_policy='human'), e.g. ACC-on followers"
        ),
    )
    human_accel_noise_mps2: float = field(
        default=0.0, metadata=_h("std of additive acceleration noise of every human (m/s^2)")
    )
    human_failsafe_min_gap_m: float | None = field(
        default=1.0,
        metadata=_h(
            "humans' emergency brake: the OVM acceleration capped by the safe-velocity law "
            "keeping this gap (m) behind the leader's stopping point; None: pure OVM, which can "
            "run into a stopped vehicle"
        ),
    )
    human_omega_L: float = field(
        default=1.0, metadata=_h("jerk attribute omega^L assumed for humans in the oracle cell omega")
    )
    accel_bounds_mps2: tuple[float, float] = field(
        default=(-9.0, 4.0),
        metadata=_h("[min, max] acceleration of every vehicle (m/s^2); -min is the humans' braking"),
    )
    initial_perturbation_m: float = field(
        default=1.0,
        metadata=_h(
            "std of random offsets of the initial uniform spacing (m; clipped to a quarter of the smallest gap)"
        ),
    )
    # time
    dt_s: float = field(default=0.1, metadata=_h("time step (s)"))
    warmup_s: float = field(default=75.0, metadata=_h("warm-up before control (s), AVs driving as humans"))
    control_steps: int = field(default=3000, metadata=_h("steps (of dt_s) per episode after the warm-up"))
    action_repeat: int = field(
        default=1,
        metadata=_h("steps each action holds (its reward is their sum): 10 at dt 0.1 s is one decision per second"),
    )
    # AV action
    action_mode: str = field(
        default="speed_offset",
        metadata=_h(
            "'accel': action -> acceleration; 'speed': target speed "
            "(a + 1) / 2 x speed_scale; 'speed_offset': own mean speed "
            "+ a x speed_offset_mps; 'pi_residual': PI with saturation's "
            "speed command (computed every step) + a x speed_offset_mps",
            choices=("accel", "speed", "speed_offset", "pi_residual"),
        ),
    )
    speed_tracking_s: float = field(default=1.0, metadata=_h("time constant of speed tracking (s)"))
    speed_offset_mps: float = field(default=3.0, metadata=_h("speed_offset range (m/s)"))
    max_accel_mps2: float = field(default=3.0, metadata=_h("AV acceleration at action +1 (m/s^2)"))
    max_decel_mps2: float = field(default=9.0, metadata=_h("AV deceleration at action -1 (m/s^2)"))
    nan_action: str = field(
        default="raise",
        metadata=_h("non-finite actions: 'raise', or 'zero' (replaced and counted)", choices=("raise", "zero")),
    )
    av_failsafe: str | None = field(
        default="safe_velocity",
        metadata=_h("'safe_velocity' (gsom_env.micro.safety) or None", choices=(None, "safe_velocity")),
    )
    failsafe_min_gap_m: float = field(
        default=2.0, metadata=_h("gap the failsafe keeps behind the leader's stopping point (m)")
    )
    # observation
    obs: str = field(
        default="local+macro", metadata=_h("observation", choices=("local", "macro", "local+macro", "global"))
    )
    macro_cells: int = field(default=3, metadata=_h("K cells downstream and K upstream of each AV"))
    obs_mean_speed_s: float = field(
        default=38.0,
        metadata=_h(
            "> 0: one more value per AV, its own mean speed over "
            "the last obs_mean_speed_s (s; over the speeds seen so "
            "far until the window is full, as PI with saturation)"
        ),
    )
    max_speed_mps: float | None = field(
        default=None, metadata=_h("speed scale and AV speed cap (m/s); default the drivers' largest free speed")
    )
    # streaming reconstruction
    cell_dx_m: float = field(default=20.0, metadata=_h("cell length (m)"))
    cell_dt_s: float = field(default=5.0, metadata=_h("cell duration (s), a whole number of steps"))
    attributes: str = field(
        default="oracle",
        metadata=_h(
            "cell omega: 'oracle' (simulator's parameters) or 'data-driven' (mapping file)",
            choices=("oracle", "data-driven"),
        ),
    )
    mapping_path: str | None = field(default=None, metadata=_h("OmegaMapping file for attributes='data-driven'"))
    fd_path: str | None = field(default=None, metadata=_h("learned V(rho, omega) file for recon_error"))
    fd1_path: str | None = field(default=None, metadata=_h("learned V(rho) file for recon_error_1d"))
    trust_pickle: bool = field(
        default=False, metadata=_h("allow pickled (older) FD / mapping files; they can run code")
    )
    # reward
    reward_weights: dict[str, float] = field(
        default_factory=lambda: RewardWeights().as_dict(),
        metadata=_h("weight of every named reward term (gsom_env.envs.reward; fields of RewardWeights)"),
    )
    reward_speed_norm: str = field(
        default="speed_scale",
        metadata=_h(
            "divide the speed, wave and fd_spread terms by the speed scale ('speed_scale') or by the ring's uniform-flow "
            "speed ('equilibrium': the protocol's unit, comparable across ring lengths)",
            choices=("speed_scale", "equilibrium"),
        ),
    )
    render_mode: str | None = field(default=None, metadata=_h("None or 'rgb_array'", choices=(None, "rgb_array")))
    task: str | None = field(default=None, metadata=_h("the task preset these values came from"))

    # ------------------------------------------------------------------------------ construction
    @classmethod
    def from_dict(cls, d: dict) -> EnvConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(f"unknown config key(s) {unknown}; valid keys: {', '.join(sorted(names - {'task'}))}")
        return cls(**d)

    def as_dict(self) -> dict:
        out = {f.name: copy.deepcopy(getattr(self, f.name)) for f in dataclasses.fields(self)}
        for k in ("ring_length_m", "av_share", "accel_bounds_mps2"):
            if isinstance(out[k], tuple):
                out[k] = list(out[k])
        return out

    def __post_init__(self):
        _validate(self)

    def __getitem__(self, key: str):
        """Read access by key, as the dict API (``cfg["num_vehicles"]``); unknown keys raise KeyError."""
        if key not in _FIELD_NAMES:
            raise KeyError(key)
        return getattr(self, key)

    def get(self, key: str, default=None):
        return getattr(self, key) if key in _FIELD_NAMES else default

    def replace(self, **changes) -> EnvConfig:
        """A validated copy with ``changes`` (config keys)."""
        return make_env_config({**self.as_dict(), **changes, "task": None}, self.task)

    # -------------------------------------------------------------------------------- derived
    @property
    def ring_range(self) -> tuple[float, float]:
        v = self.ring_length_m
        if isinstance(v, tuple):
            return float(v[0]), float(v[1])
        return float(v), float(v)

    @property
    def max_ring_length(self) -> float:
        return float(self.max_ring_length_m) if self.max_ring_length_m is not None else self.ring_range[1]

    @property
    def gap_scale(self) -> float:
        return float(self.gap_scale_m) if self.gap_scale_m is not None else self.ring_range[1]

    @property
    def speed_scale(self) -> float:
        """Speed normalisation and AV speed cap (m/s): ``max_speed_mps``, or the drivers' largest V_f."""
        if self.max_speed_mps is not None:
            return float(self.max_speed_mps)
        dist = self.human_distribution
        tables = [p for p in (self.drivers_csv, self.av_drivers_csv) if p is not None]
        if tables:
            v = max(_table_vmax(str(p)) for p in tables)
            return max(v, float(self.human["v_free_mps"]) if self.drivers_csv is None else v)
        if dist is not None:
            return float(_dist_range(dist, "v_free_mps")[1])
        return float(self.human["v_free_mps"])

    @property
    def human_decel_mps2(self) -> float:
        """The hardest braking any vehicle can do: -accel_bounds_mps2[0] (m/s^2)."""
        return -float(self.accel_bounds_mps2[0])

    @property
    def steps_per_row(self) -> int:
        return int(round(self.cell_dt_s / self.dt_s))

    @property
    def warmup_steps(self) -> int:
        return int(round(self.warmup_s / self.dt_s))

    @property
    def rows_max(self) -> int:
        return (self.warmup_steps + self.control_steps) // self.steps_per_row + 2

    @property
    def nx_max(self) -> int:
        return int(math.ceil(self.max_ring_length / self.cell_dx_m - 1e-9))

    @property
    def variable_avs(self) -> bool:
        return self.av_share is not None

    @property
    def max_avs(self) -> int:
        if self.av_share is not None:
            return int(round(float(self.av_share[1]) * self.num_vehicles))
        if self.num_avs is None:
            raise TypeError("EnvConfig.num_avs is None and av_share is not set (validate it with make_env_config)")
        return int(self.num_avs)

    @property
    def slots(self) -> int:
        return max(self.max_avs, 1)

    @property
    def mem_steps(self) -> int:
        return int(round(self.obs_mean_speed_s / self.dt_s))

    @property
    def weights(self) -> tuple[float, ...]:
        return tuple(float(self.reward_weights[t]) for t in REWARD_TERMS)

    @property
    def law(self):
        """The humans' :class:`~gsom_env.micro.laws.Law`."""
        return LAWS[self.car_following]

    @property
    def slot_dim(self) -> int:
        """Observation values per AV slot (gsom_env.envs.observe)."""
        from .observe import slot_size

        return slot_size(self.obs, self.macro_cells, self.nx_max, self.variable_avs, self.mem_steps > 0)

    @property
    def obs_dim(self) -> int:
        """Length of one env's observation: slot_dim x slots."""
        return self.slot_dim * self.slots


_FIELD_NAMES = frozenset(f.name for f in dataclasses.fields(EnvConfig))


def default_config() -> dict:
    """All keys with their defaults (the sugiyama22 task)."""
    d = EnvConfig().as_dict()
    d.pop("task")
    return d


from .tasks import TASKS  # noqa: E402 - the task registry (gsom_env.envs.tasks) derives its presets from here

_NESTED = ("human", "reward_weights")


def _merge(base: dict, over: dict, where: str) -> dict:
    if not isinstance(over, dict):
        raise ConfigError(f"{where} must be a dict of config keys, got {type(over).__name__}")
    out = copy.deepcopy(base)
    for k, v in over.items():
        if k not in base:
            raise ConfigError(f"unknown {where} key {k!r}; valid keys: {', '.join(sorted(base))}")
        if k == "human" and isinstance(v, dict) and any(set(v) == set(law.fields) for law in LAWS.values()):
            out[k] = copy.deepcopy(v)  # a whole parameter set (of any law) replaces the humans
        elif k in _NESTED and isinstance(v, dict):
            if not isinstance(base[k], dict):
                raise ConfigError(f"config[{k!r}] must be a dict")
            out[k] = _merge(base[k], v, f"{where}[{k!r}]")
        else:
            out[k] = copy.deepcopy(v)
    return out


def make_config(config: dict | None = None, task: str | None = None, **overrides) -> dict:
    """Defaults <- task preset <- ``config`` <- keyword overrides, validated; a plain dict."""
    return make_env_config(config, task, **overrides).as_dict()


def make_env_config(config=None, task: str | None = None, **overrides) -> EnvConfig:
    """As :func:`make_config`, returning the frozen :class:`EnvConfig`."""
    if isinstance(config, EnvConfig):
        if task is not None or overrides:
            return make_env_config(
                {k: v for k, v in config.as_dict().items() if k != "task"}, task or config.task, **overrides
            )
        return config
    if task is not None and (not isinstance(task, str) or task not in TASKS):
        raise ConfigError(f"unknown task {task!r}; valid tasks: {', '.join(TASKS)}")
    cfg = default_config()
    if task is not None:
        cfg = _merge(cfg, TASKS[task], "task")
    user = dict(config or {})
    user.pop("task", None)
    cfg = _merge(cfg, user, "config")
    cfg = _merge(cfg, overrides, "config")
    cfg["task"] = task
    return EnvConfig.from_dict(cfg)


# ------------------------------------------------------------------------------------ validation
def _num(cfg, key, **kw) -> float:
    return number(getattr(cfg, key), f"config[{key!r}]", error=ConfigError, **kw)


def _pair(value, key, *, lo=None, hi=None) -> tuple[float, float]:
    if isinstance(value, Real) and not isinstance(value, bool):
        v = number(value, f"config[{key!r}]", lo=lo, hi=hi, error=ConfigError)
        return v, v
    seq = list(value) if hasattr(value, "__len__") and not isinstance(value, (str, dict)) else None
    if seq is None or len(seq) != 2:
        raise ConfigError(f"config[{key!r}] must be a number or [low, high], got {value!r}")
    a = number(seq[0], f"config[{key!r}][0]", lo=lo, hi=hi, error=ConfigError)
    b = number(seq[1], f"config[{key!r}][1]", lo=lo, hi=hi, error=ConfigError)
    if a > b:
        raise ConfigError(f"config[{key!r}] = {value!r} must have low <= high")
    return a, b


def _table_vmax(path: str) -> float:
    """Largest free-flow speed of the usable drivers of a table (cached per file and mtime)."""
    import os

    return _table_vmax_cached(path, os.path.getmtime(path) if os.path.exists(path) else 0.0)


@__import__("functools").lru_cache(maxsize=32)
def _table_vmax_cached(path: str, mtime: float) -> float:
    from ..recon.drivers import read_drivers

    d = read_drivers(path)
    if "status" in d:
        d = d[d["status"] == "ok"]
    v = d["v_free_mps"].dropna()
    if len(v) == 0:
        raise ConfigError(f"drivers table {path} has no usable calibrated driver (status ok, finite v_free_mps)")
    return float(min(max(v.max(), 1.0), 200.0))


def _dist_range(dist, name):
    from ..micro.population import DriverDistribution

    d = DriverDistribution() if dist == "default" else dist
    return tuple(getattr(d, name)) if not isinstance(d, dict) else tuple(d.get(name, getattr(DriverDistribution, name)))


def _set(cfg, key, value) -> None:
    object.__setattr__(cfg, key, value)


_HUMAN_BOUNDS = {  # (low, high, low excluded) of every law's parameter in config["human"]
    "tau_s": (0.0, 100.0, True),
    "beta_per_s": (0.0, 20.0, False),
    "s0_m": (0.0, 200.0, False),
    "time_gap_s": (0.0, 20.0, True),
    "v_free_mps": (0.0, 100.0, True),
    "a_mps2": (0.0, 20.0, True),
    "b_mps2": (0.0, 20.0, True),
    "delta": (0.0, 20.0, True),
}


def _validate(cfg: EnvConfig) -> None:  # noqa: C901 - one check per key, in order
    for f in dataclasses.fields(cfg):
        choices = f.metadata.get("choices")
        if choices is not None and getattr(cfg, f.name) not in choices:
            raise ConfigError(
                f"config[{f.name!r}] = {getattr(cfg, f.name)!r}; valid values: {', '.join(map(repr, choices))}"
            )
    if cfg.task is not None and cfg.task not in TASKS:
        raise ConfigError(f"unknown task {cfg.task!r}; valid tasks: {', '.join(TASKS)}")
    n = integer(cfg.num_vehicles, "config['num_vehicles']", lo=2, hi=10_000, error=ConfigError)
    _set(cfg, "num_vehicles", n)
    external = cfg.av_policy == "external"
    if cfg.av_share is not None:
        lo, hi = _pair(cfg.av_share, "av_share", lo=0.0, hi=1.0)
        _set(cfg, "av_share", (lo, hi))
        if round(hi * n) < 1 and external:
            raise ConfigError("config['av_share'] gives no AV for any draw; raise it or set num_avs")
        _set(cfg, "num_avs", None)
    else:
        if cfg.num_avs is None:
            raise ConfigError(
                "config['num_avs'] is None but av_share is not set: give num_avs (an integer) or av_share [low, high]"
            )
        a = integer(cfg.num_avs, "config['num_avs']", lo=0, error=ConfigError)
        if a > n:
            raise ConfigError(f"config['num_avs'] = {a} is more than num_vehicles = {n}; lower num_avs or add vehicles")
        if a == 0 and external:
            raise ConfigError("config['num_avs'] = 0 leaves nothing to control; use av_policy='human' or add an AV")
        _set(cfg, "num_avs", a)
    length = _num(cfg, "vehicle_length_m", lo=0, lo_open=True, hi=100)
    lo, hi = _pair(cfg.ring_length_m, "ring_length_m", lo=0.0, hi=1e6)
    _set(cfg, "ring_length_m", lo if lo == hi and isinstance(cfg.ring_length_m, Real) else (lo, hi))
    need = n * length
    if lo <= need:
        raise ConfigError(
            f"config['ring_length_m'] = {cfg.ring_length_m!r} is too short for {n} vehicles of "
            f"{length} m ({need:.1f} m of vehicles): use a ring longer than {need:.1f} m or fewer vehicles"
        )
    for key in ("max_ring_length_m", "gap_scale_m", "max_speed_mps"):
        if getattr(cfg, key) is not None:
            _set(cfg, key, _num(cfg, key, lo=0, lo_open=True, hi=1e6 if key != "max_speed_mps" else 200))
    if cfg.max_ring_length_m is not None and cfg.max_ring_length_m < hi:
        raise ConfigError(f"config['max_ring_length_m'] = {cfg.max_ring_length_m} is below the longest ring {hi} m")
    # human drivers
    keys = human_keys(cfg.car_following)
    if not isinstance(cfg.human, dict) or set(cfg.human) != set(keys):
        raise ConfigError(
            f"config['human'] must be a dict with exactly the keys {list(keys)} (the fields of car_following="
            f"{cfg.car_following!r}), got {cfg.human!r}"
        )
    hum = {}
    for k in keys:
        blo, bhi, open_lo = _HUMAN_BOUNDS[k]
        hum[k] = number(cfg.human[k], f"config['human'][{k!r}]", lo=blo, hi=bhi, lo_open=open_lo, error=ConfigError)
    _set(cfg, "human", hum)
    if cfg.car_following != "ovm" and (cfg.human_distribution is not None or cfg.drivers_csv or cfg.av_drivers_csv):
        raise ConfigError(
            f"config['human_distribution'] / drivers tables draw OVM drivers; with car_following="
            f"{cfg.car_following!r} give the humans in config['human']"
        )
    if cfg.human_distribution is not None and cfg.human_distribution != "default":
        _check_distribution(cfg.human_distribution)
    for key in ("drivers_csv", "av_drivers_csv"):
        v = getattr(cfg, key)
        if v is not None and not isinstance(v, (str, bytes)) and not hasattr(v, "__fspath__"):
            raise ConfigError(f"config[{key!r}] must be a path, got {v!r}")
    _set(cfg, "human_accel_noise_mps2", _num(cfg, "human_accel_noise_mps2", lo=0, hi=20))
    _set(cfg, "human_omega_L", _num(cfg, "human_omega_L", lo=-50, hi=50))
    if cfg.human_failsafe_min_gap_m is not None:
        _set(cfg, "human_failsafe_min_gap_m", _num(cfg, "human_failsafe_min_gap_m", lo=0, hi=100))
    amin, amax = _pair(cfg.accel_bounds_mps2, "accel_bounds_mps2", lo=-100.0, hi=100.0)
    if not amin < 0 < amax:
        raise ConfigError(f"config['accel_bounds_mps2'] must be [negative, positive], got {cfg.accel_bounds_mps2!r}")
    _set(cfg, "accel_bounds_mps2", (amin, amax))
    _set(cfg, "initial_perturbation_m", _num(cfg, "initial_perturbation_m", lo=0, hi=1e4))
    # time
    dt = _num(cfg, "dt_s", lo=0, lo_open=True, hi=10.0)
    _set(cfg, "dt_s", dt)
    _set(cfg, "warmup_s", _num(cfg, "warmup_s", lo=0, hi=1e5))
    _set(cfg, "control_steps", integer(cfg.control_steps, "config['control_steps']", lo=1, hi=10**8, error=ConfigError))
    _set(cfg, "action_repeat", integer(cfg.action_repeat, "config['action_repeat']", lo=1, hi=1000, error=ConfigError))
    # action
    for key, top in (
        ("max_accel_mps2", 100.0),
        ("max_decel_mps2", 100.0),
        ("speed_tracking_s", 1e4),
        ("speed_offset_mps", 200.0),
        ("cell_dx_m", 1e5),
        ("cell_dt_s", 1e5),
    ):
        _set(cfg, key, _num(cfg, key, lo=0, lo_open=True, hi=top))
    _set(cfg, "failsafe_min_gap_m", _num(cfg, "failsafe_min_gap_m", lo=0, hi=1e3))
    _set(cfg, "obs_mean_speed_s", _num(cfg, "obs_mean_speed_s", lo=0, hi=1e4))
    if cfg.max_decel_mps2 > -amin or cfg.max_accel_mps2 > amax:
        raise ConfigError(
            "the AV action range (max_accel_mps2, max_decel_mps2) must lie inside accel_bounds_mps2 "
            f"{list(cfg.accel_bounds_mps2)}"
        )
    if cfg.action_mode in ("speed_offset", "pi_residual") and cfg.obs_mean_speed_s <= 0:
        raise ConfigError(
            f"action_mode={cfg.action_mode!r} uses the AV's own mean speed over obs_mean_speed_s: set "
            "obs_mean_speed_s > 0 (e.g. 38.0, PI with saturation's window)"
        )
    if cfg.obs_mean_speed_s > 0 and cfg.mem_steps < 1:
        raise ConfigError(f"config['obs_mean_speed_s'] = {cfg.obs_mean_speed_s} is shorter than one step dt_s = {dt}")
    steps_per_row = cfg.cell_dt_s / dt
    if abs(steps_per_row - round(steps_per_row)) > 1e-6 * max(1.0, steps_per_row) or round(steps_per_row) < 1:
        raise ConfigError(
            f"config['cell_dt_s'] = {cfg.cell_dt_s} must be a whole number of time steps of "
            f"dt_s = {dt} (cells align with steps, so streaming Edie stays exact)"
        )
    if cfg.cell_dx_m > lo:
        raise ConfigError(f"config['cell_dx_m'] = {cfg.cell_dx_m} is longer than the shortest ring {lo} m")
    _set(cfg, "macro_cells", integer(cfg.macro_cells, "config['macro_cells']", lo=1, hi=1000, error=ConfigError))
    if cfg.nx_max > 100_000:
        raise ConfigError(
            f"{cfg.nx_max} cells per ring ({cfg.max_ring_length} m / cell_dx_m {cfg.cell_dx_m} m) is "
            "too many: use larger cells"
        )
    if cfg.attributes == "data-driven" and not cfg.mapping_path:
        raise ConfigError(
            "attributes='data-driven' needs config['mapping_path'] (an OmegaMapping file trained "
            "with streaming kinematics, see scripts/train_env_mapping.py)"
        )
    for key in ("mapping_path", "fd_path", "fd1_path"):
        v = getattr(cfg, key)
        if v is not None and not isinstance(v, (str, bytes)) and not hasattr(v, "__fspath__"):
            raise ConfigError(f"config[{key!r}] must be a path, got {v!r}")
    if not isinstance(cfg.trust_pickle, bool):
        raise ConfigError(f"config['trust_pickle'] must be true or false, got {cfg.trust_pickle!r}")
    # reward
    w = cfg.reward_weights
    if not isinstance(w, dict):
        raise ConfigError(f"config['reward_weights'] must be a dict of term -> weight, got {w!r}")
    unknown = sorted(set(w) - set(REWARD_TERMS))
    if unknown:
        raise ConfigError(f"unknown reward term(s) {unknown}; valid terms: {', '.join(REWARD_TERMS)}")
    full = {  # a term missing here (a config built directly, not merged over the defaults) weighs 0
        t: number(w.get(t, 0.0), f"config['reward_weights'][{t!r}]", lo=-1e6, hi=1e6, error=ConfigError)
        for t in REWARD_TERMS
    }
    _set(cfg, "reward_weights", full)
    # a ring too short for its drivers to move (uniform flow at rest) is refused
    if cfg.drivers_csv is None:
        s0 = hum["s0_m"] if cfg.human_distribution is None else sum(_dist_range(cfg.human_distribution, "s0_m")) / 2
        room = n * (length + s0)
        if lo <= room:
            raise ConfigError(
                f"config['ring_length_m'] = {cfg.ring_length_m!r} leaves the drivers no room to move: {n} vehicles of "
                f"{length} m with jam gap s0 = {s0:g} m need a ring longer than the minimum feasible ring length "
                f"{room:.1f} m; use ring_length_m > {room:.1f} or fewer vehicles"
            )
    _ = Integral  # (numbers.Integral is what integer() accepts)


def _check_distribution(d) -> None:
    from ..micro.population import DriverDistribution

    if not isinstance(d, dict):
        raise ConfigError(f"config['human_distribution'] must be 'default' or a dict of [low, high] ranges, got {d!r}")
    names = [f.name for f in dataclasses.fields(DriverDistribution) if f.name != "table"]
    unknown = sorted(set(d) - set(names))
    if unknown:
        raise ConfigError(f"unknown human_distribution key(s) {unknown}; valid: {', '.join(names)}")
    for k, v in d.items():
        lo, hi = _pair(v, f"human_distribution'][{k!r}", lo=0.0, hi=1e4)
        if k in ("tau_s", "time_gap_s", "length_m") and lo <= 0:
            raise ConfigError(f"config['human_distribution'][{k!r}] must be > 0, got {v!r}")
