"""Heterogeneity studies: AV penetration x driver heterogeneity x controller x ring length.

    run_study(StudySpec(task="hetero", av_shares=(0, 0.25, 0.5), policies=("human", "pi_saturation"),
                        episodes=10, human_spreads=(0, 1, 2)), "runs/study")

writes ``study.json``, ``study.md`` and PNGs (:mod:`agents.study_report`); ``gsom-env study`` is
the command line. The whole design is in docs/studies.md; the rules in short:

**Grid.** A point is (policy, AV share s, human spread h, ring length L). The AV count of a
point is ``round(s N)`` of the task's N vehicles, evenly spaced; s = 0 is uncontrolled traffic
(no AV), the same for every policy, so it runs once and is reported under each (``uncontrolled``).
The ``human`` policy is uncontrolled traffic at every share: the AV slots drive as themselves,
i.e. as their drawn human, or as calibrated AVs when an AV population is given. L is a fixed
ring length, or (default, ``lengths=None``) drawn per episode from the task's range.

**Human spread h** (heterogeneity): every range [lo, hi] of the human
:class:`~gsom_env.micro.population.DriverDistribution` (tau, beta, s0, T, V_f and the per-driver
acceleration-noise std) is scaled about its centre c: [c - h (hi - lo) / 2, c + h (hi - lo) / 2]
(the noise range's low end stops at 0). h = 0: every human is the centre driver (homogeneous
parameters and noise std; the noise itself stays); h = 1: the task's own distribution
(``hetero``: the defaults; valid up to h = 2.5, where s0's range reaches 0). A task with
identical humans (sugiyama22, paper600) gets the distribution centred on its humans with the
default distribution's relative widths (e.g. tau +- 1/3) and its own noise. For a calibrated
population (``drivers``) every parameter is scaled about the population's median:
p' = median + h (p - median). A range that would leave the model's domain (tau, T <= 0; beta,
s0, V_f, noise < 0) is refused with the largest valid h.
``human_spreads=(None,)`` (default) keeps the task's humans untouched.

**Populations.** ``drivers`` (a ``gsom-env attributes`` table) resamples the humans from its
usable rows (status ok) of ``vehicle_type`` HV (all rows when the table has no types);
``av_drivers`` gives the AV slots their own calibrated OVM parameters (its AV rows when it has
typed rows of both kinds, else all usable rows), used while they drive as themselves (the
warm-up, and the ``human`` policy: e.g. OpenACC ACC-on followers at share s). One table can be
both (``drivers=T, av_drivers=T``: ACC-off humans, ACC-on AVs). The selected rows travel inside
the job (not as a path), so a Ray worker on another machine draws from the same population.

**Seeds.** Every point runs the protocol's public development seeds ``DEV_SEEDS[:episodes]``
(100, 101, ...; the test seeds stay for the leaderboard): episode (point, seed) is the episode a
single env reset with that seed runs, so points are compared on common random numbers (same
ring-length draws, same uniform draws behind the drivers), and any batching of the episodes,
local or on Ray, gives the same numbers. The protocol's failsafe is on (``FORCED_CONFIG``).

**Execution.** A job is every episode sharing one env config and policy: (policy, spread)
with all its shares, lengths and seeds, run in ONE batched :class:`RingCore` (the AV count and
ring length are reset options per env; the policy is called once per step for the batch). The
local backend runs the jobs one after another; the Ray backend splits each job by share and
maps the pieces over the cluster (:func:`agents.ray_backend.map_jobs`). A collided episode's
result is taken at its collision and its env replays the same seed (its warm-up is known to be
feasible) until the batch ends.

**Metrics per episode** (:data:`METRICS`; the protocol's where the names agree): mean speed,
speed std, throughput, FD spread, wave std, omega mean (over the episode's cells) and omega
spread, reconstruction error E_FD, collision, minimum gap, the protocol score, the uniform-flow speed, and the wave
growth (string stability) three ways: ``linear_growth_s2``, the low-frequency growth coefficient
of the drawn ring (:func:`gsom_env.micro.ovm.ring_low_frequency_growth` summed over the
OVM-driven vehicles at the ring's uniform-flow gaps; > 0: the ring's humans amplify long waves;
None when one of them sits on a flat branch of V_opt and damps every long wave),
``unstable_share`` (share of the OVM-driven vehicles whose own string-stability margin is > 0
there) and ``wave_growth_per_s``, the measured one (least-squares slope of ln(wave amplitude)
over the episode's cell rows, amplitude = std of the row's cell speeds, floored at 0.01 m/s;
> 0: waves grew). Per point: mean and 95 % interval t_{0.975, n-1} s / sqrt(n) over the
episodes where the value is finite (``n``), as the protocol aggregates.
"""

