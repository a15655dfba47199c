"""The leaderboard (:mod:`agents.protocol`): baselines, classic controllers, registered trained
policies and anyone's submissions, ranked by :func:`agents.protocol.rank_key`.

Registry (``results/policies.json``): a list of ``{"name", "path", "task", "command", "seed",
"notes"}`` (path relative to the repository root), validated by :func:`load_registry`. An entry
whose path is Python code (``module:callable``, ``file.py:callable``) runs only with
``trust_code=True`` (``--trust-code``), and then isolated like a submission
(:mod:`agents.isolation`); without it the entry is listed with that reason. A trained policy
whose spaces do not fit a task is listed with the reason.

**Names** (entries and submissions, :func:`validate_name`): 1-64 characters from ``A-Z a-z
0-9 _ . + -``, starting with a letter or digit, without ``..``: no path separators.

**Ranked entries and previews.** An entry evaluated on the protocol's episodes per length
(``len(TEST_SEEDS)``) under the current protocol version gets ``rank``; any other count makes
an unranked **preview** (``preview: true``, ``rank: null``, ``preview_rank`` among the previews
of its task with the same episode count), listed in its own table; entries of another protocol
version are listed unranked too.

Output (only under ``out``; an existing leaderboard is not overwritten without ``force``):
``leaderboard.json`` (entries: ``name``, ``task``, ``kind``, ``policy``, ``protocol_version``,
``seeds`` (test seeds used, and the public development range), ``episodes_per_length``,
``preview``, ``code_version``, ``code_hash``, ``budget``, ``safe``, ``collision_episodes``,
``primary_score``, ``generalization_score``, ``rank``, ``metrics`` / ``in_range`` /
``out_of_range`` / ``by_length`` aggregates, ``config``, ``command``, ``notes``; ``isolation``
for Python controllers; ``fresh_seeds`` with ``--fresh-seeds``; ``error`` for an entry that
could not be evaluated), ``leaderboard.md`` (per task: the ranked table, the per-length table
with 95 % intervals and episode counts, previews, the Pareto view) and ``pareto_<task>.png``.
Written atomically.

Results are cached, keyed by content and verified (:mod:`agents.board_cache`), so
:func:`submit` evaluates only the new entry. ``backend="ray"`` fans the evaluations out as Ray
tasks (:mod:`agents.ray_backend`); the cache is read and written here, never in the workers.

**Fresh seeds** (``fresh_seeds=K``, ``--fresh-seeds K``): every evaluated entry is evaluated
again on K seeds drawn from OS entropy for this run (the same K for every entry, outside the
development and test ranges), and gets ``fresh_seeds``: ``seeds``, ``score`` (the primary score
on them), ``ci95``, ``test_interval`` (primary score ± its 95 % half-width on the test seeds),
``outside_test_interval`` (the fresh score lies outside it) and ``intervals_overlap``. An entry
that memorised the public test seeds scores well on them and not on fresh ones.
"""

from __future__ import annotations

import json
import re
import secrets
import sys
from pathlib import Path

from gsom_env.envs.config import TASKS
from gsom_env.errors import GsomError, OutputError
from gsom_env.fileio import atomic_path, write_json_atomic, write_text_atomic

from . import protocol as P
from .board_cache import CacheStore, cache_key, code_hash, content_hash
from .controllers import BASELINES, CONTROLLERS
from .evaluate import code_version, evaluate

__all__ = [
    "run_leaderboard",
    "submit",
    "load_registry",
    "validate_name",
    "draw_fresh_seeds",
    "COLUMNS",
    "code_hash",
    "NAME_RULE",
    "FRESH_SEED_RANGE",
]

COLUMNS = (
    ("mean_speed_mps", "mean speed (m/s)"),
    ("speed_std_mps", "speed std (m/s)"),
    ("throughput_vph", "throughput (veh/h)"),
    ("collision", "collision rate"),
    ("av_braking_events", "AV braking events"),
    ("fuel_l_per_100km", "fuel (L/100 km)"),
    ("recon_error", "recon error (%)"),
)
NAME_RULE = "1-64 characters from A-Z a-z 0-9 _ . + -, starting with a letter or digit, without '..'"
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}")
FRESH_SEED_RANGE = (10_000, 2**31 - 1)  # disjoint from DEV_SEEDS and TEST_SEEDS


