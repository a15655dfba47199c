"""The pre-registered heterogeneous ring scenarios of the GSOM vs ARZ comparison (paper Sec. 3).

The scenario set is a committed file, :data:`SCENARIO_FILE` (``ring_scenarios.json`` next to
this module), fixed before any result was computed from it; :func:`load_scenarios` reads and
validates it (at least :data:`MIN_SCENARIOS` scenarios, unique names, ``hetero_platoon_ring``
among them, a ``quick`` subset of at least :data:`MIN_QUICK` that contains it).

Kinds of scenario (:class:`RingScenario`, field ``kind``):

- ``population``: ``n_vehicles`` drivers on a ring of ``ring_length_m``; humans drawn (with
  replacement) from a calibrated driver population (``humans``: a shipped population name such
  as ``ngsim_i80``, read by :func:`gsom_env.recon.drivers.read_drivers`; ``NAME:TYPE`` keeps the
  rows of one ``vehicle_type``), a share ``av_share`` of AVs from ``avs`` (a population, or
  ``appendix_c:AV1`` / ``appendix_c:AV2`` for the Appendix C controllers), placed ``mixed``
  (random positions) or as one ``platoon``;
- ``synthetic``: humans from :class:`gsom_env.micro.population.DriverDistribution` (independent
  uniform parameters), the project's simulated ring;
- ``hetero_platoon``: the mixed-platoon ring of :mod:`gsom_env.experiments.hetero_platoon` on
  ``ring_length_m`` (``platoon_size`` vehicles per platoon, default the module's 48; the scenario's
  ``perturbation`` perturbs the start's gaps).

Initial condition of a run (``start``): ``uniform`` gaps s_i = s* (1 + a sin(2 pi m i / N + phi))
with s* = (L - sum l) / N (the Appendix C start, DESIGN 2.1), or ``equilibrium`` gaps (each
driver's own gap at the ring's common equilibrium speed v*, ``gsom_env.micro.ovm.ring_equilibrium``)
times the same factor, rescaled to close the ring; every vehicle starts at v* (no relative speed:
with calibrated populations, whose standstill gaps range over 1-20 m, starting each driver at its
own equilibrium speed for a uniform gap gave neighbours 30 m/s apart and collisions within a
second). a = ``perturbation``, m = ``waves``, phi drawn per run.

Runs: each scenario has a *training* run and a *test* run with the same drivers in the same
order and independent noise and phase (``numpy.random.SeedSequence(seed).spawn``: one stream for
the drivers, one per run), so the test run starts from a state the models never saw. Humans get
Gaussian acceleration noise of a per-driver std drawn in ``noise_hv_mps2``, AVs ``noise_av_mps2``.
The first ``warmup_s`` of a run are simulated and not recorded into the cells.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import pandas as pd

from ..micro.ovm import OVMParams, ring_equilibrium
from ..micro.ring import RingState, simulate
from ..micro.trajectory import trajectory_from_simulation

__all__ = [
    "KINDS",
    "MIN_QUICK",
    "MIN_SCENARIOS",
    "SCENARIO_FILE",
    "RingScenario",
    "ScenarioRun",
    "ScenarioSet",
    "load_scenarios",
    "simulate_scenario",
]

SCENARIO_FILE = Path(__file__).with_name("ring_scenarios.json")
MIN_SCENARIOS = 20
MIN_QUICK = 5
KINDS = ("population", "synthetic", "hetero_platoon")
RUNS = ("train", "test")
APPENDIX_C = "appendix_c:"


@dataclass(frozen=True)
class RingScenario:
    """One pre-registered ring scenario (see the module docstring for each field)."""

    name: str
    kind: str
    description: str = ""
    humans: str = "ngsim_i80"
    avs: str | None = None
    av_share: float = 0.0
    order: str = "mixed"
    n_vehicles: int = 60
    ring_length_m: float = 1500.0
    start: str = "uniform"
    perturbation: float = 0.3
    waves: int = 1
    duration_s: float = 300.0
    warmup_s: float = 0.0
    cell_dx_m: float = 75.0
    cell_dt_s: float = 10.0
    noise_hv_mps2: tuple[float, float] = (0.05, 0.3)
    noise_av_mps2: float = 0.02
    seed: int = 0
    seed_note: str = ""
    platoon_size: int | None = None  # hetero_platoon: vehicles per platoon (None: the module's 48)

    def __post_init__(self):
        where = f"scenario {self.name!r}"
        if not self.name or not isinstance(self.name, str):
            raise ValueError("every scenario needs a non-empty name")
        if self.kind not in KINDS:
            raise ValueError(f"{where}: kind must be one of {list(KINDS)}, got {self.kind!r}")
        if self.order not in ("mixed", "platoon"):
            raise ValueError(f"{where}: order must be 'mixed' or 'platoon', got {self.order!r}")
        if self.start not in ("uniform", "equilibrium"):
            raise ValueError(f"{where}: start must be 'uniform' or 'equilibrium', got {self.start!r}")
        if not 0.0 <= self.av_share < 1.0:
            raise ValueError(f"{where}: av_share must be in [0, 1), got {self.av_share}")
        if self.av_share > 0 and not self.avs:
            raise ValueError(f"{where}: av_share > 0 needs avs (a population or appendix_c:AV1 / appendix_c:AV2)")
        if not 0.0 <= self.perturbation < 1.0:
            raise ValueError(f"{where}: perturbation must be in [0, 1), got {self.perturbation}")
        for name in ("ring_length_m", "duration_s", "cell_dx_m", "cell_dt_s"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{where}: {name} must be > 0, got {getattr(self, name)}")
        if self.kind != "hetero_platoon" and not 2 <= int(self.n_vehicles) <= 2000:
            raise ValueError(f"{where}: n_vehicles must be in [2, 2000], got {self.n_vehicles}")
        if self.warmup_s < 0 or self.duration_s < 2 * self.cell_dt_s:
            raise ValueError(f"{where}: warmup_s must be >= 0 and duration_s hold at least two cell rows")
        lo, hi = self.noise_hv_mps2
        if not 0 <= lo <= hi or self.noise_av_mps2 < 0:
            raise ValueError(f"{where}: noise_hv_mps2 must be (low, high) with 0 <= low <= high, noise_av_mps2 >= 0")

    @classmethod
    def from_dict(cls, d: dict, where: str = "scenario") -> RingScenario:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"{where}: unknown field(s) {unknown}; known: {sorted(known)}")
        d = dict(d)
        if "noise_hv_mps2" in d:
            d["noise_hv_mps2"] = tuple(float(x) for x in d["noise_hv_mps2"])
        return cls(**d)


@dataclass(frozen=True)
class ScenarioSet:
    """The scenarios of the file, its version and the ``quick`` subset (names)."""

    version: int
    scenarios: tuple[RingScenario, ...]
    quick: tuple[str, ...]
    description: str = ""
    path: str = ""
    populations_sha256: dict = field(default_factory=dict)
    sha256: str = ""

    def names(self) -> list[str]:
        return [s.name for s in self.scenarios]

    def select(self, names) -> list[RingScenario]:
        by = {s.name: s for s in self.scenarios}
        missing = [n for n in names if n not in by]
        if missing:
            raise ValueError(f"unknown scenario(s) {missing}; the file {self.path} has {self.names()}")
        return [by[n] for n in names]


def load_scenarios(path=None, *, min_scenarios: int = MIN_SCENARIOS, min_quick: int = MIN_QUICK) -> ScenarioSet:
    """Read and validate a scenario file (default: the committed :data:`SCENARIO_FILE`)."""
    p = Path(path) if path is not None else SCENARIO_FILE
    try:
        text = p.read_text()
        raw = json.loads(text)
    except FileNotFoundError:
        raise FileNotFoundError(f"scenario file {p} not found") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"scenario file {p} is not valid JSON (line {err.lineno}: {err.msg})") from None
    if not isinstance(raw, dict) or not isinstance(raw.get("scenarios"), list):
        raise ValueError(f"scenario file {p}: needs an object with a 'scenarios' list")
    items = [RingScenario.from_dict(d, f"scenario file {p}, scenario {i}") for i, d in enumerate(raw["scenarios"])]
    names = [s.name for s in items]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"scenario file {p}: duplicate scenario names {dup}")
    if len(items) < min_scenarios:
        raise ValueError(f"scenario file {p}: {len(items)} scenarios, at least {min_scenarios} are required")
    if "hetero_platoon_ring" not in names:
        raise ValueError(f"scenario file {p}: the scenario 'hetero_platoon_ring' is required")
    quick = tuple(raw.get("quick", ()))
    bad = [q for q in quick if q not in names]
    if bad:
        raise ValueError(f"scenario file {p}: quick names {bad} are not scenarios")
    if len(quick) < min_quick or "hetero_platoon_ring" not in quick:
        raise ValueError(
            f"scenario file {p}: 'quick' must name at least {min_quick} scenarios incl. hetero_platoon_ring"
        )
    import hashlib

    return ScenarioSet(
        int(raw.get("version", 1)),
        tuple(items),
        quick,
        str(raw.get("description", "")),
        str(p),
        dict(raw.get("populations_sha256", {})),
        hashlib.sha256(text.encode()).hexdigest(),
    )


# ---------------------------------------------------------------------------------------- drivers
@dataclass(frozen=True)
class ScenarioRun:
    """One simulated run: the trajectory table (ring length in ``attrs``), the per-vehicle class
    label (``classes``, by vehicle id 0..N-1: what a user knows, e.g. "HV" or the AV controller),
    the simulation's true parameters (``true_params``, kept for reference only: no model uses
    them) and facts."""

    table: pd.DataFrame
    classes: tuple[str, ...]
    true_params: pd.DataFrame
    facts: dict = field(default_factory=dict)


def _population_rows(source: str, files: dict) -> pd.DataFrame:
    from ..recon.drivers import read_drivers

    name, _, vtype = source.partition(":")
    table = read_drivers(files.get(name, name))
    if "status" in table:
        table = table[table["status"] == "ok"]
    if vtype:
        if "vehicle_type" not in table:
            raise ValueError(f"population {name!r} has no vehicle_type column to select {vtype!r}")
        table = table[table["vehicle_type"] == vtype]
    need = ["tau_s", "beta_per_s", "s0_m", "T_s", "v_free_mps"]
    table = table.dropna(subset=need)
    if len(table) == 0:
        raise ValueError(f"population {source!r} has no usable calibrated drivers (status ok, finite parameters)")
    return table.reset_index(drop=True)


def _draw_drivers(source: str, n: int, rng: np.random.Generator, files: dict) -> tuple[dict, list[str]]:
    """OVM parameters (dict of (n,) arrays) and class labels of ``n`` drivers from ``source``."""
    from ..micro.scenarios import VEHICLE_TYPES

    if source.startswith(APPENDIX_C):
        t = source[len(APPENDIX_C) :]
        if t not in VEHICLE_TYPES:
            raise ValueError(f"unknown Appendix C type {t!r}; known: {sorted(VEHICLE_TYPES)}")
        vt = VEHICLE_TYPES[t]
        vals = (vt.tau_s, vt.beta_per_s, vt.s0_m, vt.time_gap_s, vt.v_free_mps, vt.length_m)
        return {k: np.full(n, float(x)) for k, x in zip(_PARAMS, vals)}, [t] * n
    table = _population_rows(source, files)
    rows = table.iloc[rng.integers(0, len(table), size=n)]

    def get(c):
        return rows[c].to_numpy(float)

    p = {
        "tau_s": np.maximum(get("tau_s"), 0.1),  # the clamps of DriverDistribution.from_drivers_table
        "beta_per_s": get("beta_per_s"),
        "s0_m": get("s0_m"),
        "time_gap_s": np.maximum(get("T_s"), 0.05),
        "v_free_mps": get("v_free_mps"),
        "length_m": np.full(n, 5.0),
    }
    return p, [source] * n


_PARAMS = ("tau_s", "beta_per_s", "s0_m", "time_gap_s", "v_free_mps", "length_m")


def scenario_drivers(sc: RingScenario, files: dict | None = None) -> tuple[OVMParams, list[str], np.ndarray]:
    """The scenario's drivers in driving order: (parameters (N,), class labels, noise std (N,)).

    The same for both runs (drawn from the first stream of ``SeedSequence(sc.seed)``)."""
    files = files or {}
    rng = np.random.default_rng(np.random.SeedSequence(sc.seed).spawn(3)[0])
    n = int(sc.n_vehicles)
    if sc.kind == "synthetic":
        from ..micro.population import DriverDistribution

        drv = DriverDistribution(accel_noise_mps2=sc.noise_hv_mps2).sample((n,), rng)
        return drv.params, ["HV"] * n, np.asarray(drv.accel_noise_mps2, float)
    n_av = int(round(sc.av_share * n))
    hp, hl = _draw_drivers(sc.humans, n - n_av, rng, files)
    if n_av:
        ap, al = _draw_drivers(str(sc.avs), n_av, rng, files)
        al = [f"AV:{x}" for x in al]
    else:
        ap, al = {k: np.zeros(0) for k in _PARAMS}, []
    hl = [f"HV:{x}" for x in hl]
    noise = np.concatenate([rng.uniform(*sc.noise_hv_mps2, size=n - n_av), np.full(n_av, sc.noise_av_mps2)])
    order = np.arange(n)
    if sc.order == "mixed":
        order = rng.permutation(n)
    else:  # one AV platoon at a random place in the ring
        order = np.roll(order, int(rng.integers(0, n)))
    params = {k: np.concatenate([hp[k], ap[k]])[order] for k in _PARAMS}
    labels = [(hl + al)[i] for i in order]
    return OVMParams.of(**params), labels, noise[order]


def initial_state(sc: RingScenario, p: OVMParams, rng: np.random.Generator) -> tuple[RingState, dict]:
    """Gaps and speeds of the module docstring's initial condition (vehicle k follows k + 1)."""
    n = p.shape[0]
    L = float(sc.ring_length_m)
    room = L - float(np.sum(p.length_m))
    if room <= 0:
        raise ValueError(f"scenario {sc.name!r}: {n} vehicles do not fit on {L} m")
    phase = float(rng.uniform(0.0, 2.0 * np.pi))
    factor = 1.0 + sc.perturbation * np.sin(2.0 * np.pi * sc.waves * np.arange(n) / n + phase)
    if sc.start == "uniform":
        base = np.full(n, room / n)
    else:
        _, base = ring_equilibrium(L, p)
    gaps = base * factor
    gaps *= room / float(np.sum(gaps))
    v_star, _ = ring_equilibrium(L, p)
    speeds = np.full(n, float(v_star))
    pos = np.zeros(n)
    pos[1:] = np.cumsum(gaps[:-1] + p.length_m[1:])
    state = RingState(pos[None, :], np.asarray(speeds, float)[None, :], np.zeros((1, n)))
    return state, {"phase_rad": phase, "initial_speed_range_mps": [float(np.min(speeds)), float(np.max(speeds))]}