from __future__ import annotations

import hashlib
import io
import math
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from gsom_env.errors import GsomError

from .protocol import DEV_SEEDS, FORCED_CONFIG, PROTOCOL_VERSION, episode_score

__all__ = [
    "StudySpec",
    "Population",
    "Job",
    "METRICS",
    "STUDY_VERSION",
    "make_spec",
    "spread_ranges",
    "scale_table",
    "select_population",
    "plan_jobs",
    "split_job",
    "run_job",
    "wave_growth",
    "linear_stability",
    "interval",
    "assemble",
    "run_study",
    "UNCONTROLLED",
]

STUDY_VERSION = "gsom_env-study-v1"
UNCONTROLLED = "human"  # the controller that is uncontrolled traffic (agents.controllers.HumanBaseline)
METRICS = (
    "mean_speed_mps",
    "speed_std_mps",
    "throughput_vph",
    "fd_spread_vph",
    "omega_mean",
    "omega_spread",
    "recon_error",
    "wave_std_mps",
    "linear_growth_s2",
    "unstable_share",
    "wave_growth_per_s",
    "collision",
    "min_gap_m",
    "score",
    "equilibrium_speed_mps",
)
SPREAD_KEYS = ("tau_s", "beta_per_s", "s0_m", "time_gap_s", "v_free_mps", "accel_noise_mps2")
TABLE_KEYS = ("tau_s", "beta_per_s", "s0_m", "T_s", "v_free_mps")
_POSITIVE = ("tau_s", "time_gap_s", "T_s")  # the rest must stay >= 0
# relative half-widths (half-range / centre) of the default DriverDistribution, for tasks with identical humans
_DEFAULT_REL = {
    "tau_s": 0.4 / 1.2,
    "beta_per_s": 0.2 / 0.8,
    "s0_m": 2.0 / 5.0,
    "time_gap_s": 0.25 / 0.75,
    "v_free_mps": 5.0 / 20.0,
}
WAVE_FLOOR_MPS = 0.01


# ------------------------------------------------------------------------------------------ spec
@dataclass(frozen=True)
class Population:
    """A calibrated drivers table, carried by content: ``csv`` holds the selected (and scaled) rows."""

    source: str
    role: str  # "HV" (humans) or "AV" (the AV slots' own parameters)
    rows: int
    csv: str
    sha: str

    def describe(self) -> dict:
        return {"source": self.source, "role": self.role, "rows": self.rows, "sha256": self.sha}


@dataclass(frozen=True)
class StudySpec:
    """The grid (module doc). ``config``: env overrides for every point (e.g. a shorter episode)."""

    task: str
    av_shares: tuple
    policies: tuple
    episodes: int
    human_spreads: tuple = (None,)
    lengths: tuple | None = None
    drivers: str | None = None
    av_drivers: str | None = None
    config: dict = field(default_factory=dict)