def validate_name(name, what: str = "--name") -> str:
    """``name`` if it is a valid entry name (:data:`NAME_RULE`), else a clear error."""
    if not isinstance(name, str) or not _NAME.fullmatch(name) or ".." in name:
        raise GsomError(f"{what} {name!r} is not a valid entry name: use {NAME_RULE} (no path separators)")
    return name


def draw_fresh_seeds(k: int) -> list[int]:
    """``k`` distinct seeds in :data:`FRESH_SEED_RANGE` drawn from OS entropy."""
    from gsom_env.validate import integer

    k = integer(k, "fresh seeds", lo=1, hi=1000)
    rng = secrets.SystemRandom()
    return sorted(rng.sample(range(*FRESH_SEED_RANGE), k))


def _protocol_episodes() -> int:
    return len(P.TEST_SEEDS)


def _kind_of(spec: str) -> str:
    from .policies import policy_kind

    if spec in CONTROLLERS:
        return "baseline" if spec in BASELINES else "controller"
    try:
        kind = policy_kind(spec)
    except GsomError:
        return "trained"
    return "python" if kind == "python" else "trained"


def load_registry(path) -> list[dict]:
    """The registry's entries, each checked: name (:func:`validate_name`), path, a known task,
    no name twice. Raises before anything is evaluated or written."""
    path = Path(path)
    if not path.exists():
        return []
    try:
        entries = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise GsomError(f"registry {path} is not valid JSON ({err})") from None
    if not isinstance(entries, list):
        raise GsomError(f"registry {path} must be a JSON list of entries")
    seen: set[str] = set()
    for i, e in enumerate(entries):
        if not isinstance(e, dict):
            raise GsomError(f"{path}: registry entry {i} must be an object with name, path and task")
        missing = [k for k in ("name", "path", "task") if k not in e]
        if missing:
            raise GsomError(f"{path}: registry entry {e} lacks {missing}")
        validate_name(e["name"], f"{path}: registry entry {i} name")
        if e["name"] in CONTROLLERS:
            raise GsomError(f"{path}: registry entry name {e['name']!r} is a built-in controller's; rename it")
        if e["name"] in seen:
            raise GsomError(f"{path}: registry entry name {e['name']!r} appears twice")
        seen.add(e["name"])
        if not isinstance(e["path"], str) or not e["path"]:
            raise GsomError(f"{path}: registry entry {e['name']!r}: path must be a non-empty string")
        if e["task"] not in TASKS:
            raise GsomError(
                f"{path}: registry entry {e['name']!r}: unknown task {e['task']!r}; valid: {', '.join(TASKS)}"
            )
    return entries


def _target(spec: str, root: Path) -> str:
    """The spec with its path part resolved against ``root``."""
    if spec in CONTROLLERS:
        return spec
    if ":" in spec and not (root / spec).exists() and not Path(spec).exists():
        mod, _, attr = spec.rpartition(":")
        if mod.endswith(".py") or "/" in mod:
            return f"{mod if Path(mod).is_absolute() else root / mod}:{attr}"
        return spec
    return spec if Path(spec).is_absolute() else str(root / spec)


# -------------------------------------------------------------------------------------- evaluating
_NOT_COPIED = ("episodes", "aggregate", "policy", "task", "protocol_version", "seeds", "seed_set", "code_version")


def _evaluate_entry(
    task, name, target, meta, seeds, lengths, root, trust_pickle=False, limits=None, refused=None
) -> dict:
    """One evaluated leaderboard entry (no cache: see :func:`_entries`). Top level for Ray."""
    from .isolation import TimeLimits, landlock_abi

    entry = {
        "name": name,
        "task": task,
        "policy": meta.get("policy", target),
        **meta,
        "protocol_version": P.PROTOCOL_VERSION,
        "seeds": {
            "test": list(seeds),
            "development": f"{P.DEV_SEEDS[0]}-{P.DEV_SEEDS[-1]} (public, for tuning)",
        },
        "episodes_per_length": len(seeds),
        "preview": len(seeds) != _protocol_episodes(),
        "code_version": code_version(),
        "code_hash": code_hash(),
    }
    tl = TimeLimits(**(limits or {}))
    if meta.get("kind") == "python":
        entry["isolation"] = {"process": True, "landlock_abi": landlock_abi(), "limits": tl.as_dict()}
    if refused:
        entry.update({"error": refused, "safe": False, "primary_score": None})
        return entry
    try:
        res = evaluate(
            task,
            target,
            seeds=list(seeds),
            lengths=lengths,
            progress=False,
            allow_task_mismatch=True,
            trust_pickle=trust_pickle,
            limits=tl,
        )
    except GsomError as err:
        entry.update({"error": str(err).replace(f"{root}/", ""), "safe": False, "primary_score": None})
        return entry
    # every key of the evaluation result (new ones, e.g. safety metrics, flow through), but the per-episode
    # records and the keys the entry already has in its own form
    entry.update({k: v for k, v in res.items() if k not in _NOT_COPIED})
    entry["metrics"] = res["aggregate"]
    return entry


