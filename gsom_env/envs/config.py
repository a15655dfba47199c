"""Configuration of ``gsom_env/RingMixed-v0``: defaults, task presets, validation.

A config is a plain dict merged over :func:`default_config` (highway-env style), then over the
task preset when ``task=`` is given (the user's keys win over the preset's). Unknown keys are
rejected with the list of valid ones; values are checked (ring long enough for its vehicles,
AV count, cell sizes that fit the time step, ...) with errors that name the key and the fix.

Task presets (:data:`TASKS`):

- ``sugiyama22``: 22 vehicles, 1 AV, ring length drawn per episode from [220, 270] m (the
  Flow ring task), dt 0.1 s, 75 s warm-up (AV drives as a human), 3000 control steps. Human
  OVM: tau 1.0 s, beta 1.2 1/s, s0 3 m, T 0.4 s, V_f 15 m/s, l 5 m. At the uniform gaps of these
  rings (5.0-7.3 m, equilibrium speed 5-11 m/s) V_opt' = 1/T = 2.5 1/s > 1/(2 tau) + beta =
  1.7 1/s: string-unstable (margin 0.8 1/s), so uncontrolled traffic develops stop-and-go
  waves. The strong relative-speed gain keeps these drivers from colliding when they brake
  into a stopped queue (with beta = 0.6 they overshoot s0 and touch). It is also the default
  config.
- ``paper600``: the Appendix C ring: 600 m, paper HV parameters (tau 1.7, beta 0.9, s0 15,
  T 0.5, V_f 40), N = 24 (unstable range 16-29), 2 AVs by default (``num_avs`` configurable).
- ``hetero``: 30 vehicles on [400, 480] m, every HV with its own OVM parameters drawn each
  episode from :class:`gsom_env.micro.population.DriverDistribution` (or resampled from a
  calibrated ``drivers_csv``) with per-driver acceleration noise; AV share drawn per episode
  from [5 %, 50 %] (``av_share``).
"""

from __future__ import annotations

import copy
from numbers import Real

__all__ = ["default_config", "TASKS", "make_config", "ConfigError", "REWARD_TERMS"]

REWARD_TERMS = ("speed", "wave", "heterogeneity", "accel", "collision", "uniformity")


class ConfigError(ValueError):
    """An invalid env config; the message names the key and the fix."""


def default_config() -> dict:
    """All keys with their defaults (the sugiyama22 task)."""
    return {
        # ring and vehicles
        "ring_length_m": [220.0, 270.0],  # number, or [low, high] drawn uniformly per episode
        "max_ring_length_m": None,  # longest ring a reset may ask for (sizes cell arrays); default: high end
        "gap_scale_m": None,  # gap normalisation of the local observation; default: high end of ring_length_m
        "num_vehicles": 22,
        "num_avs": 1,
        "av_share": None,  # [low, high]: draw the AV count per episode as a share of num_vehicles
        "av_policy": "external",  # "external": actions drive the AVs; "human": AVs drive as HVs
        "vehicle_length_m": 5.0,
        # human drivers (OVM)
        "human": {"tau_s": 1.0, "beta_per_s": 1.2, "s0_m": 3.0, "time_gap_s": 0.4, "v_free_mps": 15.0},
        "human_distribution": None,  # "default" or a dict of DriverDistribution ranges: per-driver draws
        "drivers_csv": None,  # calibrated drivers (gsom-env attributes) to resample HVs from
        "human_accel_noise_mps2": 0.0,  # std of additive acceleration noise of every HV
        "human_omega_L": 1.0,  # jerk attribute assumed for HVs in the oracle cell omega
        "accel_bounds_mps2": [-9.0, 4.0],  # physical bounds for every vehicle
        "initial_perturbation_m": 1.0,  # std of random offsets of the initial uniform spacing
        # time
        "dt_s": 0.1,
        "warmup_s": 75.0,
        "control_steps": 3000,
        # AV action
        # "accel": action -> acceleration (default); "speed": action -> target speed (a + 1) / 2 x
        # max_speed_mps, tracked as a = (v_target - v) / speed_tracking_s (then the same bounds);
        # "speed_offset": target speed = the AV's own mean speed over obs_mean_speed_s + a x
        # speed_offset_mps (the structure of PI with saturation: it adapts to any ring by itself)
        "action_mode": "accel",
        "speed_tracking_s": 1.0,
        "speed_offset_mps": 3.0,
        "max_accel_mps2": 3.0,
        "max_decel_mps2": 9.0,  # the humans' braking capability: an AV that brakes less hits their queues
        "nan_action": "raise",  # "raise" or "zero" (replaced by 0 and counted in info)
        # "safe_velocity": cap the AV acceleration so it can always stop behind its leader's
        # stopping point (as SUMO's safe speed did for Flow's RL vehicles); None: no safety layer
        "av_failsafe": "safe_velocity",
        "failsafe_min_gap_m": 2.0,
        # observation
        "obs": "local+macro",  # "local", "macro", "local+macro", "global"
        "macro_cells": 3,  # K cells downstream and K upstream of each AV
        "obs_mean_speed_s": 0.0,  # > 0: one more value per AV: its own mean speed over this window / v_max
        "max_speed_mps": 15.0,  # normalisation of speeds
        # streaming reconstruction
        "cell_dx_m": 20.0,
        "cell_dt_s": 5.0,
        "attributes": "oracle",  # "oracle" (simulator's V_f, omega^L) or "data-driven" (mapping file)
        "mapping_path": None,  # OmegaMapping file for attributes="data-driven"
        "fd_path": None,  # learned FD file (2-input) for recon_error; 1-input for recon_error_1d
        "fd1_path": None,
        # reward
        "reward_weights": {"speed": 1.0, "wave": 0.5, "heterogeneity": 0.0, "accel": 0.05, "collision": 10.0,
                           "uniformity": 0.0},
        # rendering
        "render_mode": None,
    }