def make_spec(
    task, av_shares, policies, episodes, *, human_spreads=None, lengths=None, drivers=None, av_drivers=None, config=None
) -> StudySpec:
    """A checked :class:`StudySpec` (every value validated, duplicates refused)."""
    from gsom_env.envs.config import TASKS, make_env_config
    from gsom_env.validate import integer, number

    from .policies import policy_kind

    if task not in TASKS:
        raise GsomError(f"unknown task {task!r}; valid tasks: {', '.join(TASKS)}")
    shares = tuple(number(s, "--av-share value", lo=0.0, hi=1.0) for s in _nonempty(av_shares, "--av-share"))
    spreads = (
        (None,)
        if human_spreads is None
        else tuple(
            number(h, "--human-spread value", lo=0.0, hi=100.0) for h in _nonempty(human_spreads, "--human-spread")
        )
    )
    pols = tuple(str(p).strip() for p in _nonempty(policies, "--policy"))
    for p in pols:
        policy_kind(p)  # a clear error for an unknown policy
    n = integer(episodes, "--episodes", lo=1, hi=len(DEV_SEEDS))
    lens = (
        None
        if lengths is None
        else tuple(number(L, "--lengths value", lo=0.0, lo_open=True, hi=1e6) for L in _nonempty(lengths, "--lengths"))
    )
    for name, values in (
        ("--av-share", shares),
        ("--human-spread", spreads),
        ("--policy", pols),
        ("--lengths", lens or ()),
    ):
        if len(set(values)) != len(values):
            raise GsomError(f"{name} lists a value twice: {list(values)}")
    cfg = dict(config or {})
    clash = sorted(
        set(cfg)
        & {"num_avs", "av_share", "human_distribution", "drivers_csv", "av_drivers_csv", "av_policy", "ring_length_m"}
    )
    if clash:
        raise GsomError(
            f"--config keys {clash} are set by the study's own flags (--av-share, --human-spread, "
            "--drivers, --av-drivers, --lengths, --policy)"
        )
    base = make_env_config(cfg, task)
    N = base.num_vehicles
    for s in shares:
        if s > 0 and round(s * N) < 1:
            raise GsomError(
                f"--av-share {s:g} gives no AV among {N} vehicles (round(s N) = 0); use a share of at "
                f"least {1 / (2 * N):.3f}, or 0 for uncontrolled traffic"
            )
    for p in (drivers, av_drivers):
        if p is not None and not Path(p).is_file():
            raise GsomError(f"drivers table {p} not found; give the drivers.csv written by `gsom-env attributes`")
    return StudySpec(
        task,
        shares,
        pols,
        n,
        spreads,
        lens,
        None if drivers is None else str(drivers),
        None if av_drivers is None else str(av_drivers),
        cfg,
    )


def _nonempty(values, name) -> list:
    vals = list(values)
    if not vals:
        raise GsomError(f"{name} needs at least one value")
    return vals


# ---------------------------------------------------------------------------------- populations
def spread_ranges(base, h: float) -> dict:
    """The ranges of ``base`` (a DriverDistribution) scaled by ``h`` about their centres (module doc)."""
    out = {}
    for name in SPREAD_KEYS:
        lo, hi = (float(v) for v in getattr(base, name))
        c, w = (lo + hi) / 2.0, h * (hi - lo) / 2.0
        new = (max(c - w, 0.0) if name == "accel_noise_mps2" else c - w, c + w)
        bad = new[0] <= 0 if name in _POSITIVE else new[0] < 0
        if bad:
            limit = c / ((hi - lo) / 2.0)
            raise GsomError(
                f"--human-spread {h:g} stretches {name} [{lo:g}, {hi:g}] to [{new[0]:.3g}, {new[1]:.3g}], "
                f"outside the model's domain; the largest valid spread here is "
                f"{'below ' if name in _POSITIVE else ''}{limit:.3g}"
            )
        out[name] = [new[0], new[1]]
    out["length_m"] = [float(v) for v in base.length_m]
    return out


def base_distribution(cfg):
    """The human distribution that spread 1 means for this env config (module doc)."""
    from gsom_env.micro.population import DriverDistribution

    hd = cfg.human_distribution
    if hd == "default":
        return DriverDistribution()
    if isinstance(hd, dict):
        return DriverDistribution(**{k: tuple(v) for k, v in hd.items()})
    h, noise = cfg.human, float(cfg.human_accel_noise_mps2)
    ranges = {k: (h[k] * (1 - r), h[k] * (1 + r)) for k, r in _DEFAULT_REL.items()}
    L = float(cfg.vehicle_length_m)
    return DriverDistribution(**ranges, length_m=(L, L), accel_noise_mps2=(noise, noise))


def select_population(df, role: str):
    """The usable rows (status ok, finite parameters) a role draws from (module doc)."""
    d = df[df["status"] == "ok"] if "status" in df else df
    d = d.dropna(subset=list(TABLE_KEYS))
    if "vehicle_type" in d and d["vehicle_type"].notna().any():
        typed = d[d["vehicle_type"] == role]
        if role == "HV" or (typed.shape[0] and (d["vehicle_type"] != role).any()):
            d = typed
    return d.reset_index(drop=True)