def _fresh_score(task, target, seeds, lengths, trust_pickle=False, limits=None) -> dict:
    """The primary score and its 95 % half-width on ``seeds`` (or the error). Top level for Ray."""
    from .isolation import TimeLimits

    try:
        res = evaluate(
            task,
            target,
            seeds=list(seeds),
            lengths=lengths,
            progress=False,
            allow_task_mismatch=True,
            trust_pickle=trust_pickle,
            limits=TimeLimits(**(limits or {})),
        )
    except GsomError as err:
        return {"error": str(err)}
    part = res["in_range"] or res["aggregate"]
    return {"score": res["primary_score"], "ci95": part["score"]["ci95"]}


class _Job:
    """One (task, entry) to evaluate: what, how, and its cache key."""

    def __init__(self, task, name, spec, meta, root, *, trust_code=True, trust_pickle=False, limits=None, out=None):
        self.task, self.name, self.spec, self.meta = task, name, spec, {"policy": spec, **meta}
        self.root, self.trust_pickle = root, trust_pickle
        self.limits = limits or {}
        self.target = _target(spec, root)
        kind = meta.get("kind") or _kind_of(self.target)
        self.refused = (
            f"registry entry {name!r} is Python code ({spec}): registry code runs only with --trust-code "
            "(trust_code=True), and then in an isolated process"
            if kind == "python" and not trust_code
            else None
        )
        self.content = content_hash(self.target, kind, skip=[out] if out is not None else [])

    def args(self, seeds, lengths):
        return (
            self.task,
            self.name,
            self.target,
            self.meta,
            list(seeds),
            lengths,
            self.root,
            self.trust_pickle,
            self.limits,
            self.refused,
        )

    def key(self, seeds, lengths):
        from . import evaluate as ev

        if self.content is None or self.refused:
            return None
        return cache_key(
            protocol_version=P.PROTOCOL_VERSION,
            code_hash=code_hash(),
            task=self.task,
            name=self.name,
            policy=self.spec,
            content=self.content,
            meta=self.meta,
            seeds=list(seeds),
            lengths=lengths,
            forced_config=ev.FORCED_CONFIG,
            limits=self.limits,
            trust_pickle=self.trust_pickle,
        )


def _map(fn, arglists, backend, address, progress, desc):
    from tqdm.auto import tqdm

    if not arglists:
        return []
    if backend == "ray":
        from .ray_backend import map_jobs

        return map_jobs(fn, arglists, address=address)
    if backend != "local":
        raise GsomError(f"unknown backend {backend!r}; use 'local' or 'ray'")
    return [fn(*a) for a in tqdm(arglists, desc=desc, disable=not progress)]


def _entries(jobs, episodes, cache: CacheStore, backend="local", address=None, progress=True) -> list[dict]:
    """Every job's entry: from the verified cache when there, else evaluated (and cached unless an error)."""
    seeds = list(P.TEST_SEEDS[:episodes])
    out: list = [None] * len(jobs)
    todo = []
    for i, j in enumerate(jobs):
        lengths = {k: list(v) for k, v in P.LENGTHS[j.task].items()}
        key = j.key(seeds, lengths)
        hit = cache.get(key) if key is not None else None
        if hit is not None:
            out[i] = hit
        else:
            todo.append((i, key, j.args(seeds, lengths)))
    done = _map(
        _evaluate_entry,
        [a for _, _, a in todo],
        backend,
        None if backend == "local" else address,
        progress,
        "leaderboard",
    )
    for (i, key, _), entry in zip(todo, done):
        out[i] = entry
        if key is not None and "error" not in entry:
            cache.put(key, entry)
    return out


