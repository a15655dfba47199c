"""The task registry: one typed record per task, owning everything physical.

A :class:`Task` fixes the physics of its rings (every key of :data:`PHYSICAL_KEYS`: ring length
range, vehicle count, AV count or share, the human population and its law, noise, the humans'
emergency brake, the AV failsafe and actuation limits, warm-up and horizon, the reconstruction
grid) and the evaluation protocol's ring lengths inside (``in_range_m``) and outside
(``out_of_range_m``) its training range. The env presets (``gym.make(..., task=...)``), the
protocol (:mod:`agents.protocol`), the CLI's choices and the docs' task table derive from here
(``tests/envs/test_tasks.py`` checks they agree). A policy or a controller owns only its
interface (:data:`INTERFACE_KEYS`: what it observes and how its actions are read); a physical key
in a policy's ``config.json`` that differs from the task's is refused (:func:`check_physics`).

Tasks (uniform-flow speeds v* at the protocol's lengths in ``docs/env.md``):

- ``sugiyama22``: 22 vehicles, 1 AV, ring length drawn per episode from [220, 270] m (the Flow
  ring task), dt 0.1 s, 75 s warm-up (AV drives as a human), 3000 control steps. Human OVM:
  tau 1.0 s, beta 1.2 1/s, s0 3 m, T 0.4 s, V_f 15 m/s, l 5 m. At the uniform gaps of these rings
  (5.0-7.3 m, equilibrium speed 5-11 m/s) V_opt' = 1/T = 2.5 1/s > 1/(2 tau) + beta = 1.7 1/s:
  string-unstable (margin 0.8 1/s), so uncontrolled traffic develops stop-and-go waves.
- ``paper600``: the Appendix C ring: 600 m, paper HV parameters (tau 1.7, beta 0.9, s0 15, T 0.5,
  V_f 40), N = 24 (unstable range 16-29), 2 AVs.
- ``hetero``: 30 vehicles on [400, 480] m, every human with its own OVM parameters drawn each
  episode (:class:`gsom_env.micro.population.DriverDistribution`: tau 0.8-1.6 s, beta 0.3-0.7 1/s,
  s0 3-7 m, T 0.5-1.0 s, V_f 15-25 m/s, noise std 0.05-0.3 m/s^2); AV share drawn per episode from
  [5 %, 50 %]. Redesigned in protocol v2 (beta was 0.6-1.0: almost no waves).
- ``flow_ring22``: Flow's ring (Wu et al.; Kreidieh et al. 2018): 22 vehicles of which 1 AV on
  [220, 270] m, IDM humans v0 30 m/s, T 1 s, a 1 m/s^2, b 1.5 m/s^2, delta 4, s0 2 m, 5 m
  vehicles, Gaussian acceleration noise of std 0.2 m/s^2 per 0.1 s step (Flow's ``noise=0.2`` of
  its IDMController in the published ring experiments; later Flow versions scale it by
  sqrt(sim_step)), 75 s warm-up (Flow's 750 warm-up steps), 3000 control steps.
- ``ngsim_ring``: real drivers: 30 humans resampled per episode from the shipped calibrated
  population ``ngsim_i80`` (:mod:`gsom_env.populations`), 1 AV, [405, 435] m, 300 s warm-up.
  Measured (``results/ngsim_ring/``): uncontrolled traffic forms stop-and-go waves there (speed
  std 0.64-0.99 v*), none collides (the humans' emergency brake binds), and both out-of-range
  lengths are longer rings (shorter ones leave many draws no room to move).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["Task", "TASK_REGISTRY", "TASKS", "PHYSICAL_KEYS", "INTERFACE_KEYS", "check_physics", "get_task"]

# EnvConfig keys a task owns (the traffic, its sensors' grid and its safety layers)
PHYSICAL_KEYS = (
    "ring_length_m",
    "num_vehicles",
    "num_avs",
    "av_share",
    "vehicle_length_m",
    "car_following",
    "human",
    "human_distribution",
    "drivers_csv",
    "av_drivers_csv",
    "human_accel_noise_mps2",
    "human_failsafe_min_gap_m",
    "human_omega_L",
    "accel_bounds_mps2",
    "initial_perturbation_m",
    "dt_s",
    "warmup_s",
    "control_steps",
    "av_failsafe",
    "failsafe_min_gap_m",
    "max_accel_mps2",
    "max_decel_mps2",
    "max_speed_mps",
    "cell_dx_m",
    "cell_dt_s",
)
# EnvConfig keys a policy owns: what it observes and how its action is read
INTERFACE_KEYS = (
    "obs",
    "macro_cells",
    "obs_mean_speed_s",
    "gap_scale_m",
    "action_mode",
    "action_repeat",
    "speed_tracking_s",
    "speed_offset_mps",
)


@dataclass(frozen=True)
class Task:
    """One task: its name, what it is, its physics (EnvConfig keys of :data:`PHYSICAL_KEYS`, the
    rest at their defaults) and the protocol's ring lengths (m)."""

    name: str
    summary: str
    physics: dict[str, Any] = field(default_factory=dict)
    in_range_m: tuple[float, ...] = ()
    out_of_range_m: tuple[float, ...] = ()
    interface: dict[str, Any] = field(default_factory=dict)  # the task's default interface (users may change it)

    def __post_init__(self):
        bad = sorted(set(self.physics) - set(PHYSICAL_KEYS))
        if bad:
            raise ValueError(f"task {self.name}: {bad} are not physical keys (PHYSICAL_KEYS)")
        bad = sorted(set(self.interface) - set(INTERFACE_KEYS))
        if bad:
            raise ValueError(f"task {self.name}: {bad} are not interface keys (INTERFACE_KEYS)")

    @property
    def preset(self) -> dict[str, Any]:
        """The config keys ``task=`` sets (physics then the default interface)."""
        return {**self.physics, **self.interface}

    @property
    def lengths(self) -> dict[str, tuple[float, ...]]:
        return {"in_range": self.in_range_m, "out_of_range": self.out_of_range_m}

    @property
    def all_lengths_m(self) -> tuple[float, ...]:
        return self.in_range_m + self.out_of_range_m


