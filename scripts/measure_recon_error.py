"""The env's reconstruction errors under uncontrolled traffic, with intervals (docs/env.md).

    python scripts/measure_recon_error.py --json results/recon_error/recon_error.json [--seeds 10]

Per task (sugiyama22: identical drivers; hetero, ngsim_ring: heterogeneous ones; flow_ring22:
identical IDM drivers) and in-range ring length, ``--seeds`` episodes of ``human`` traffic on the
development seeds (100, 101, ...): ``recon_error`` (predictive: V(rho, omega_pred), the drivers
present at their own equilibrium speed, no speeds of the scored cell), ``recon_error_1d`` (the
population FD V_pop(rho)) and ``recon_error_oracle`` (DESIGN 2.5's omega from the cell's own speeds,
a consistency check), each the episode's E_FD (%); the mean and 95 % interval over episodes, and
the paired difference recon_error - recon_error_1d (same episodes) with its interval. Pooled over a
task's lengths as well. Writes JSON and a markdown table next to it.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.evaluate import run_episodes  # noqa: E402
from agents.protocol import DEV_SEEDS, LENGTHS, aggregate_values  # noqa: E402
from gsom_env.fileio import write_json_atomic, write_text_atomic  # noqa: E402

KEYS = ("recon_error", "recon_error_1d", "recon_error_oracle", "driver_heterogeneity_mps", "speed_std_mps")
TASKS = ("sugiyama22", "flow_ring22", "hetero", "ngsim_ring")


def run_task(task: str, seeds: list[int]) -> list[dict]:
    """The protocol's episodes (agents.evaluate.run_episodes) of ``human`` traffic: every AV slot
    drives as its own human driver, so the ring is uncontrolled."""
    jobs = [("in_range", float(L), s) for L in LENGTHS[task]["in_range"] for s in seeds]
    eps = run_episodes(task, "human", jobs, {})
    return [
        {"ring_length_m": e["ring_length_m"], "seed": e["seed"], "collision": e["collision"], **{k: e[k] for k in KEYS}}
        for e in eps
    ]


def summarise(eps: list[dict]) -> dict:
    res = {k: aggregate_values([e[k] for e in eps if e[k] is not None]) for k in KEYS}
    pairs = [
        e["recon_error"] - e["recon_error_1d"] for e in eps if e["recon_error"] is not None and e["recon_error_1d"]
    ]
    res["diff_pred_minus_1d"] = aggregate_values(pairs)
    rel = [
        (e["recon_error"] - e["recon_error_1d"]) / e["recon_error_1d"]
        for e in eps
        if e["recon_error"] is not None and e["recon_error_1d"]
    ]
    res["relative_diff"] = aggregate_values(rel)
    res["episodes"] = len(eps)
    res["collisions"] = int(sum(bool(e["collision"]) for e in eps))
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", required=True, help="output JSON path (a markdown table is written beside it)")
    ap.add_argument("--seeds", type=int, default=10, help="development seeds per ring length (default 10)")
    ap.add_argument("--tasks", default=",".join(TASKS))
    a = ap.parse_args()
    seeds = list(DEV_SEEDS[: a.seeds])
    result: dict = {"seeds": seeds, "policy": "human", "tasks": {}}
    t0 = time.time()
    for task in a.tasks.split(","):
        eps = run_task(task, seeds)
        by_len = {str(L): summarise([e for e in eps if e["ring_length_m"] == L]) for L in LENGTHS[task]["in_range"]}
        result["tasks"][task] = {"by_length": by_len, "pooled": summarise(eps), "episodes": eps}
        print(f"{task}: {len(eps)} episodes ({time.time() - t0:.0f} s)", flush=True)
    result["seconds"] = time.time() - t0
    out = Path(a.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out, result)
    lines = [
        "| task | ring length (m) | recon_error (%) | recon_error_1d (%) | recon_error_oracle (%) | pred - 1d (%) | driver heterogeneity (m/s) | episodes |",
        "|---|---|---|---|---|---|---|---|",
    ]
    f = lambda d: "n/a" if d["mean"] is None else f"{d['mean']:.2f} ± {d['ci95']:.2f}"  # noqa: E731
    for task, r in result["tasks"].items():
        for L, s in [*r["by_length"].items(), ("pooled", r["pooled"])]:
            lines.append(
                f"| {task} | {L} | {f(s['recon_error'])} | {f(s['recon_error_1d'])} | {f(s['recon_error_oracle'])} | "
                f"{f(s['diff_pred_minus_1d'])} | {f(s['driver_heterogeneity_mps'])} | {s['episodes']} |"
            )
    write_text_atomic(out.with_suffix(".md"), "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