def _add_fresh(jobs, entries, k, backend="local", address=None, progress=True) -> list[int]:
    """Evaluate every entry with metrics on ``k`` fresh seeds; set its ``fresh_seeds``."""
    seeds = draw_fresh_seeds(k)
    idx = [i for i, e in enumerate(entries) if "metrics" in e]
    args = [
        (
            jobs[i].task,
            jobs[i].target,
            seeds,
            {kk: list(v) for kk, v in P.LENGTHS[jobs[i].task].items()},
            jobs[i].trust_pickle,
            jobs[i].limits,
        )
        for i in idx
    ]
    for i, fresh in zip(idx, _map(_fresh_score, args, backend, address, progress, "fresh seeds")):
        e = entries[i]
        test_ci = (e.get("in_range") or e["metrics"])["score"]["ci95"] or 0.0
        lo, hi = e["primary_score"] - test_ci, e["primary_score"] + test_ci
        rec: dict = {"seeds": seeds, "test_interval": [lo, hi]}
        if "error" in fresh:
            rec.update({"score": None, "ci95": None, "error": fresh["error"], "outside_test_interval": None})
        else:
            s, c = fresh["score"], fresh["ci95"] or 0.0
            rec.update(
                {
                    "score": s,
                    "ci95": fresh["ci95"],
                    "outside_test_interval": bool(s < lo or s > hi),
                    "intervals_overlap": bool(s + c >= lo and s - c <= hi),
                }
            )
        e["fresh_seeds"] = rec
    return seeds


def _builtin_jobs(task, root, limits, out):
    return [
        _Job(
            task,
            name,
            name,
            {
                "kind": "baseline" if name in BASELINES else "controller",
                "command": f"built-in controller {name!r}",
                "notes": "",
            },
            root,
            limits=limits,
            out=out,
        )
        for name in CONTROLLERS
    ]


def _registry_jobs(task, registry, root, trust_code, limits, out):
    return [
        _Job(
            task,
            e["name"],
            e["path"],
            {
                "kind": _kind_of(_target(e["path"], root)),
                "command": e.get("command", ""),
                "trained_on": e["task"],
                "seed": e.get("seed"),
                "notes": e.get("notes", ""),
            },
            root,
            trust_code=trust_code,
            limits=limits,
            out=out,
        )
        for e in registry
    ]


def _check_out(out: Path, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out} is a file; give a folder")
    for f in ("leaderboard.json", "leaderboard.md"):
        if (out / f).exists() and not force:
            raise OutputError(
                f"{out / f} exists: refusing to overwrite a leaderboard; pass --force to replace it, or "
                "use `gsom-env submit` to add one entry"
            )


def _limits_dict(limits) -> dict:
    from .isolation import TimeLimits

    if limits is None:
        return {}
    return (limits if isinstance(limits, TimeLimits) else TimeLimits(**limits)).as_dict()


def _cache(out: Path) -> CacheStore:
    return CacheStore(out / ".cache" / P.PROTOCOL_VERSION / code_hash())


def run_leaderboard(
    out_dir,
    *,
    registry="results/policies.json",
    episodes: int | None = None,
    tasks=None,
    backend: str = "local",
    root=None,
    progress: bool = True,
    force: bool = False,
    address: str | None = None,
    trust_code: bool = False,
    fresh_seeds: int = 0,
    limits=None,
) -> list[dict]:
    """Evaluate every controller and registered policy on every task; write the leaderboard.

    ``episodes`` (default: the protocol's) per ring length; ``trust_code`` runs registry entries
    that are Python code (isolated); ``fresh_seeds`` K > 0 adds the fresh-seed check (module doc);
    ``limits``: the isolated controllers' :class:`agents.isolation.TimeLimits`."""
    from gsom_env.validate import integer

    out = Path(out_dir)
    _check_out(out, force)
    root = Path(root or Path.cwd())
    tasks = list(tasks or TASKS)
    unknown = [t for t in tasks if t not in TASKS]
    if unknown:
        raise GsomError(f"unknown task(s) {unknown}; valid: {', '.join(TASKS)}")
    episodes = integer(
        _protocol_episodes() if episodes is None else episodes, "episodes", lo=1, hi=_protocol_episodes()
    )
    fresh_seeds = integer(fresh_seeds, "fresh seeds", lo=0, hi=1000)
    if backend not in ("local", "ray"):
        raise GsomError(f"unknown backend {backend!r}; use 'local' or 'ray'")
    reg = load_registry(registry)
    lim = _limits_dict(limits)
    jobs = [
        j for t in tasks for j in _builtin_jobs(t, root, lim, out) + _registry_jobs(t, reg, root, trust_code, lim, out)
    ]
    entries = _entries(jobs, episodes, _cache(out), backend, address, progress)
    if fresh_seeds:
        seeds = _add_fresh(jobs, entries, fresh_seeds, backend, address, progress)
        if progress:
            print(f"leaderboard: fresh seeds {seeds} (drawn from OS entropy for this run)", file=sys.stderr)
    _write(out, entries)
    return entries


