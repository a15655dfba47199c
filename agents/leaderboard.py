"""The leaderboard: every baseline controller and every registered trained policy, on every task
preset, under the evaluation protocol (:mod:`agents.evaluate`).

Registry (``results/policies.json``): a list of ``{"name", "path", "task", "command", "seed",
"notes"}`` for trained policies (path relative to the repository root). A trained policy whose
observation or action space does not fit a task (e.g. a 1-AV policy on the 2-AV ``paper600``)
is listed with the reason instead of metrics.

Output: ``OUT/leaderboard.json`` (a list of entries: ``policy``, ``task``, ``kind``,
``metrics`` as ``{metric: {"mean", "ci95"}}``, ``in_range`` / ``out_of_range``, ``seeds``,
``episodes_per_length``, ``code_version``, ``command``) and ``OUT/leaderboard.md`` (one table
per task, ranked by mean speed). ``backend="ray"`` runs every evaluation as a Ray task on a
local Ray instance (for when one machine is outgrown).
"""

from __future__ import annotations

import json
from pathlib import Path

from gsom_env.envs.config import TASKS

from .controllers import CONTROLLERS
from .evaluate import EVAL_SEEDS, code_version, evaluate

__all__ = ["run_leaderboard", "load_registry", "COLUMNS"]

COLUMNS = (("mean_speed_mps", "mean speed (m/s)"), ("speed_std_mps", "speed std (m/s)"),
           ("throughput_vph", "throughput (veh/h)"), ("collision", "collisions"),
           ("av_braking_events", "AV braking events"), ("fuel_l_per_100km", "fuel (L/100 km)"),
           ("recon_error", "recon error (%)"))


def load_registry(path) -> list[dict]:
    path = Path(path)
    if not path.exists():
        return []
    entries = json.loads(path.read_text())
    for e in entries:
        missing = [k for k in ("name", "path", "task") if k not in e]
        if missing:
            raise ValueError(f"{path}: registry entry {e} lacks {missing}")
    return entries


def _job(task, policy, episodes, root):
    """One evaluation; returns (result or None, error message or None)."""
    target = policy if policy in CONTROLLERS else str((root / policy) if not Path(policy).is_absolute() else policy)
    try:
        return evaluate(task, target, episodes=episodes, progress=False, allow_task_mismatch=True), None
    except ValueError as err:
        return None, str(err).replace(f"{root}/", "")  # repository-relative paths in the committed results


def run_leaderboard(out_dir, *, registry="results/policies.json", episodes: int = 10, tasks=None,
                    backend: str = "local", root=None, progress: bool = True) -> list[dict]:
    from tqdm.auto import tqdm

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    root = Path(root or Path.cwd())
    tasks = list(tasks or TASKS)
    trained = load_registry(registry)
    jobs = [(t, name, {"kind": "baseline", "command": f"built-in controller {name!r}"}) for t in tasks
            for name in CONTROLLERS]
    jobs += [(t, e["path"], {"kind": "trained", "name": e["name"], "command": e.get("command", ""),
                             "trained_on": e["task"], "seed": e.get("seed"), "notes": e.get("notes", "")})
             for t in tasks for e in trained]
    if backend == "ray":
        import ray

        if not ray.is_initialized():
            ray.init(num_cpus=None, include_dashboard=False, log_to_driver=False)
        remote = ray.remote(_job)
        results = ray.get([remote.remote(t, p, episodes, root) for t, p, _ in jobs])
    elif backend == "local":
        results = [_job(t, p, episodes, root) for t, p, _ in tqdm(jobs, desc="leaderboard", disable=not progress)]
    else:
        raise ValueError(f"unknown backend {backend!r}; use 'local' or 'ray'")
    entries = []
    version = code_version()
    for (task, pol, meta), (res, err) in zip(jobs, results):
        name = meta.get("name", pol)
        entry = {"policy": name, "task": task, **meta, "seeds": list(EVAL_SEEDS[:episodes]),
                 "episodes_per_length": episodes, "code_version": version}
        if err is not None:
            entry["error"] = err
        else:
            entry.update({"metrics": res["aggregate"], "in_range": res["in_range"], "out_of_range": res["out_of_range"],
                          "by_length": res["by_length"], "ring_lengths": res["ring_lengths"], "config": res["config"]})
        entries.append(entry)
    (out / "leaderboard.json").write_text(json.dumps(entries, indent=2))
    _markdown(entries, out / "leaderboard.md", episodes)
    return entries


def _fmt(m):
    if not m or m.get("mean") is None:
        return "n/a"
    return f"{m['mean']:.2f} ± {m['ci95']:.2f}"


def _markdown(entries, path: Path, episodes: int) -> None:
    lines = ["# gsom_env leaderboard", "",
             f"Protocol: `agents/evaluate.py` — fixed seeds ({episodes} episodes per ring length), ring lengths inside "
             "and outside each task's training range; mean ± 95 % interval over all episodes. Regenerate with "
             "`gsom-env leaderboard --out results/`.", ""]
    for task in dict.fromkeys(e["task"] for e in entries):
        rows = [e for e in entries if e["task"] == task]
        ok = sorted((e for e in rows if "metrics" in e), key=lambda e: -e["metrics"]["mean_speed_mps"]["mean"])
        lines += [f"## {task}", "", "| policy | kind | " + " | ".join(c for _, c in COLUMNS) + " |",
                  "|---|---|" + "---|" * len(COLUMNS)]
        for e in ok:
            lines.append(f"| {e['policy']} | {e['kind']} | " + " | ".join(_fmt(e["metrics"].get(k)) for k, _ in COLUMNS)
                         + " |")
        for e in rows:
            if "error" in e:
                lines.append(f"| {e['policy']} | {e['kind']} | not evaluable here: {e['error'][:120]} |" +
                             " |" * (len(COLUMNS) - 1))
        if ok:
            lengths = list(ok[0]["by_length"])
            lines += ["", "Per ring length: mean speed / speed std (m/s); uniform-flow (equilibrium) speed in the "
                      "header.", "",
                      "| policy | " + " | ".join(
                          f"{float(L):.0f} m (v_eq {ok[0]['by_length'][L]['equilibrium_speed_mps']['mean']:.2f})"
                          for L in lengths) + " |", "|---|" + "---|" * len(lengths)]
            for e in ok:
                bl = e["by_length"]
                lines.append(f"| {e['policy']} | " + " | ".join(
                    f"{bl[L]['mean_speed_mps']['mean']:.2f} / {bl[L]['speed_std_mps']['mean']:.2f}" for L in lengths)
                    + " |")
        lines.append("")
    trained = [e for e in entries if e["kind"] == "trained"]
    if trained:
        lines += ["## Trained policies: how they were made", ""]
        for e in {t["policy"]: t for t in trained}.values():
            lines.append(f"- `{e['policy']}` (trained on {e['trained_on']}): `{e['command']}`")
    path.write_text("\n".join(lines) + "\n")