# hetero's humans: DriverDistribution's ranges with a weaker relative-speed gain beta (0.3-0.7 1/s
# instead of 0.6-1.0): with the default ranges uncontrolled traffic barely waved (speed std
# 0.03 v*, and constant zero acceleration outranked human); with these, 1.1 v* on the dev seeds
HETERO_DRIVERS = {
    "tau_s": [0.8, 1.6],
    "beta_per_s": [0.3, 0.7],
    "s0_m": [3.0, 7.0],
    "time_gap_s": [0.5, 1.0],
    "v_free_mps": [15.0, 25.0],
    "accel_noise_mps2": [0.05, 0.3],
}
FLOW_IDM = {"v_free_mps": 30.0, "time_gap_s": 1.0, "s0_m": 2.0, "a_mps2": 1.0, "b_mps2": 1.5, "delta": 4.0}

TASK_REGISTRY: dict[str, Task] = {
    t.name: t
    for t in (
        Task(
            "sugiyama22",
            "22 OVM vehicles (string-unstable), 1 AV, 220-270 m: the Flow ring task with OVM humans",
            {},
            (220.0, 245.0, 270.0),
            (200.0, 300.0),
        ),
        Task(
            "paper600",
            "the paper's Appendix C ring: 24 HV-type OVM vehicles on 600 m, 2 AVs",
            {
                "ring_length_m": 600.0,
                "num_vehicles": 24,
                "num_avs": 2,
                "human": {"tau_s": 1.7, "beta_per_s": 0.9, "s0_m": 15.0, "time_gap_s": 0.5, "v_free_mps": 40.0},
                "cell_dx_m": 30.0,
                "cell_dt_s": 5.0,
                "max_accel_mps2": 4.0,
                "max_decel_mps2": 9.0,
            },
            (600.0,),
            (540.0, 660.0),
        ),
        Task(
            "hetero",
            "30 heterogeneous OVM humans drawn per episode (weak relative-speed gain: stop-and-go), AV share 5-50 %",
            {
                "ring_length_m": [400.0, 480.0],
                "num_vehicles": 30,
                "num_avs": None,
                "av_share": [0.05, 0.5],
                "human_distribution": dict(HETERO_DRIVERS),
            },
            (400.0, 440.0, 480.0),
            (360.0, 520.0),
        ),
        Task(
            "flow_ring22",
            "Flow's ring: 22 IDM vehicles (Flow's parameters and noise), 1 AV, 220-270 m",
            {
                "ring_length_m": [220.0, 270.0],
                "num_vehicles": 22,
                "num_avs": 1,
                "car_following": "idm",
                "human": dict(FLOW_IDM),
                "human_accel_noise_mps2": 0.2,
                "max_speed_mps": 30.0,
            },
            (220.0, 245.0, 270.0),
            (200.0, 300.0),
        ),
        Task(
            "ngsim_ring",
            "30 real drivers resampled from the calibrated NGSIM I-80 population (ngsim_i80), 1 AV, 405-435 m",
            {
                "ring_length_m": [405.0, 435.0],
                "num_vehicles": 30,
                "num_avs": 1,
                "drivers_csv": "ngsim_i80",
                "warmup_s": 300.0,
                "max_speed_mps": 15.0,
            },
            (405.0, 420.0, 435.0),
            (600.0, 660.0),
        ),
    )
}
TASKS: dict[str, dict[str, Any]] = {name: t.preset for name, t in TASK_REGISTRY.items()}