def simulate_scenario(sc: RingScenario, run: str, *, files: dict | None = None) -> ScenarioRun:
    """Simulate the scenario's ``train`` or ``test`` run (see the module docstring)."""
    if run not in RUNS:
        raise ValueError(f"run must be one of {list(RUNS)}, got {run!r}")
    ss = np.random.SeedSequence(sc.seed).spawn(3)[1 + RUNS.index(run)]
    kids = ss.spawn(2)
    init_rng, noise_seed = np.random.default_rng(kids[0]), int(kids[1].generate_state(1)[0])
    if sc.kind == "hetero_platoon":
        return _hetero_platoon_run(sc, init_rng, noise_seed)
    p, labels, noise = scenario_drivers(sc, files)
    state, facts = initial_state(sc, p, init_rng)
    n = p.shape[0]
    dt = 0.1
    n_steps = round((sc.warmup_s + sc.duration_s) / dt)
    sim = simulate(
        state,
        p.broadcast((1, n)),
        float(sc.ring_length_m),
        dt,
        n_steps,
        record_every=1,
        noise_std_mps2=noise[None, :],
        seed=noise_seed,
        accel_min_mps2=-9.0,
        accel_max_mps2=4.0,
    )
    facts.update({"collided": bool(sim.collided[0]), "min_gap_m": float(sim.min_gap_m[0])})
    if sim.collided[0]:
        facts["first_collision_step"] = int(sim.first_collision_step[0])
    types = ["AV" if lab.startswith("AV") else "HV" for lab in labels]
    table = trajectory_from_simulation(sim, vehicle_types=types)
    table = table[table["time_s"] >= sc.warmup_s - 1e-9].reset_index(drop=True)
    table.attrs["ring_length_m"] = float(sc.ring_length_m)
    true = pd.DataFrame({"vehicle_id": np.arange(n), "class": labels, **{k: getattr(p, k) for k in _PARAMS}})
    v_star, _ = ring_equilibrium(float(sc.ring_length_m), p)
    facts.update(
        {
            "run": run,
            "vehicles": n,
            "density_vpkm": 1000.0 * n / float(sc.ring_length_m),
            "v_star_mps": float(v_star),
            "speed_std_mps_last_60s": _late_speed_std(table),
        }
    )
    return ScenarioRun(table, tuple(labels), true, facts)


