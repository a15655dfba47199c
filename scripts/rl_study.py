"""The learned-policy study: the committed recipe with several training seeds, and its ablation.

    python scripts/rl_study.py seeds --seeds 0 1 2 --out runs/rl_seeds [--json OUT]
    python scripts/rl_study.py ablation --out runs/rl_ablation [--timesteps 1000000] [--json OUT]

``seeds`` trains the recipe of :mod:`agents.recipes` (``SUGIYAMA22``) once per seed (each run is
the one command ``agents.recipes.command(...)`` prints) and evaluates every run under the protocol
on the test seeds, next to ``pi_saturation`` and ``human``; per in-range length it marks whether
the run beats PI on mean speed (>=) and on speed std (<=). ``ablation`` trains each variant of
``ABLATIONS`` (one seed) and evaluates it on the development seeds (100-109), so the design choices
were made without the test seeds. Both write ``study.json``, ``study.md`` (the tables) and
``learning_curves.png`` (eval return on development seeds against env steps) under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agents.evaluate import evaluate  # noqa: E402
from agents.protocol import DEV_SEEDS, LENGTHS, PROTOCOL_VERSION, TEST_SEEDS  # noqa: E402
from agents.recipes import ABLATIONS, SUGIYAMA22, command, train_config  # noqa: E402
from agents.train import train  # noqa: E402
from gsom_env.fileio import atomic_path, write_json_atomic, write_text_atomic  # noqa: E402

IN_RANGE = LENGTHS["sugiyama22"]["in_range"]


def _summary(res: dict) -> dict:
    bl = res["by_length"]
    return {
        "primary_score": res["primary_score"],
        "generalization_score": res["generalization_score"],
        "safe": res["safe"],
        "safety_class": res.get("safety_class"),
        "safety": res.get("safety"),
        "collision_episodes": res["collision_episodes"],
        "by_length": {
            L: {
                "mean_speed_mps": b["mean_speed_mps"]["mean"],
                "speed_std_mps": b["speed_std_mps"]["mean"],
                "equilibrium_speed_mps": b["equilibrium_speed_mps"]["mean"],
            }
            for L, b in bl.items()
        },
    }


def _train(recipe, seed, out: Path, timesteps=None) -> dict:
    r = dict(recipe)
    if timesteps:
        r["timesteps"] = int(timesteps)
    cmd = command(r, seed=seed, out=str(out))
    t0 = time.perf_counter()
    s = train(train_config(r, seed=seed), out, progress=False, command=cmd)
    return {
        "command": cmd,
        "timesteps": s["timesteps"],
        "env_steps": s["timesteps"] * r["env_config"].get("action_repeat", 1),
        "wall_time_s": time.perf_counter() - t0,
    }


def _curves(runs: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, folder in runs.items():
        ev = Path(folder) / "eval" / "evaluations.npz"
        if ev.exists():
            d = np.load(ev, allow_pickle=False)
            rep = json.loads((Path(folder) / "config.json").read_text())["env_config"].get("action_repeat", 1)
            ax.plot(d["timesteps"] * rep / 1e6, d["results"].mean(axis=1), "o-", ms=3, label=name)
    ax.set_xlabel("env steps (millions, 0.1 s each)")
    ax.set_ylabel("eval return, development seeds")
    ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def _row(name, s, ref=None):
    cells = []
    for L in (str(x) for x in IN_RANGE):
        b = s["by_length"][L]
        mark = ""
        if ref is not None:
            r = ref["by_length"][L]
            mark = (" ✓" if b["mean_speed_mps"] >= r["mean_speed_mps"] else " ✗") + (
                "✓" if b["speed_std_mps"] <= r["speed_std_mps"] else "✗"
            )
        cells.append(f"{b['mean_speed_mps']:.2f} / {b['speed_std_mps']:.2f}{mark}")
    out = [s["by_length"][str(x)] for x in LENGTHS["sugiyama22"]["out_of_range"]]
    cells += [f"{b['mean_speed_mps']:.2f} / {b['speed_std_mps']:.2f}" for b in out]
    return (
        f"| {name} | {s['primary_score']:.3f} | {s['generalization_score']:.3f} | "
        f"{s.get('safety_class') or ('safe' if s['safe'] else 'NO')} | " + " | ".join(cells) + " |"
    )


def _table(title, rows, note):
    lens = list(IN_RANGE) + list(LENGTHS["sugiyama22"]["out_of_range"])
    head = (
        "| run | primary score | generalization | safety class | " + " | ".join(f"{L:.0f} m" for L in lens) + " |\n"
        "|---|---|---|---|" + "---|" * len(lens)
    )
    return f"## {title}\n\n{note}\n\n{head}\n" + "\n".join(rows) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("mode", choices=["seeds", "ablation"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--timesteps", type=int, default=None, help="decisions per run (default: the recipe's)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--reuse", action="store_true", help="re-evaluate runs already trained in --out (same recipe)")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    result = {"recipe": SUGIYAMA22, "mode": a.mode, "runs": {}}
    if a.mode == "seeds":
        lengths, seeds, seed_set = LENGTHS["sugiyama22"], TEST_SEEDS, "test (1000-1009)"
        jobs = {f"seed {s}": (SUGIYAMA22, s) for s in a.seeds}
    else:
        lengths, seeds, seed_set = LENGTHS["sugiyama22"], DEV_SEEDS[:10], "development (100-109)"
        jobs = {name: (recipe, 0) for name, recipe in ABLATIONS.items()}
    ev = lambda p: _summary(evaluate("sugiyama22", p, lengths=lengths, seeds=seeds, progress=False))  # noqa: E731
    base = {"pi_saturation": ev("pi_saturation"), "human": ev("human")}
    folders = {}
    for name, (recipe, seed) in jobs.items():
        folder = a.out / name.replace(" ", "_").replace("/", "_").replace("(", "").replace(")", "")
        print(f"training {name} -> {folder}", flush=True)
        done = folder / "train_summary.json"
        run_file = folder / "study_run.json"
        same = (
            a.reuse
            and done.exists()
            and run_file.exists()
            and json.loads(run_file.read_text()).get("command")
            == command({**recipe, "timesteps": int(a.timesteps or recipe["timesteps"])}, seed=seed, out=str(folder))
        )
        if same:  # a finished run of this very command: evaluate it again without retraining
            info = json.loads(run_file.read_text())
        else:
            info = _train(recipe, seed, folder, a.timesteps)
            write_json_atomic(folder / "study_run.json", info)
        info["eval"] = ev(str(folder))
        if a.mode == "seeds":  # the development-seed score: what picks the committed seed (never the test seeds)
            dev = evaluate("sugiyama22", str(folder), lengths=lengths, seeds=DEV_SEEDS[:10], progress=False)
            info["dev_primary_score"] = dev["primary_score"]
            info["dev_safety_class"] = dev.get("safety_class")
        result["runs"][name] = info
        folders[name] = folder
        write_json_atomic(a.out / "study.json", {**result, "baselines": base, "seed_set": seed_set})
    result.update({"baselines": base, "seed_set": seed_set})
    pi = base["pi_saturation"]
    rows = [_row(n, r["eval"], pi) for n, r in result["runs"].items()]
    rows += [_row(n, s) for n, s in base.items()]
    note = (
        f"Protocol {PROTOCOL_VERSION} on the {seed_set} seeds, mean speed / speed std (m/s) per ring length; ✓/✗ after a run: "
        "mean speed >= PI with saturation's and speed std <= PI's at that length. Training: "
        + "; ".join(
            f"{n}: {r['env_steps'] / 1e6:.1f} M env steps, {r['wall_time_s'] / 60:.1f} min"
            for n, r in result["runs"].items()
        )
    )
    if a.mode == "seeds":
        note += ". Development-seed (100-109) primary scores, which pick the committed seed: " + ", ".join(
            f"{n} {r['dev_primary_score']:.3f} ({r['dev_safety_class']})" for n, r in result["runs"].items()
        )
    md = _table("Learned policy vs classic controllers" if a.mode == "seeds" else "Ablation", rows, note)
    md += "\nCommands:\n\n" + "\n".join(f"- {n}: `{r['command']}`" for n, r in result["runs"].items()) + "\n"
    md += "\n![learning curves](learning_curves.png)\n"
    write_text_atomic(a.out / "study.md", md)
    _curves(folders, a.out / "learning_curves.png")
    write_json_atomic(a.out / "study.json", result)
    if a.json:
        write_json_atomic(a.json, result)
    print(md)


if __name__ == "__main__":
    main()