def get_task(name: str) -> Task:
    if name not in TASK_REGISTRY:
        from ..errors import GsomError

        raise GsomError(f"unknown task {name!r}; valid tasks: {', '.join(TASK_REGISTRY)}")
    return TASK_REGISTRY[name]


def _plain(v):
    """A config value in a comparable form: tuples as lists, numbers as floats (JSON round trip)."""
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, bool) or v is None or isinstance(v, str):
        return v
    try:
        return float(v)
    except (TypeError, ValueError):
        return v


def check_physics(task: str, declared: dict[str, Any], *, where: str, base: dict[str, Any] | None = None) -> None:
    """Refuse a physical key in ``declared`` (a policy's or a controller's env config) whose value is
    neither the task's nor (when the caller runs a variant: ``base``, the caller's own physical
    overrides) the variant's, naming the key and the task's value. Values compare as written and as
    validated (so ``num_avs`` 15 next to the task's ``av_share`` is refused, although validation
    would drop it), a derived default by its value (a declared ``max_speed_mps`` 15 equals a task
    whose speed scale is 15)."""
    from .config import ConfigError, make_env_config

    phys = {k: v for k, v in declared.items() if k in PHYSICAL_KEYS}
    if not phys:
        return
    own = {k: v for k, v in (base or {}).items() if k in PHYSICAL_KEYS}
    runs = [make_env_config(None, task)] + ([make_env_config(own, task)] if own else [])
    try:
        mine = make_env_config({**own, **phys}, task)
    except ConfigError as err:
        raise ConfigError(f"{where}: {err}") from None

    def value(cfg, k):
        return cfg.speed_scale if k == "max_speed_mps" else _plain(cfg.as_dict()[k])

    for k, raw in phys.items():
        written = value(mine, k) if k == "max_speed_mps" else _plain(raw)
        if all(value(mine, k) != value(run, k) or written != value(run, k) for run in runs):
            raise ConfigError(
                f"{where} sets {k} = {raw!r}, but task {task!r} fixes {k} = {value(runs[0], k)!r}: the task owns "
                "the physics (gsom_env.envs.tasks.PHYSICAL_KEYS); remove the key or set the task's value"
            )