def scale_table(df, h: float):
    """Every OVM parameter scaled about the population median: p' = median + h (p - median)."""
    out = df.copy()
    for c in TABLE_KEYS:
        x = out[c].to_numpy(float)
        med = float(np.median(x))
        y = med + h * (x - med)
        if (y <= 0).any() if c in _POSITIVE else (y < 0).any():
            raise GsomError(
                f"--human-spread {h:g} moves calibrated {c} values outside the model's domain "
                f"(min {y.min():.3g}); use a spread <= 1 with --drivers"
            )
        out[c] = y
    return out


def make_population(path: str, role: str, h: float | None = None) -> Population:
    from gsom_env.recon.drivers import read_drivers

    d = select_population(read_drivers(path), role)
    if len(d) == 0:
        kind = "human (HV)" if role == "HV" else "AV"
        raise GsomError(f"drivers table {path} has no usable {kind} rows (status ok, finite OVM parameters)")
    if h is not None:
        d = scale_table(d, h)
    d = d.assign(vehicle_type=role if role == "HV" else "AV", status="ok")
    cols = ["vehicle_id", "vehicle_type", *TABLE_KEYS, "status"]
    buf = io.StringIO()
    d[cols].to_csv(buf, index=False, float_format="%.17g")
    text = buf.getvalue()
    return Population(str(path), role, len(d), text, hashlib.sha256(text.encode()).hexdigest())


def materialise(pop: Population) -> str:
    """The population as a file on this machine (content-addressed, written atomically, reused)."""
    from gsom_env.fileio import write_text_atomic

    folder = Path(tempfile.gettempdir()) / "gsom_env_populations"
    path = folder / f"{pop.sha[:24]}.csv"
    if not path.exists() or hashlib.sha256(path.read_bytes()).hexdigest() != pop.sha:
        write_text_atomic(path, pop.csv)
    return str(path)


# ------------------------------------------------------------------------------------------ plan
@dataclass(frozen=True)
class Job:
    """Episodes sharing one env config and policy: ``episodes`` are (share, num_avs, length, seed)."""

    task: str
    runner: str  # the policy spec that drives the AVs ("human" = uncontrolled traffic)
    spread: float | None
    config: dict  # env overrides (population files are added on the worker)
    humans: Population | None
    avs: Population | None
    episodes: tuple
    scatter_seeds: tuple


def _runner(policy: str, share: float) -> str:
    return UNCONTROLLED if share == 0 else policy


def plan_jobs(spec: StudySpec, *, scatter_episodes: int = 2) -> list[Job]:
    """One :class:`Job` per (runner, spread) holding all its (share, length, seed) episodes."""
    from gsom_env.envs.config import make_env_config

    from .policies import policy_interface

    base = make_env_config(spec.config, spec.task)
    N = base.num_vehicles
    seeds = DEV_SEEDS[: spec.episodes]
    lengths = spec.lengths or (None,)
    lo_share = min((s for s in spec.av_shares if s > 0), default=0.0)
    hi_share = max(spec.av_shares)
    longest = max([L for L in lengths if L is not None] + [base.ring_range[1], base.max_ring_length])
    avs = make_population(spec.av_drivers, "AV") if spec.av_drivers else None
    jobs = []
    runners: dict = {}
    for p in spec.policies:
        for s in spec.av_shares:
            runners.setdefault(_runner(p, s), set()).add(s)
    for runner, shares in runners.items():
        face = {k: v for k, v in policy_interface(runner, spec.task).items() if k not in ("num_avs", "av_share")}
        trained_share = policy_interface(runner, spec.task).get("av_share")
        slot_share = [lo_share, hi_share] if trained_share is None else [float(x) for x in trained_share]
        if trained_share is not None and round(max(shares) * N) > round(slot_share[1] * N):
            raise GsomError(
                f"{runner} drives at most {round(slot_share[1] * N)} AVs (trained with av_share "
                f"{trained_share}); the grid asks for {round(max(shares) * N)}"
            )
        for h in spec.human_spreads:
            over = {**face, **spec.config, **FORCED_CONFIG}
            over.setdefault("gap_scale_m", base.gap_scale)  # the task's observation scaling at every length
            over.update(
                {
                    "av_share": slot_share,
                    "num_avs": None,
                    "max_ring_length_m": longest,
                    "av_policy": "human" if runner == UNCONTROLLED else "external",
                }
            )
            humans = None
            if spec.drivers:
                humans = make_population(spec.drivers, "HV", h)
            elif h is not None:
                over["human_distribution"] = spread_ranges(base_distribution(base), h)
            eps = tuple((s, int(round(s * N)), L, int(seed)) for s in sorted(shares) for L in lengths for seed in seeds)
            jobs.append(
                Job(spec.task, runner, h, over, humans, avs, eps, tuple(int(x) for x in seeds[:scatter_episodes]))
            )
    return jobs


