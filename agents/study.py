"""Heterogeneity studies: AV penetration x driver heterogeneity x controller x ring length.

    run_study(make_spec("hetero", (0, 0.25, 0.5), ("human", "pi_saturation"), 10, human_spreads=(0, 1, 2)),
              "runs/study")

writes ``study.json``, ``study.md`` and PNGs (:mod:`agents.study_report`); ``gsom-env study`` is
the command line. The whole design is in docs/studies.md; the rules in short:

**Grid.** A point is (policy, AV share s, human spread h, ring length L). The AV count of a
point is ``round(s N)`` of the task's N vehicles, evenly spaced; s = 0 is uncontrolled traffic
(no AV), the same for every policy, so it runs once and is reported under each (``uncontrolled``).
The ``human`` policy is uncontrolled traffic at every share: the AV slots drive as themselves,
i.e. as their drawn human, or as calibrated AVs when an AV population is given. L is a fixed
ring length, or drawn per episode from the task's range.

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

**Populations.** ``drivers`` (a ``gsom-env attributes`` table, or the name of a shipped
population, resolved by :func:`gsom_env.recon.drivers.read_drivers`) resamples the humans from its
usable rows (status ok) of ``vehicle_type`` HV (all rows when the table has no types);
``av_drivers`` gives the AV slots their own calibrated OVM parameters (its AV rows when it has
typed rows of both kinds, else all usable rows), used while they drive as themselves (the
warm-up, and the ``human`` policy: e.g. OpenACC ACC-on followers at share s). One table can be
both (``drivers=T, av_drivers=T``: ACC-off humans, ACC-on AVs). The selected rows travel inside
the job (not as a path), so a Ray worker on another machine draws from the same population.

**Ring lengths.** Each listed length is a grid axis and is reported on its own (default: the
protocol's in-range lengths of the task); ``lengths="drawn"`` draws each episode's length from the
task's range instead (then every interval includes the length variance).

**Seeds: common random numbers.** Every point runs the same public development seeds
``DEV_SEEDS[:episodes]`` (100, 101, ...; the test seeds stay for the leaderboard): episode
(point, seed) is the episode a single env reset with that seed runs. Its ring-length draw, its
drivers, their initial offsets and their acceleration noise come from the seed's own streams
(:mod:`gsom_env.envs.seeding`), so they are the same under every policy of the grid cell and only
the AV controller differs; any batching of the episodes, local or on Ray, gives the same numbers.
The protocol's failsafe is on (``FORCED_CONFIG``).

**Paired differences** (:func:`paired_differences`): per policy other than the reference
(``reference``, default the first policy), grid cell (spread, share) and ring length, and per
metric: d_i = m_i(policy) - m_i(reference) on each seed i where both are finite, ``diff`` = mean
d_i and ``ci95`` = t_{0.975, n-1} s_d / sqrt(n) (None below two pairs). With ``pool_lengths``
also ``ring_length_m = "pooled"``: per seed, d averaged over the lengths (equal weights), then the
same interval over the seeds (the length effect cancels within a seed).

**Target width** (``target_ci95``): the study runs the first ``episodes`` seeds, then
``batch_episodes`` new seeds per round, until every paired difference of ``target_metric`` has
ci95 <= the target (``stopping.stopped = "target_reached"``) or ``max_episodes`` seeds have run
(``"max_episodes"``). The intervals are computed as for a fixed n (stopping on the observed width,
not on the estimate).

**Refused draws.** A draw the env refuses to start (the drivers' jam gaps and lengths exceed the
ring, or the warm-up collides: e.g. ``ngsim_i80`` drivers on a 230 m ring of 22) is kept as a
record with ``refused`` (the env's reason) and every metric None: it counts in no interval (``n``
is the started episodes; a point's ``refused`` counts the others). Feasibility depends only on the
seed's traffic, so under CRN a draw is refused under every policy and pairs stay aligned.

**Execution.** A job is every episode sharing one env config and policy: (policy, spread)
with all its shares, lengths and seeds, run in ONE batched :class:`RingCore` (the AV count and
ring length are reset options per env; the policy is called once per step for the batch), once per
round of seeds. The local backend runs the jobs one after another; the Ray backend splits each job by share and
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
import re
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
    "paired_interval",
    "paired_differences",
    "target_status",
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
FIRST_EPISODES = 5  # the first batch of a --target-ci95 study (and the default --batch-episodes)
MAX_EPISODES = 50  # the default --max-episodes of a --target-ci95 study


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
    reference: str | None = None  # the policy every paired difference is taken against (make_spec: the first)
    pool_lengths: bool = False  # also pool the paired differences over the ring lengths
    target_ci95: float | None = None  # add episodes until every paired ci95 of target_metric is <= this
    target_metric: str = "score"
    max_episodes: int | None = None
    batch_episodes: int | None = None


def make_spec(
    task,
    av_shares,
    policies,
    episodes=None,
    *,
    human_spreads=None,
    lengths=None,
    drivers=None,
    av_drivers=None,
    config=None,
    reference=None,
    pool_lengths=False,
    target_ci95=None,
    target_metric="score",
    max_episodes=None,
    batch_episodes=None,
) -> StudySpec:
    """A checked :class:`StudySpec` (every value validated, duplicates refused).

    ``lengths``: a list of ring lengths (m); None (default): the protocol's in-range lengths of the
    task (:data:`agents.protocol.LENGTHS`); ``"drawn"``: each episode draws its length from the
    task's range. ``episodes``: episodes per point, or with ``target_ci95`` the first batch
    (default :data:`FIRST_EPISODES`); ``batch_episodes`` (default: the first batch) seeds are added
    per round until the target or ``max_episodes`` (default :data:`MAX_EPISODES`) is reached.
    ``drivers`` / ``av_drivers``: a drivers table path or a shipped population name, passed as
    given to :func:`gsom_env.recon.drivers.read_drivers` (read here, so a bad one fails at once)."""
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
    if isinstance(lengths, str):
        if lengths != "drawn":
            raise GsomError(f"--lengths {lengths!r}: give ring lengths in m (e.g. 230,260) or 'drawn'")
        lens = None
    else:
        from .protocol import LENGTHS

        raw = LENGTHS[task]["in_range"] if lengths is None else _nonempty(lengths, "--lengths")
        lens = tuple(number(L, "--lengths value", lo=0.0, lo_open=True, hi=1e6) for L in raw)
    for name, values in (
        ("--av-share", shares),
        ("--human-spread", spreads),
        ("--policy", pols),
        ("--lengths", lens or ()),
    ):
        if len(set(values)) != len(values):
            raise GsomError(f"{name} lists a value twice: {list(values)}")
    ref = pols[0] if reference is None else str(reference).strip()
    if ref not in pols:
        raise GsomError(f"--reference {ref!r} is not one of the study's policies {list(pols)}; add it to --policy")
    if pool_lengths and lens is None:
        raise GsomError("--pool-lengths needs fixed --lengths: drawn lengths are pooled by construction")
    if target_metric not in METRICS:
        raise GsomError(f"--target-metric {target_metric!r} is not a study metric; valid: {', '.join(METRICS)}")
    if target_ci95 is None:
        if episodes is None:
            raise GsomError("give --episodes N (episodes per grid point) or --target-ci95 W (a target interval width)")
        for flag, v in (("--max-episodes", max_episodes), ("--batch-episodes", batch_episodes)):
            if v is not None:
                raise GsomError(f"{flag} is for --target-ci95 (a fixed --episodes runs exactly that many)")
        n = integer(episodes, "--episodes", lo=1, hi=len(DEV_SEEDS))
        cap = batch = None
    else:
        target_ci95 = number(target_ci95, "--target-ci95", lo=0.0, lo_open=True, hi=1e12)
        if len(pols) < 2:
            raise GsomError(
                "--target-ci95 needs at least two policies: it is the width of the paired differences against "
                "--reference"
            )
        cap = integer(MAX_EPISODES if max_episodes is None else max_episodes, "--max-episodes", lo=2, hi=len(DEV_SEEDS))
        n = integer(min(FIRST_EPISODES, cap) if episodes is None else episodes, "--episodes", lo=2, hi=cap)
        batch = integer(n if batch_episodes is None else batch_episodes, "--batch-episodes", lo=1, hi=len(DEV_SEEDS))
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
    for p, role in ((drivers, "HV"), (av_drivers, "AV")):
        if p is not None:
            make_population(str(p), role)  # a path or a shipped name, read now: a bad one fails before any run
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
        ref,
        bool(pool_lengths),
        target_ci95,
        target_metric,
        cap,
        batch,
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


def plan_jobs(spec: StudySpec, *, seeds=None, scatter_episodes: int = 2) -> list[Job]:
    """One :class:`Job` per (runner, spread) holding all its (share, length, seed) episodes.

    ``seeds`` (default ``DEV_SEEDS[:spec.episodes]``): the episode seeds of this round; every
    (runner, spread, share, length) gets all of them (common random numbers). The FD scatter is
    kept for the seeds among the first ``scatter_episodes`` development seeds."""
    from gsom_env.envs.config import make_env_config

    from .policies import policy_interface

    base = make_env_config(spec.config, spec.task)
    N = base.num_vehicles
    seeds = tuple(int(x) for x in (DEV_SEEDS[: spec.episodes] if seeds is None else seeds))
    scatter_seeds = tuple(x for x in seeds if x in DEV_SEEDS[:scatter_episodes])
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
            jobs.append(Job(spec.task, runner, h, over, humans, avs, eps, scatter_seeds))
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
    probe = RingCore(1, cfg)
    policy = load_policy(job.runner, cfg.as_dict(), probe.obs_dim, probe.slots, task=job.task)
    extra = {k: v for k, v in (getattr(policy, "env_overrides", {}) or {}).items() if over.get(k) != v}
    if extra:
        cfg = make_env_config({**over, **extra}, job.task)
    seeds = [e[3] for e in job.episodes]
    options = [{"num_avs": e[1], **({} if e[2] is None else {"ring_length_m": float(e[2])})} for e in job.episodes]
    core, ok, refused = _start(lambda n: RingCore(n, cfg), seeds, options, job)
    ends: dict = {}
    if ok:
        policy.reset()
        ends = dict(zip(ok, _simulate(core, policy, [seeds[i] for i in ok], [options[i] for i in ok])))
    records = []
    scatter: dict[str, list[np.ndarray]] = {}
    for e, (share, a, L, seed) in enumerate(job.episodes):
        if e in refused:
            records.append(_refused_record(refused[e], share, a, L, seed, job))
            continue
        summary, extra_metrics, pts = ends[e]
        records.append(_record(summary, extra_metrics, share, a, L, seed, job))
        if seed in job.scatter_seeds:
            scatter.setdefault(_scatter_key(share, L), []).append(pts)
    return {"records": records, "scatter": {k: np.concatenate(v) for k, v in scatter.items()}, "code": code_hash()}


# the env's refusals of a start that a draw, not the study, causes (gsom_env.envs.core: reset)
REFUSALS = ("no room to move", "warm-up on a")


def _start(make_core, seeds, options, job: Job) -> tuple:
    """A core with every episode started: (core, episode indices in it, {index: reason refused}).

    One batched reset first; when the env refuses a start, each episode is tried on its own, the
    ones whose draw the env refuses (:data:`REFUSALS`: the drivers' jam gaps and lengths do not fit
    the ring, or the warm-up collides) are left out, and the rest start in a new batch. Any other
    error stops the study with the point named."""
    E = len(seeds)
    where = f"study point (policy {job.runner}, human spread {job.spread})"
    core = make_core(E)
    try:
        _reset(core, range(E), seeds, options)
        return core, list(range(E)), {}
    except GsomError as err:
        if not any(r in str(err) for r in REFUSALS):
            raise GsomError(f"{where}: {err}") from None
    refused = {}
    for i in range(E):
        try:
            _reset(core, [i], seeds, options)
        except GsomError as err:
            if not any(r in str(err) for r in REFUSALS):
                raise GsomError(f"{where}: {err}") from None
            refused[i] = re.sub(r"^env \d+: ", "", str(err))
    ok = [i for i in range(E) if i not in refused]
    if not ok:
        return None, [], refused
    core = make_core(len(ok))  # the refused episodes leave the batch (no episode depends on its batch)
    _reset(core, range(len(ok)), [seeds[i] for i in ok], [options[i] for i in ok])
    return core, ok, refused


def _refused_record(reason: str, share, a, L, seed, job: Job) -> dict:
    rec = {
        "seed": int(seed),
        "av_share": float(share),
        "num_avs": int(a),
        "human_spread": job.spread,
        "ring_length_m": None if L is None else float(L),
        "length_drawn": L is None,
        "runner": job.runner,
        "steps": 0,
        "refused": reason,
    }
    rec.update({m: None for m in METRICS})
    return rec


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
        "refused": None,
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
def assemble(spec: StudySpec, records: list[dict], episodes: int | None = None) -> list[dict]:
    """The grid points in order (policy, spread, share, length), each with its episodes and intervals
    (``episodes``: the number every point must have, default ``spec.episodes``)."""
    want = spec.episodes if episodes is None else int(episodes)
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
                    if len(eps) != want:
                        raise GsomError(
                            f"internal: point ({p}, spread {h}, share {s}, length {L}) has {len(eps)} "
                            f"episodes, expected {want}"
                        )
                    points.append(
                        {
                            "policy": p,
                            "av_share": float(s),
                            "num_avs": eps[0]["num_avs"],
                            "human_spread": h,
                            "ring_length_m": None if L is None else float(L),
                            "uncontrolled": _runner(p, s) == UNCONTROLLED,
                            "refused": sum(1 for e in eps if e.get("refused")),
                            "metrics": {m: interval([e.get(m) for e in eps]) for m in METRICS},
                            "episodes": eps,
                        }
                    )
    return points


# ------------------------------------------------------------------------------ paired differences
DRAWN, POOLED = "drawn", "pooled"  # the ring_length_m of a paired item over drawn lengths / pooled lengths


def _finite(x) -> bool:
    return x is not None and math.isfinite(x)


def paired_interval(diffs) -> dict:
    """Mean of the paired differences d_i, the 95 % half-width t_{0.975, n-1} s_d / sqrt(n) (None
    below two pairs: undefined), s_d (ddof 1) and n."""
    d = np.asarray(diffs, dtype=np.float64)
    if d.size == 0:
        return {"diff": None, "ci95": None, "sd": None, "n": 0}
    if d.size == 1:
        return {"diff": float(d[0]), "ci95": None, "sd": None, "n": 1}
    iv = interval(d.tolist())
    return {"diff": iv["mean"], "ci95": iv["ci95"], "sd": float(d.std(ddof=1)), "n": int(d.size)}


def _pairs(ep_p: list, ep_r: list, metric: str) -> dict:
    """{seed: (value under the policy, value under the reference)} where both are finite."""
    ref = {e["seed"]: e for e in ep_r}
    out = {}
    for e in ep_p:
        r = ref.get(e["seed"])
        if r is None:
            continue
        if e["ring_length_m"] != r["ring_length_m"]:
            raise GsomError(
                f"internal: seed {e['seed']} ran a {e['ring_length_m']} m ring under {e['runner']} but "
                f"{r['ring_length_m']} m under {r['runner']}: not common random numbers"
            )
        if _finite(e.get(metric)) and _finite(r.get(metric)):
            out[e["seed"]] = (float(e[metric]), float(r[metric]))
    return out


def _item(policy, reference, point, length, metric, pairs: dict) -> dict:
    vals = np.array(list(pairs.values()), dtype=np.float64).reshape(-1, 2)
    return {
        "policy": policy,
        "reference": reference,
        "human_spread": point["human_spread"],
        "av_share": point["av_share"],
        "num_avs": point["num_avs"],
        "ring_length_m": length,
        "metric": metric,
        **paired_interval(vals[:, 0] - vals[:, 1]),
        "mean_policy": float(vals[:, 0].mean()) if len(vals) else None,
        "mean_reference": float(vals[:, 1].mean()) if len(vals) else None,
        "seeds": sorted(int(k) for k in pairs),
    }


def paired_differences(
    points: list[dict], reference: str, *, metrics=METRICS, pool_lengths: bool = False, lengths=None
) -> list[dict]:
    """Per (policy other than ``reference``, spread, share, length, metric): the mean paired
    difference d = mean_i (m_i(policy) - m_i(reference)) over the seeds i where both are finite,
    and its paired t-interval (:func:`paired_interval`). ``ring_length_m`` is the length, ``"drawn"``
    for drawn lengths. With ``pool_lengths`` one more item per (policy, spread, share, metric),
    ``ring_length_m = "pooled"``: per seed the difference averaged over the ``lengths`` (equal
    weights; seeds with a finite pair at every length), then the t-interval over the seeds."""
    index = {(p["policy"], p["human_spread"], p["av_share"], p["ring_length_m"]): p for p in points}
    out: list[dict] = []
    pooled_src: dict[tuple, list] = {}
    for p in points:
        if p["policy"] == reference:
            continue
        ref = index.get((reference, p["human_spread"], p["av_share"], p["ring_length_m"]))
        if ref is None:
            raise GsomError(f"internal: no reference ({reference}) point for {p['policy']} at this grid cell")
        L = DRAWN if p["ring_length_m"] is None else p["ring_length_m"]
        for m in metrics:
            pairs = _pairs(p["episodes"], ref["episodes"], m)
            out.append(_item(p["policy"], reference, p, L, m, pairs))
            pooled_src.setdefault((p["policy"], p["human_spread"], p["av_share"], m), []).append((p, pairs))
    if pool_lengths:
        want = None if lengths is None else len(lengths)
        for (pol, _, _, m), parts in pooled_src.items():
            n_len = want or len(parts)
            common = set.intersection(*(set(pr) for _, pr in parts)) if len(parts) == n_len else set()
            avg = {
                s: (
                    float(np.mean([pr[s][0] for _, pr in parts])),
                    float(np.mean([pr[s][1] for _, pr in parts])),
                )
                for s in sorted(common)
            }
            item = _item(pol, reference, parts[0][0], POOLED, m, avg)
            item["lengths"] = [pt["ring_length_m"] for pt, _ in parts]
            out.append(item)
    return out


def target_status(paired: list[dict], metric: str, target: float) -> dict:
    """Whether every paired item of ``metric`` has ci95 <= ``target`` (an undefined ci95, below two
    pairs, counts as not reached); the widest item."""
    items = [q for q in paired if q["metric"] == metric]
    width = lambda q: math.inf if q["ci95"] is None else q["ci95"]
    worst = max(items, key=width) if items else None
    return {
        "reached": bool(items) and all(width(q) <= target for q in items),
        "worst_ci95": None if worst is None or worst["ci95"] is None else worst["ci95"],
        "worst": None
        if worst is None
        else {k: worst[k] for k in ("policy", "human_spread", "av_share", "ring_length_m", "n")},
        "items": len(items),
        "items_above": sum(1 for q in items if width(q) > target),
    }


# ----------------------------------------------------------------------------------------- study
def _run_round(spec: StudySpec, seeds, backend: str, address, num_cpus, bar) -> tuple:
    """Every job of the grid on ``seeds``: (records, {(runner, spread, key): FD scatter}, jobs, tasks, code hashes)."""
    jobs = plan_jobs(spec, seeds=seeds)
    if backend == "local":
        results = []
        for j in jobs:
            results.append(run_job(j))
            bar.update(len(j.episodes))
        units = jobs
    else:
        from .ray_backend import map_jobs

        units = [p for j in jobs for p in split_job(j)]
        results = map_jobs(
            run_job,
            [(p,) for p in units],
            address=address,
            num_cpus=num_cpus,
            on_result=lambda i, r: bar.update(len(units[i].episodes)),
        )
    scatter: dict = {}
    for j, r in zip(units, results):
        for k, pts in r["scatter"].items():
            scatter[(j.runner, j.spread, k)] = pts
    records = [rec for r in results for rec in r["records"]]
    return records, scatter, len(jobs), len(units), {r["code"] for r in results}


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
    """Run the grid on ``backend`` ('local' or 'ray'); write study.json, study.md and PNGs in ``out_dir``.

    A fixed study runs ``DEV_SEEDS[:spec.episodes]``. With ``spec.target_ci95`` it runs rounds:
    the first ``spec.episodes`` seeds, then ``spec.batch_episodes`` new seeds at a time, until every
    paired difference of ``spec.target_metric`` has ci95 <= the target (``stopping.stopped =
    "target_reached"``) or ``spec.max_episodes`` seeds have run (``"max_episodes"``). Episodes are
    seeded one by one, so the numbers equal those of a fixed study with the final count."""
    from contextlib import AbstractContextManager, nullcontext

    from tqdm.auto import tqdm

    from .evaluate import code_version
    from .leaderboard import code_hash
    from .study_report import check_out, write_study

    out = Path(out_dir)
    check_out(out, force)
    if backend not in ("local", "ray"):
        raise GsomError(f"unknown backend {backend!r}; use 'local' or 'ray'")
    t0 = time.perf_counter()
    n_jobs = 0
    per_seed = sum(len(j.episodes) for j in plan_jobs(spec, seeds=DEV_SEEDS[:1]))
    bar = tqdm(
        total=per_seed * spec.episodes, desc=f"study {spec.task} ({backend})", unit="episode", disable=not progress
    )
    records: list = []
    scatter: dict = {}
    codes: set = set()
    rounds: list = []
    tasks = 0
    done, n = 0, spec.episodes
    session: AbstractContextManager = nullcontext()
    if backend == "ray":  # one Ray session for every round
        from .ray_backend import ray_session

        session = ray_session(address, num_cpus)
    with session:
        while True:
            rec, sc, j, t, c = _run_round(spec, DEV_SEEDS[done:n], backend, address, num_cpus, bar)
            records += rec
            scatter.update(sc)
            codes |= c
            n_jobs, tasks = max(n_jobs, j), tasks + t
            done = n
            points = assemble(spec, records, n)
            paired = paired_differences(
                points, spec.reference or spec.policies[0], pool_lengths=spec.pool_lengths, lengths=spec.lengths
            )
            if spec.target_ci95 is None:
                stopping = {"rule": "fixed", "episodes": n}
                break
            status = target_status(paired, spec.target_metric, spec.target_ci95)
            rounds.append({"episodes": n, **status})
            if status["reached"] or n >= (spec.max_episodes or n):
                stopping = {
                    "rule": "target_ci95",
                    "target_ci95": spec.target_ci95,
                    "metric": spec.target_metric,
                    "first_episodes": spec.episodes,
                    "batch_episodes": spec.batch_episodes,
                    "max_episodes": spec.max_episodes,
                    "episodes": n,
                    "stopped": "target_reached" if status["reached"] else "max_episodes",
                    "rounds": rounds,
                }
                break
            n = min(n + (spec.batch_episodes or 1), spec.max_episodes or n)
            bar.total = per_seed * n
            bar.refresh()
    bar.close()
    here = code_hash()
    other = sorted(codes - {here})
    if other:
        raise GsomError(
            f"the Ray workers run other gsom_env sources (code hash {other[0]}, here {here}): install the "
            "same checkout on every node (docs/studies.md)"
        )
    result = {
        "study_version": STUDY_VERSION,
        "protocol_version": PROTOCOL_VERSION,
        "task": spec.task,
        "grid": {
            "av_share": list(spec.av_shares),
            "human_spread": list(spec.human_spreads),
            "policies": list(spec.policies),
            "lengths": "drawn" if spec.lengths is None else list(spec.lengths),
            "episodes": n,
            "reference": spec.reference or spec.policies[0],
            "pool_lengths": spec.pool_lengths,
        },
        "seeds": list(DEV_SEEDS[:n]),
        "seed_rule": "common random numbers: every (policy, human spread, AV share, ring length) runs the same "
        "development seeds DEV_SEEDS[:episodes]; an episode with seed s is a single env reset with seed s, so "
        "its drivers, initial state and noise are the same under every policy and only the AV controller differs",
        "paired_rule": "d_i = metric(policy, seed i) - metric(reference, seed i) over the seeds where both are "
        "finite; diff = mean d_i, ci95 = t_{0.975, n-1} sd(d) / sqrt(n) (null below 2 pairs); per grid cell and "
        "ring length ('drawn': lengths drawn per episode); 'pooled': per seed d averaged over the lengths first",
        "stopping": stopping,
        "populations": {
            "humans": None if spec.drivers is None else make_population(spec.drivers, "HV").describe(),
            "avs": None if spec.av_drivers is None else make_population(spec.av_drivers, "AV").describe(),
        },
        "config": spec.config,
        "paired": paired,
        "points": points,
        "run": {
            "backend": backend,
            "address": address,
            "jobs": n_jobs,
            "tasks": tasks,
            "rounds": len(rounds) or 1,
            "episodes": len(records),
            "wall_s": round(time.perf_counter() - t0, 2),
            "code_version": code_version(),
            "code_hash": here,
        },
    }
    write_study(out, result, scatter)
    return result