TASKS: dict[str, dict] = {
    "sugiyama22": {},
    "paper600": {
        "ring_length_m": 600.0, "num_vehicles": 24, "num_avs": 2,
        "human": {"tau_s": 1.7, "beta_per_s": 0.9, "s0_m": 15.0, "time_gap_s": 0.5, "v_free_mps": 40.0},
        "max_speed_mps": 40.0, "cell_dx_m": 30.0, "cell_dt_s": 5.0, "max_accel_mps2": 4.0, "max_decel_mps2": 9.0,
    },
    "hetero": {
        "ring_length_m": [400.0, 480.0], "num_vehicles": 30, "num_avs": None, "av_share": [0.05, 0.5],
        "human_distribution": "default", "max_speed_mps": 25.0,
    },
}

_CHOICES = {
    "av_policy": ("external", "human"),
    "nan_action": ("raise", "zero"),
    "obs": ("local", "macro", "local+macro", "global"),
    "attributes": ("oracle", "data-driven"),
    "render_mode": (None, "rgb_array"),
    "av_failsafe": (None, "safe_velocity"),
    "action_mode": ("accel", "speed", "speed_offset"),
}


def _merge(base: dict, over: dict, where: str) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if k not in base:
            raise ConfigError(f"unknown {where} key {k!r}; valid keys: {', '.join(sorted(base))}")
        if isinstance(base[k], dict) and isinstance(v, dict) and k in ("human", "reward_weights"):
            out[k] = _merge(base[k], v, f"{where}[{k!r}]")
        else:
            out[k] = copy.deepcopy(v)
    return out


def make_config(config: dict | None = None, task: str | None = None, **overrides) -> dict:
    """Defaults <- task preset <- ``config`` <- keyword overrides, validated."""
    if task is not None and task not in TASKS:
        raise ConfigError(f"unknown task {task!r}; valid tasks: {', '.join(TASKS)}")
    cfg = default_config()
    if task is not None:
        cfg = _merge(cfg, TASKS[task], "task")
    cfg = _merge(cfg, dict(config or {}), "config")
    cfg = _merge(cfg, overrides, "config")
    cfg["task"] = task
    _validate(cfg)
    return cfg


def _number(cfg, key, lo=None, strictly=True):
    v = cfg[key]
    if not isinstance(v, Real) or v != v:
        raise ConfigError(f"config[{key!r}] must be a number, got {v!r}")
    if lo is not None and (v <= lo if strictly else v < lo):
        raise ConfigError(f"config[{key!r}] must be {'>' if strictly else '>='} {lo}, got {v}")
    return float(v)


def _range(cfg, key):
    v = cfg[key]
    if isinstance(v, Real):
        return float(v), float(v)
    if isinstance(v, (list, tuple)) and len(v) == 2 and all(isinstance(x, Real) for x in v) and v[0] <= v[1]:
        return float(v[0]), float(v[1])
    raise ConfigError(f"config[{key!r}] must be a number or [low, high] with low <= high, got {v!r}")