def _late_speed_std(table: pd.DataFrame) -> float:
    """Std of all speed samples in the last 60 s (how much wave is left)."""
    return float(table.loc[table["time_s"] >= table["time_s"].max() - 60.0, "speed_mps"].std())


def _hetero_platoon_run(sc: RingScenario, rng: np.random.Generator, noise_seed: int) -> ScenarioRun:
    from .hetero_platoon import HeteroPlatoonConfig, simulate_hetero_platoon

    base = HeteroPlatoonConfig()
    platoons = base.platoons
    if sc.platoon_size is not None:
        platoons = tuple((pattern, int(sc.platoon_size)) for pattern, _ in base.platoons)
    cfg = HeteroPlatoonConfig(
        platoons=platoons,
        ring_length_m=float(sc.ring_length_m),
        duration_s=float(sc.duration_s),
        seed=noise_seed,
        gap_perturbation=float(sc.perturbation),
        perturbation_phase_rad=float(rng.uniform(0.0, 2.0 * np.pi)),
    )
    ring = simulate_hetero_platoon(cfg)
    labels = tuple(str(t) for t in ring.drivers["type"])
    true = ring.drivers.rename(columns={"T_s": "time_gap_s", "type": "class"})
    facts = {
        "vehicles": len(labels),
        "density_vpkm": 1000.0 * len(labels) / cfg.ring_length_m,
        "v_star_mps": ring.v_star_mps,
        "initial_platoon_speeds_mps": list(ring.initial_speeds_mps),
        "long_wave_growth_ring": ring.ring_growth,
        "long_wave_growth_platoons": list(ring.platoon_growth),
        "phase_rad": cfg.perturbation_phase_rad,
        "collided": False,
        "speed_std_mps_last_60s": _late_speed_std(ring.table),
    }
    return ScenarioRun(ring.table, labels, true, facts)
