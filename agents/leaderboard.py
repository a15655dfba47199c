"""The leaderboard under protocol v1 (:mod:`agents.protocol`): baselines, classic controllers,
registered trained policies and anyone's submissions, ranked safety-first.

Registry (``results/policies.json``): a list of ``{"name", "path", "task", "command", "seed",
"notes"}`` for trained policies (path relative to the repository root). A trained policy whose
spaces do not fit a task (e.g. a 1-AV policy on the 2-AV ``paper600``) is listed with the reason.

Output (only under ``out``; an existing leaderboard is not overwritten without ``force``):
``leaderboard.json`` (entries: ``name``, ``task``, ``kind``, ``policy``, ``protocol_version``,
``seeds`` (test seeds used, and the public development range), ``episodes_per_length``,
``code_version``, ``budget``, ``safe``, ``collision_episodes``, ``primary_score``,
``generalization_score``, ``rank``, ``metrics`` / ``in_range`` / ``out_of_range`` /
``by_length`` aggregates, ``config``, ``command``, ``notes``), ``leaderboard.md`` (per task: the
ranked table, the per-length table, the Pareto view) and ``pareto_<task>.png`` (mean speed vs
speed std over the in-range episodes; unsafe entries crossed). Written atomically.

Results are cached in ``out/.cache/<protocol>/<code hash>/`` (code hash: the package sources;
for trained policies also their weights), so :func:`submit` evaluates only the new entry.
``backend="ray"`` fans the evaluations out as Ray tasks (:mod:`agents.ray_backend`).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from gsom_env.envs.config import TASKS
from gsom_env.errors import GsomError, OutputError
from gsom_env.fileio import atomic_path, write_json_atomic, write_text_atomic

from .controllers import BASELINES, CONTROLLERS
from .evaluate import code_version, evaluate
from .protocol import DEV_SEEDS, PROTOCOL_VERSION, TEST_SEEDS, rank_key

__all__ = ["run_leaderboard", "submit", "load_registry", "COLUMNS", "code_hash"]

COLUMNS = (
    ("mean_speed_mps", "mean speed (m/s)"),
    ("speed_std_mps", "speed std (m/s)"),
    ("throughput_vph", "throughput (veh/h)"),
    ("collision", "collision rate"),
    ("av_braking_events", "AV braking events"),
    ("fuel_l_per_100km", "fuel (L/100 km)"),
    ("recon_error", "recon error (%)"),
)
_ROOT = Path(__file__).resolve().parents[1]


def code_hash() -> str:
    """SHA-256 (12 hex) of the package sources (gsom_env/ and agents/ .py files)."""
    h = hashlib.sha256()
    for pkg in ("gsom_env", "agents"):
        for p in sorted((_ROOT / pkg).rglob("*.py")):
            h.update(str(p.relative_to(_ROOT)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()[:12]


def _policy_hash(spec: str) -> str:
    p = Path(spec)
    if not p.exists():
        return hashlib.sha256(spec.encode()).hexdigest()[:12]
    h = hashlib.sha256()
    files = sorted(
        f
        for f in (p.rglob("*") if p.is_dir() else [p])
        if f.is_file() and "checkpoints" not in f.parts and "tb" not in f.parts
    )
    for f in files:
        if f.suffix in (".safetensors", ".json", ".zip", ".pkl", ".py"):
            h.update(f.name.encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:12]


def load_registry(path) -> list[dict]:
    path = Path(path)
    if not path.exists():
        return []
    try:
        entries = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise GsomError(f"registry {path} is not valid JSON ({err})") from None
    if not isinstance(entries, list):
        raise GsomError(f"registry {path} must be a JSON list of entries")
    for e in entries:
        missing = [k for k in ("name", "path", "task") if k not in e]
        if missing:
            raise GsomError(f"{path}: registry entry {e} lacks {missing}")
    return entries


def _entry(task, name, spec, meta, episodes, cache_dir, root, trust_pickle=False):
    """One evaluated leaderboard entry (from the cache when it is there)."""
    target = (
        spec
        if spec in CONTROLLERS or ":" in spec and not Path(spec).exists()
        else str(root / spec if not Path(spec).is_absolute() else spec)
    )
    key = f"{task}-{name}-{_policy_hash(target)}-{episodes}.json"
    cached = cache_dir / key
    if cached.exists():
        try:
            return json.loads(cached.read_text())
        except json.JSONDecodeError:
            pass
    entry = {
        "name": name,
        "task": task,
        "policy": spec,
        **meta,
        "protocol_version": PROTOCOL_VERSION,
        "seeds": {
            "test": list(TEST_SEEDS[:episodes]),
            "development": f"{DEV_SEEDS[0]}-{DEV_SEEDS[-1]} (public, for tuning)",
        },
        "episodes_per_length": episodes,
        "code_version": code_version(),
        "code_hash": code_hash(),
    }
    try:
        res = evaluate(
            task, target, episodes=episodes, progress=False, allow_task_mismatch=True, trust_pickle=trust_pickle
        )
    except GsomError as err:
        entry.update({"error": str(err).replace(f"{root}/", ""), "safe": False, "primary_score": None})
    else:
        entry.update(
            {
                k: res[k]
                for k in (
                    "safe",
                    "collision_episodes",
                    "primary_score",
                    "generalization_score",
                    "by_length",
                    "ring_lengths",
                    "config",
                    "in_range",
                    "out_of_range",
                )
            }
        )
        entry["metrics"] = res["aggregate"]
        entry["budget"] = res["budget"]
    write_json_atomic(cached, entry)
    return entry


def _jobs(tasks, registry):
    jobs = []
    for t in tasks:
        for name in CONTROLLERS:
            kind = "baseline" if name in BASELINES else "controller"
            jobs.append((t, name, name, {"kind": kind, "command": f"built-in {kind} {name!r}", "notes": ""}))
        for e in registry:
            jobs.append(
                (
                    t,
                    e["name"],
                    e["path"],
                    {
                        "kind": "trained",
                        "command": e.get("command", ""),
                        "trained_on": e["task"],
                        "seed": e.get("seed"),
                        "notes": e.get("notes", ""),
                    },
                )
            )
    return jobs


def _check_out(out: Path, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out} is a file; give a folder")
    for f in ("leaderboard.json", "leaderboard.md"):
        if (out / f).exists() and not force:
            raise OutputError(
                f"{out / f} exists: refusing to overwrite a leaderboard; pass --force to replace it, or "
                "use `gsom-env submit` to add one entry"
            )


def run_leaderboard(
    out_dir,
    *,
    registry="results/policies.json",
    episodes: int = 10,
    tasks=None,
    backend: str = "local",
    root=None,
    progress: bool = True,
    force: bool = False,
    address: str | None = None,
) -> list[dict]:
    """Evaluate every controller and registered policy on every task; write the leaderboard."""
    from tqdm.auto import tqdm

    out = Path(out_dir)
    _check_out(out, force)
    root = Path(root or Path.cwd())
    tasks = list(tasks or TASKS)
    unknown = [t for t in tasks if t not in TASKS]
    if unknown:
        raise GsomError(f"unknown task(s) {unknown}; valid: {', '.join(TASKS)}")
    cache = out / ".cache" / PROTOCOL_VERSION / code_hash()
    jobs = _jobs(tasks, load_registry(registry))
    if backend == "ray":
        from .ray_backend import map_jobs

        entries = map_jobs(_entry, [(t, n, s, m, episodes, cache, root) for t, n, s, m in jobs], address=address)
    elif backend == "local":
        entries = [
            _entry(t, n, s, m, episodes, cache, root)
            for t, n, s, m in tqdm(jobs, desc="leaderboard", disable=not progress)
        ]
    else:
        raise GsomError(f"unknown backend {backend!r}; use 'local' or 'ray'")
    _write(out, entries)
    return entries


def submit(
    task: str,
    policy: str,
    name: str,
    *,
    out_dir="results",
    episodes: int = 10,
    root=None,
    trust_pickle: bool = False,
    notes: str = "",
    progress: bool = True,
) -> dict:
    """Evaluate one new entry and add it to ``out/leaderboard.json`` (baselines from the cache)."""
    if task not in TASKS:
        raise GsomError(f"unknown task {task!r}; valid: {', '.join(TASKS)}")
    if not isinstance(name, str) or not name.strip() or any(c in name for c in "/\\\n"):
        raise GsomError(f"--name {name!r}: give a short name without slashes or newlines")
    out = Path(out_dir)
    root = Path(root or Path.cwd())
    board = out / "leaderboard.json"
    entries = []
    if board.exists():
        try:
            entries = json.loads(board.read_text())
        except json.JSONDecodeError as err:
            raise GsomError(
                f"{board} is not valid JSON ({err}); repair it or write a new one with `gsom-env leaderboard --force`"
            ) from None
    if name in CONTROLLERS:
        raise GsomError(f"--name {name!r} is a built-in controller's name; choose another")
    cache = out / ".cache" / PROTOCOL_VERSION / code_hash()
    baselines = []
    for t, n, s, m in _jobs([task], []):
        if progress:
            print(f"submit: {m['kind']} {n} on {t} (from the cache after the first time)", flush=True)
        baselines.append(_entry(t, n, s, m, episodes, cache, root))
    kind = "trained" if Path(policy).exists() else ("controller" if policy in CONTROLLERS else "python")
    new = _entry(
        task,
        name,
        policy,
        {
            "kind": kind,
            "command": f"gsom-env submit --task {task} --policy {policy} --name {name}",
            "notes": notes,
            "submitted": True,
        },
        episodes,
        cache,
        root,
        trust_pickle=trust_pickle,
    )
    if "error" in new:
        raise GsomError(f"submission {name!r} could not be evaluated: {new['error']}")
    # this task's built-in entries are replaced by the current ones, an entry of the same name by the new one;
    # every other entry is kept as it was (its protocol_version and code_version say when it was made)
    keep = [
        e
        for e in entries
        if e.get("task") != task or (e.get("kind") not in ("baseline", "controller") and e.get("name") != name)
    ]
    _write(out, keep + baselines + [new])
    return new


# ----------------------------------------------------------------------------------- output
def _ranked(entries):
    by_task: dict = {}
    for e in entries:
        by_task.setdefault(e["task"], []).append(e)
    for rows in by_task.values():
        ok = sorted((e for e in rows if "metrics" in e), key=rank_key)
        for i, e in enumerate(ok, 1):
            e["rank"] = i
    return by_task


def _fmt(m):
    if not m or m.get("mean") is None:
        return "n/a"
    return f"{m['mean']:.2f} ± {m['ci95']:.2f}"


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
        ok = [e for e in rows if "metrics" in e]
        if ok:
            _pareto(task, ok, out / f"pareto_{task}.png")
    write_json_atomic(out / "leaderboard.json", entries)
    write_text_atomic(out / "leaderboard.md", _markdown(by_task))


def _markdown(by_task) -> str:
    lines = [
        "# gsom_env leaderboard",
        "",
        f"Protocol `{PROTOCOL_VERSION}` (docs/protocol.md): test seeds {TEST_SEEDS[0]}-{TEST_SEEDS[-1]}, one "
        "episode per seed and ring length, lengths inside and outside each task's training range, the failsafe "
        "always on. Ranked safety-first (an entry with any collision is unsafe and ranks below every safe one), "
        "then by the primary score: mean over in-range episodes of (mean speed - speed std) / uniform-flow "
        "speed. Mean ± 95 % interval over all episodes. Regenerate with `gsom-env leaderboard --out results/ "
        "--force`; add an entry with `gsom-env submit`.",
        "",
    ]
    cols = " | ".join(c for _, c in COLUMNS)
    for task, rows in by_task.items():
        ok = sorted((e for e in rows if "metrics" in e), key=rank_key)
        lines += [
            f"## {task}",
            "",
            f"| rank | entry | kind | safe | primary score | generalization | {cols} | training budget |",
            "|---|---|---|---|---|---|" + "---|" * len(COLUMNS) + "---|",
        ]
        for e in ok:
            b = e.get("budget") or {}
            budget = (
                (
                    f"{b.get('env_steps', 0) / 1e6:.1f} M steps, {b.get('wall_time_s', 0) / 60:.0f} min, seeds "
                    f"{b.get('seeds')}"
                )
                if b.get("env_steps")
                else "none"
            )
            gen = e.get("generalization_score")
            lines.append(
                f"| {e['rank']} | {e['name']} | {e['kind']} | {'yes' if e['safe'] else '**no**'} | "
                f"{e['primary_score']:.3f} | {'n/a' if gen is None else f'{gen:.3f}'} | "
                + " | ".join(_fmt(e["metrics"].get(k)) for k, _ in COLUMNS)
                + f" | {budget} |"
            )
        for e in rows:
            if "error" in e:
                lines.append(
                    f"| - | {e['name']} | {e['kind']} | - | not evaluable here: {e['error'][:150]} |"
                    + " |" * (len(COLUMNS) + 2)
                )
        if ok:
            lengths = list(ok[0]["by_length"])
            lines += [
                "",
                "Per ring length: mean speed / speed std (m/s); uniform-flow (equilibrium) speed in the header.",
                "",
                "| entry | "
                + " | ".join(
                    f"{float(L):.0f} m (v_eq {ok[0]['by_length'][L]['equilibrium_speed_mps']['mean']:.2f})"
                    for L in lengths
                )
                + " |",
                "|---|" + "---|" * len(lengths),
            ]
            for e in ok:
                bl = e["by_length"]
                lines.append(
                    f"| {e['name']} | "
                    + " | ".join(
                        f"{bl[L]['mean_speed_mps']['mean']:.2f} / {bl[L]['speed_std_mps']['mean']:.2f}" for L in lengths
                    )
                    + " |"
                )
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


_ = np  # numpy is used by the plots' callers