def _validate(cfg: dict) -> None:
    for key, choices in _CHOICES.items():
        if cfg[key] not in choices:
            raise ConfigError(f"config[{key!r}] = {cfg[key]!r}; valid values: {', '.join(map(repr, choices))}")
    n = cfg["num_vehicles"]
    if not isinstance(n, int) or n < 2:
        raise ConfigError(f"config['num_vehicles'] must be an integer >= 2, got {n!r}")
    if cfg["av_share"] is not None:
        lo, hi = _range(cfg, "av_share")
        if not 0 <= lo <= hi <= 1:
            raise ConfigError(f"config['av_share'] must lie in [0, 1], got {cfg['av_share']!r}")
        if round(hi * n) < 1 and cfg["av_policy"] == "external":
            raise ConfigError("config['av_share'] gives no AV for any draw; raise it or set num_avs")
    else:
        a = cfg["num_avs"]
        if not isinstance(a, int) or a < 0:
            raise ConfigError(f"config['num_avs'] must be an integer >= 0, got {a!r}")
        if a > n:
            raise ConfigError(f"config['num_avs'] = {a} is more than num_vehicles = {n}; lower num_avs or add vehicles")
        if a == 0 and cfg["av_policy"] == "external":
            raise ConfigError("config['num_avs'] = 0 leaves nothing to control; use av_policy='human' or add an AV")
    length = _number(cfg, "vehicle_length_m", 0)
    lo, hi = _range(cfg, "ring_length_m")
    if lo <= 0:
        raise ConfigError(f"config['ring_length_m'] must be positive, got {cfg['ring_length_m']!r}")
    need = n * length
    if lo <= need:
        raise ConfigError(f"config['ring_length_m'] = {cfg['ring_length_m']!r} is too short for {n} vehicles of "
                          f"{length} m ({need:.1f} m of vehicles): use a ring longer than {need:.1f} m or fewer vehicles")
    for key in ("max_ring_length_m", "gap_scale_m"):
        if cfg[key] is not None:
            _number(cfg, key, 0)
    if cfg["max_ring_length_m"] is not None and cfg["max_ring_length_m"] < hi:
        raise ConfigError(f"config['max_ring_length_m'] = {cfg['max_ring_length_m']} is below the longest ring {hi} m")
    dt = _number(cfg, "dt_s", 0)
    for key in ("warmup_s",):
        _number(cfg, key, 0, strictly=False)
    if not isinstance(cfg["control_steps"], int) or cfg["control_steps"] < 1:
        raise ConfigError(f"config['control_steps'] must be an integer >= 1, got {cfg['control_steps']!r}")
    for key in ("max_accel_mps2", "max_decel_mps2", "max_speed_mps", "cell_dx_m", "cell_dt_s", "speed_tracking_s",
                "speed_offset_mps"):
        _number(cfg, key, 0)
    _number(cfg, "human_accel_noise_mps2", 0, strictly=False)
    _number(cfg, "initial_perturbation_m", 0, strictly=False)
    _number(cfg, "obs_mean_speed_s", 0, strictly=False)
    if cfg["action_mode"] == "speed_offset" and cfg["obs_mean_speed_s"] <= 0:
        raise ConfigError("action_mode='speed_offset' offsets the AV's own mean speed over obs_mean_speed_s: set "
                          "obs_mean_speed_s > 0 (e.g. 38.0, PI with saturation's window)")
    steps_per_row = cfg["cell_dt_s"] / dt
    if abs(steps_per_row - round(steps_per_row)) > 1e-9 or round(steps_per_row) < 1:
        raise ConfigError(f"config['cell_dt_s'] = {cfg['cell_dt_s']} must be a whole number of time steps of "
                          f"dt_s = {dt} (cells align with steps, so streaming Edie stays exact)")
    if cfg["cell_dx_m"] > lo:
        raise ConfigError(f"config['cell_dx_m'] = {cfg['cell_dx_m']} is longer than the shortest ring {lo} m")
    k = cfg["macro_cells"]
    if not isinstance(k, int) or k < 1:
        raise ConfigError(f"config['macro_cells'] must be an integer >= 1, got {k!r}")
    amin, amax = _range(cfg, "accel_bounds_mps2")
    if not amin < 0 < amax:
        raise ConfigError(f"config['accel_bounds_mps2'] must be [negative, positive], got {cfg['accel_bounds_mps2']!r}")
    if cfg["max_decel_mps2"] > -amin or cfg["max_accel_mps2"] > amax:
        raise ConfigError("the AV action range (max_accel_mps2, max_decel_mps2) must lie inside accel_bounds_mps2")
    for name in ("tau_s", "time_gap_s"):
        if not cfg["human"][name] > 0:
            raise ConfigError(f"config['human'][{name!r}] must be > 0")
    if cfg["attributes"] == "data-driven" and not cfg["mapping_path"]:
        raise ConfigError("attributes='data-driven' needs config['mapping_path'] (an OmegaMapping file trained "
                          "with streaming kinematics, see scripts/train_env_mapping.py)")
    w = cfg["reward_weights"]
    bad = [t for t, v in w.items() if not isinstance(v, Real)]
    if bad:
        raise ConfigError(f"reward weights must be numbers: {bad}")