def submit(
    task: str,
    policy: str,
    name: str,
    *,
    out_dir="results",
    episodes: int | None = None,
    root=None,
    trust_pickle: bool = False,
    notes: str = "",
    progress: bool = True,
    replace: bool = False,
    limits=None,
) -> dict:
    """Evaluate one new entry and add it to ``out/leaderboard.json`` (built-ins from the cache).

    A name already on ``task`` is refused unless ``replace``. With the protocol's episode count
    the task's built-in entries are refreshed too; any other count adds an unranked preview."""
    from gsom_env.validate import integer

    if task not in TASKS:
        raise GsomError(f"unknown task {task!r}; valid: {', '.join(TASKS)}")
    validate_name(name)
    if name in CONTROLLERS:
        raise GsomError(f"--name {name!r} is a built-in controller's name; choose another")
    episodes = integer(
        _protocol_episodes() if episodes is None else episodes, "episodes", lo=1, hi=_protocol_episodes()
    )
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out} is a file; give a folder")
    root = Path(root or Path.cwd())
    board = out / "leaderboard.json"
    entries = []
    if board.exists():
        try:
            entries = json.loads(board.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise GsomError(
                f"{board} is not valid JSON ({err}); repair it or write a new one with `gsom-env leaderboard --force`"
            ) from None
        if not isinstance(entries, list):
            raise GsomError(
                f"{board} must hold a JSON list of entries; write a new one with `gsom-env leaderboard --force`"
            )
    if not replace and any(isinstance(e, dict) and e.get("task") == task and e.get("name") == name for e in entries):
        raise GsomError(
            f"--name {name!r} is already on the {task} leaderboard in {board}; pass --replace to replace that entry "
            "with this submission, or choose another name"
        )
    lim = _limits_dict(limits)
    preview = episodes != _protocol_episodes()
    cache = _cache(out)
    target = _target(policy, root)
    kind = _kind_of(target)
    new_job = _Job(
        task,
        name,
        policy,
        {
            "kind": kind,
            "command": f"gsom-env submit --task {task} --policy {policy} --name {name}",
            "notes": notes,
            "submitted": True,
        },
        root,
        trust_pickle=trust_pickle,
        limits=lim,
        out=out,
    )
    if progress:
        print(
            f"submit: {kind} {name} on {task} ({episodes} episodes per length{', preview' if preview else ''})",
            flush=True,
        )
    (new,) = _entries([new_job], episodes, cache, progress=False)
    if "error" in new:
        raise GsomError(f"submission {name!r} could not be evaluated: {new['error']}")
    builtins = []
    if not preview:
        if progress:
            print(f"submit: the built-in entries on {task} (from the cache after the first time)", flush=True)
        builtins = _entries(_builtin_jobs(task, root, lim, out), episodes, cache, progress=progress)
    # the new entry replaces one of its name; a protocol submission refreshes the task's built-in entries;
    # every other entry is kept as it was (its protocol_version and code_version say when it was made)
    keep = [
        e
        for e in entries
        if e.get("task") != task
        or not (e.get("name") == name or (builtins and e.get("kind") in ("baseline", "controller")))
    ]
    _write(out, keep + builtins + [new])
    return new


# ----------------------------------------------------------------------------------- output
def _ranked_here(e: dict) -> bool:
    return "metrics" in e and not e.get("preview") and e.get("protocol_version") == P.PROTOCOL_VERSION


def _ranked(entries):
    by_task: dict = {}
    for e in entries:
        by_task.setdefault(e["task"], []).append(e)
    for rows in by_task.values():
        for e in rows:
            e["rank"] = None
            e.pop("preview_rank", None)
        ok = sorted((e for e in rows if _ranked_here(e)), key=P.rank_key)
        for i, e in enumerate(ok, 1):
            e["rank"] = i
        groups: dict = {}
        for e in rows:
            if "metrics" in e and not _ranked_here(e):
                groups.setdefault((e.get("protocol_version"), e.get("episodes_per_length")), []).append(e)
        for group in groups.values():
            for i, e in enumerate(sorted(group, key=P.rank_key), 1):
                e["preview_rank"] = i
    return by_task


def _fmt(m, digits: int = 2):
    if not m or m.get("mean") is None:
        return "n/a"
    return f"{m['mean']:.{digits}f} ± {(m.get('ci95') or 0.0):.{digits}f}"


def _budget(b: dict | None) -> str:
    """The training budget: simulator steps, and the decisions separately."""
    b = b or {}
    sim = b.get("simulator_steps")
    if sim is None and b.get("env_steps"):  # an entry written before protocol v2 counted decisions only
        return f"{b['env_steps'] / 1e6:.1f} M decisions (older entry: simulator steps not recorded)"
    if not sim:
        return "none"
    agents = b.get("agents_per_ring") or 1
    what = f"AV decisions, {agents} AVs" if agents > 1 else "decisions"
    return (
        f"{sim / 1e6:.1f} M simulator steps ({b.get('decisions', 0) / 1e6:.1f} M {what}, action repeat "
        f"{b.get('action_repeat') or 1}), {b.get('wall_time_s', 0) / 60:.0f} min, seeds {b.get('seeds')}"
    )


def _fresh_cell(e: dict) -> str:
    f = e.get("fresh_seeds")
    if not f:
        return ""
    if f.get("score") is None:
        return f"error: {str(f.get('error', ''))[:80]}"
    flag = ""
    if f.get("outside_test_interval"):
        flag = " **outside test interval**" + (
            " **(intervals disjoint)**" if f.get("intervals_overlap") is False else ""
        )
    return f"{f['score']:.3f} ± {(f.get('ci95') or 0.0):.3f}{flag}"


def _pareto(task, rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.2))
    for e in rows:
        m = e["in_range"] or e["metrics"]
        x, y = m["speed_std_mps"]["mean"], m["mean_speed_mps"]["mean"]
        ax.scatter(
            x,
            y,
            marker="o" if e.get("safe") else "x",
            s=40,
            c="C0" if e["kind"] == "trained" else ("C1" if e["kind"] == "baseline" else "C2"),
        )
        ax.annotate(e["name"], (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set_xlabel("speed std (m/s), in-range episodes")
    ax.set_ylabel("mean speed (m/s)")
    ax.set_title(f"{task}: mean speed vs stop-and-go (up-left is better; x = unsafe)", fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def _write(out: Path, entries: list[dict]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    by_task = _ranked(entries)
    for task, rows in by_task.items():
        ok = [e for e in rows if _ranked_here(e)] or [e for e in rows if "metrics" in e]
        if ok:
            _pareto(task, ok, out / f"pareto_{task}.png")
    write_json_atomic(out / "leaderboard.json", entries)
    write_text_atomic(out / "leaderboard.md", _markdown(by_task))


def _main_table(rows, *, rank_key: str, fresh: bool) -> list[str]:
    cols = " | ".join(c for _, c in COLUMNS)
    extra = " | fresh-seed score" if fresh else ""
    lines = [
        f"| rank | entry | kind | safe | primary score | generalization | {cols} | training budget{extra} |",
        "|---|---|---|---|---|---|" + "---|" * len(COLUMNS) + "---|" + ("---|" if fresh else ""),
    ]
    for e in rows:
        gen = e.get("generalization_score")
        lines.append(
            f"| {e.get(rank_key)} | {e['name']} | {e['kind']} | {'yes' if e['safe'] else '**no**'} | "
            f"{e['primary_score']:.3f} | {'n/a' if gen is None else f'{gen:.3f}'} | "
            + " | ".join(_fmt(e["metrics"].get(k)) for k, _ in COLUMNS)
            + f" | {_budget(e.get('budget'))} |"
            + (f" {_fresh_cell(e)} |" if fresh else "")
        )
    return lines


def _length_table(rows) -> list[str]:
    lengths = list(rows[0]["by_length"])
    lines = [
        "Per ring length: mean speed / speed std (m/s), mean ± 95 % interval over the episodes at that length; "
        "uniform-flow (equilibrium) speed in the header.",
        "",
        "| entry | episodes per length | "
        + " | ".join(
            f"{float(L):.0f} m (v_eq {rows[0]['by_length'][L]['equilibrium_speed_mps']['mean']:.2f})" for L in lengths
        )
        + " |",
        "|---|---|" + "---|" * len(lengths),
    ]
    for e in rows:
        bl = e["by_length"]
        lines.append(
            f"| {e['name']} | {e.get('episodes_per_length', 'n/a')} | "
            + " | ".join(
                f"{_fmt(bl[L]['mean_speed_mps'])} / {_fmt(bl[L]['speed_std_mps'])}" if L in bl else "n/a"
                for L in lengths
            )
            + " |"
        )
    return lines


def _markdown(by_task) -> str:
    fresh = sorted(
        {tuple(e["fresh_seeds"]["seeds"]) for rows in by_task.values() for e in rows if e.get("fresh_seeds")}
    )
    lines = [
        "# gsom_env leaderboard",
        "",
        f"Protocol `{P.PROTOCOL_VERSION}` (docs/protocol.md): test seeds {P.TEST_SEEDS[0]}-{P.TEST_SEEDS[-1]}, one "
        "episode per seed and ring length, lengths inside and outside each task's training range, the failsafe "
        "always on. Ranked by `agents.protocol.rank_key` (safety first, then the primary score: mean over "
        "in-range episodes of (mean speed - speed std) / uniform-flow speed); only entries with the protocol's "
        f"{_protocol_episodes()} episodes per length are ranked, others are unranked previews. Mean ± 95 % "
        "interval over all episodes. Python controllers ran in an isolated process (docs/protocol.md). "
        "Regenerate with `gsom-env leaderboard --out results/ --force`; add an entry with `gsom-env submit`.",
        "",
    ]
    if fresh:
        lines += [
            "Fresh-seed check: every entry also ran on seeds "
            + "; ".join(", ".join(str(s) for s in f) for f in fresh)
            + " (drawn from OS entropy for this run). **outside test interval**: the fresh-seed primary score falls "
            "outside the test-seed primary score ± its 95 % interval; an honest entry lands there by chance too (the "
            "fresh score has its own noise, its ± shown), so **(intervals disjoint)** adds the stronger evidence: the "
            "two 95 % intervals do not overlap.",
            "",
        ]
    for task, rows in by_task.items():
        ok = sorted((e for e in rows if _ranked_here(e)), key=P.rank_key)
        lines += [f"## {task}", ""]
        lines += _main_table(ok, rank_key="rank", fresh=bool(fresh))
        for e in rows:
            if "error" in e:
                lines.append(
                    f"| - | {e['name']} | {e['kind']} | - | not evaluable here: {e['error'][:150]} |"
                    + " |" * (len(COLUMNS) + 2)
                    + (" |" if fresh else "")
                )
        if ok:
            lines += [""] + _length_table(ok)
        unranked = [e for e in rows if "metrics" in e and not _ranked_here(e)]
        groups: dict = {}
        for e in unranked:
            groups.setdefault((e.get("protocol_version"), e.get("episodes_per_length")), []).append(e)
        for (version, n), group in groups.items():
            group = sorted(group, key=lambda e: e.get("preview_rank") or 0)
            why = (
                f"protocol `{version}`"
                if version != P.PROTOCOL_VERSION
                else f"{n} episode(s) per length, not the protocol's {_protocol_episodes()}"
            )
            lines += [
                "",
                f"Unranked previews ({why}); ranked among themselves only, never beside the entries above.",
                "",
            ]
            lines += _main_table(group, rank_key="preview_rank", fresh=bool(fresh))
            lines += [""] + _length_table(group)
        if ok or unranked:
            lines += ["", f"![Pareto view](pareto_{task}.png)"]
        lines.append("")
    trained = [e for rows in by_task.values() for e in rows if e["kind"] == "trained"]
    if trained:
        lines += ["## How the trained entries were made", ""]
        for e in {t["name"]: t for t in trained}.values():
            lines.append(
                f"- `{e['name']}`"
                + (f" (trained on {e['trained_on']})" if e.get("trained_on") else "")
                + f": `{e['command']}`"
            )
    return "\n".join(lines) + "\n"