def split_job(job: Job) -> list[Job]:
    """The job cut into one piece per AV share (the unit of the Ray backend)."""
    shares = sorted({e[0] for e in job.episodes})
    return [replace(job, episodes=tuple(e for e in job.episodes if e[0] == s)) for s in shares]


# ------------------------------------------------------------------------------------------- run
def run_job(job: Job) -> dict:
    """Run every episode of ``job`` in one batched core; return its records, scatters and code hash."""
    from gsom_env.envs.config import make_env_config
    from gsom_env.envs.core import RingCore

    from .leaderboard import code_hash
    from .policies import load_policy

    over = dict(job.config)
    if job.humans is not None:
        over["drivers_csv"] = materialise(job.humans)
    if job.avs is not None:
        over["av_drivers_csv"] = materialise(job.avs)
    cfg = make_env_config(over, job.task)
    E = len(job.episodes)
    probe = RingCore(1, cfg)
    policy = load_policy(job.runner, cfg.as_dict(), probe.obs_dim, probe.slots, task=job.task)
    extra = {k: v for k, v in (getattr(policy, "env_overrides", {}) or {}).items() if over.get(k) != v}
    if extra:
        cfg = make_env_config({**over, **extra}, job.task)
    core = RingCore(E, cfg)
    seeds = [e[3] for e in job.episodes]
    options = [{"num_avs": e[1], **({} if e[2] is None else {"ring_length_m": float(e[2])})} for e in job.episodes]
    try:
        _reset(core, range(E), seeds, options)
    except GsomError as err:
        raise GsomError(f"study point (policy {job.runner}, human spread {job.spread}): {err}") from None
    policy.reset()
    ends = _simulate(core, policy, seeds, options)
    records = []
    scatter: dict[str, list[np.ndarray]] = {}
    for e, (share, a, L, seed) in enumerate(job.episodes):
        summary, extra_metrics, pts = ends[e]
        records.append(_record(summary, extra_metrics, share, a, L, seed, job))
        if seed in job.scatter_seeds:
            scatter.setdefault(_scatter_key(share, L), []).append(pts)
    return {"records": records, "scatter": {k: np.concatenate(v) for k, v in scatter.items()}, "code": code_hash()}


def _scatter_key(share, L) -> str:
    return f"{share!r}|{'drawn' if L is None else repr(float(L))}"


def _reset(core, ids, seeds, options) -> None:
    ids = list(ids)
    core.seed_each([seeds[i] for i in ids], env_ids=ids)
    groups: dict = {}
    for i in ids:
        groups.setdefault(tuple(sorted(options[i].items())), []).append(i)
    for key, members in groups.items():
        core.reset(members, dict(key))


def _simulate(core, policy, seeds, options) -> list:
    """Step the batch to the end; each env's (summary, extra metrics, FD scatter) at its first end."""
    E = core.E
    cfg = core.config
    done = np.zeros(E, dtype=bool)
    ends: list = [None] * E
    for _ in range(-(-cfg.control_steps // cfg.action_repeat)):
        actions = np.asarray(policy(core.obs), dtype=np.float64).reshape(E, core.slots)
        core.step(np.where(done[:, None], 0.0, actions))
        ended = core.terminated | core.truncated
        for e in np.flatnonzero(ended & ~done):
            ends[e] = _episode_end(core, int(e))
        done |= ended
        if done.all():
            break
        if ended.any():  # a collided env replays its own seed (a feasible warm-up); its actions are ignored
            _reset(core, np.flatnonzero(ended), seeds, options)
    return ends


def _episode_end(core, e: int) -> tuple:
    params = core.driver_params(e)
    ovm = np.ones(core.N, dtype=bool)
    if core.external:
        ovm[core.av_indices(e)] = False
    L = float(core.ring.ring_length_m[e])
    growth, unstable = linear_stability(params, L, ovm)
    pts = core.fd_scatter(e).copy()
    extra = {
        "omega_mean": float(pts[:, 3].mean()) if len(pts) else None,
        "linear_growth_s2": growth,
        "unstable_share": unstable,
        "wave_growth_per_s": wave_growth(core.speed_history(e), float(core.config.cell_dt_s)),
    }
    return core.episode_summary(e), extra, pts


def _record(s: dict, extra: dict, share, a, L, seed, job: Job) -> dict:
    rec = {
        "seed": int(seed),
        "av_share": float(share),
        "num_avs": int(a),
        "human_spread": job.spread,
        "ring_length_m": s["ring_length_m"],
        "length_drawn": L is None,
        "runner": job.runner,
        "steps": s["steps"],
        "collision": float(s["collision"]),
        "score": episode_score(s["mean_speed_mps"], s["speed_std_mps"], s["equilibrium_speed_mps"]),
    }
    for k in (
        "mean_speed_mps",
        "speed_std_mps",
        "throughput_vph",
        "fd_spread_vph",
        "omega_spread",
        "recon_error",
        "wave_std_mps",
        "min_gap_m",
        "equilibrium_speed_mps",
    ):
        rec[k] = s[k]
    rec.update(extra)
    return rec


# -------------------------------------------------------------------------------- pure measures
def wave_growth(history: np.ndarray, row_s: float) -> float | None:
    """Slope (1/s) of ln(max(std of the row's cell speeds, 0.01 m/s)) over the rows (None: < 2 rows).

    >>> t = np.arange(6)[:, None] * 5.0
    >>> h = 10 + np.exp(0.02 * t) * np.sin(np.arange(8))[None, :]   # amplitude grows as exp(0.02 t)
    >>> round(wave_growth(h, 5.0), 6)
    0.02
    """
    h = np.asarray(history, dtype=np.float64)
    ok = np.isfinite(h)
    counts = ok.sum(axis=1)
    rows = np.flatnonzero(counts >= 2)
    if rows.size < 2:
        return None
    amp = np.array([h[r][ok[r]].std() for r in rows])
    y = np.log(np.maximum(amp, WAVE_FLOOR_MPS))
    t = rows * float(row_s)
    t = t - t.mean()
    return float((t * (y - y.mean())).sum() / (t * t).sum())


def linear_stability(params, ring_length_m: float, ovm_mask) -> tuple:
    """(low-frequency growth coefficient summed over the OVM-driven vehicles (s^2), or None when
    one of them damps every long wave; share of them that are string-unstable) at the ring's
    uniform flow (:func:`gsom_env.micro.ovm.ring_equilibrium`)."""
    from gsom_env.micro.ovm import ring_equilibrium, ring_low_frequency_growth, string_stability_margin

    mask = np.asarray(ovm_mask, dtype=bool)
    if not mask.any():
        return None, None
    _, gaps = ring_equilibrium(ring_length_m, params)
    sub = params.take(mask)
    g = gaps[mask]
    with np.errstate(all="ignore"):
        growth = float(ring_low_frequency_growth(g, sub))
    unstable = float((string_stability_margin(g, sub) > 0).mean())
    return (growth if math.isfinite(growth) else None), unstable


def interval(values) -> dict:
    """Mean, 95 % half-width t_{0.975, n-1} s / sqrt(n) (0 for one value) and n over the finite values."""
    from scipy.stats import t as student_t

    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return {"mean": None, "ci95": None, "n": 0}
    half = float(student_t.ppf(0.975, v.size - 1) * v.std(ddof=1) / np.sqrt(v.size)) if v.size > 1 else 0.0
    return {"mean": float(v.mean()), "ci95": half, "n": int(v.size)}


# -------------------------------------------------------------------------------------- assemble
def assemble(spec: StudySpec, records: list[dict]) -> list[dict]:
    """The grid points in order (policy, spread, share, length), each with its episodes and intervals."""
    index: dict = {}
    for r in records:
        L = None if r["length_drawn"] else float(r["ring_length_m"])
        index.setdefault((r["runner"], r["human_spread"], r["av_share"], L), []).append(r)
    points = []
    for p in spec.policies:
        for h in spec.human_spreads:
            for s in spec.av_shares:
                for L in spec.lengths or (None,):
                    eps = sorted(
                        index.get((_runner(p, s), h, float(s), None if L is None else float(L)), []),
                        key=lambda r: r["seed"],
                    )
                    if len(eps) != spec.episodes:
                        raise GsomError(
                            f"internal: point ({p}, spread {h}, share {s}, length {L}) has {len(eps)} "
                            f"episodes, expected {spec.episodes}"
                        )
                    points.append(
                        {
                            "policy": p,
                            "av_share": float(s),
                            "num_avs": eps[0]["num_avs"],
                            "human_spread": h,
                            "ring_length_m": None if L is None else float(L),
                            "uncontrolled": _runner(p, s) == UNCONTROLLED,
                            "metrics": {m: interval([e.get(m) for e in eps]) for m in METRICS},
                            "episodes": eps,
                        }
                    )
    return points


def run_study(
    spec: StudySpec,
    out_dir,
    *,
    backend: str = "local",
    address: str | None = None,
    progress: bool = True,
    force: bool = False,
    num_cpus: int | None = None,
) -> dict:
    """Run the grid on ``backend`` ('local' or 'ray'); write study.json, study.md and PNGs in ``out_dir``."""
    from tqdm.auto import tqdm

    from .evaluate import code_version
    from .leaderboard import code_hash
    from .study_report import check_out, write_study

    out = Path(out_dir)
    check_out(out, force)
    if backend not in ("local", "ray"):
        raise GsomError(f"unknown backend {backend!r}; use 'local' or 'ray'")
    t0 = time.perf_counter()
    jobs = plan_jobs(spec)
    total = sum(len(j.episodes) for j in jobs)
    bar = tqdm(total=total, desc=f"study {spec.task} ({backend})", unit="episode", disable=not progress)
    if backend == "local":
        results = []
        for j in jobs:
            results.append(run_job(j))
            bar.update(len(j.episodes))
        tasks = len(jobs)
    else:
        from .ray_backend import map_jobs

        pieces = [p for j in jobs for p in split_job(j)]
        results = map_jobs(
            run_job,
            [(p,) for p in pieces],
            address=address,
            num_cpus=num_cpus,
            on_result=lambda i, r: bar.update(len(pieces[i].episodes)),
        )
        tasks = len(pieces)
    bar.close()
    here = code_hash()
    other = sorted({r["code"] for r in results} - {here})
    if other:
        raise GsomError(
            f"the Ray workers run other gsom_env sources (code hash {other[0]}, here {here}): install the "
            "same checkout on every node (docs/studies.md)"
        )
    records = [rec for r in results for rec in r["records"]]
    scatter: dict = {}
    for j, r in zip(jobs if backend == "local" else pieces, results):
        for k, pts in r["scatter"].items():
            scatter[(j.runner, j.spread, k)] = pts
    points = assemble(spec, records)
    result = {
        "study_version": STUDY_VERSION,
        "protocol_version": PROTOCOL_VERSION,
        "task": spec.task,
        "grid": {
            "av_share": list(spec.av_shares),
            "human_spread": list(spec.human_spreads),
            "policies": list(spec.policies),
            "lengths": "drawn" if spec.lengths is None else list(spec.lengths),
            "episodes": spec.episodes,
        },
        "seeds": list(DEV_SEEDS[: spec.episodes]),
        "seed_rule": "every point runs the protocol's development seeds DEV_SEEDS[:episodes] (common random "
        "numbers); an episode with seed s is a single env reset with seed s",
        "populations": {
            "humans": None if spec.drivers is None else make_population(spec.drivers, "HV").describe(),
            "avs": None if spec.av_drivers is None else make_population(spec.av_drivers, "AV").describe(),
        },
        "config": spec.config,
        "points": points,
        "run": {
            "backend": backend,
            "address": address,
            "jobs": len(jobs),
            "tasks": tasks,
            "episodes": total,
            "wall_s": round(time.perf_counter() - t0, 2),
            "code_version": code_version(),
            "code_hash": here,
        },
    }
    write_study(out, result, scatter)
    return result
