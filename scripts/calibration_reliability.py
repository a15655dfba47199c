"""How reliable is the default OVM calibration search? (issues 13, 24, "Must show")

    python scripts/calibration_reliability.py --json OUT [--seeds 10] [--ref-seeds 5]
        [--datasets openacc,cats,cats_1hz] [--data-dir DIR] [--cache runs/reliability_cache.npz]
        [--refs big,scipy,ga,single]

Datasets (the pairs exactly as ``gsom-env attributes`` / the driver-attributes study build them):
``openacc`` (OpenACC AstaZero, 10 Hz), ``cats`` (CATS Tampa GPS platoons, 10 Hz), ``cats_1hz``
(CATS 2-car ACC runs, 1 Hz), ``ngsim`` (the first 20 NGSIM I-80 pairs of >= 50 s, as
``bench_calibrate.py``), ``arizona`` (the Arizona ring, 30 Hz kept at 10 Hz) and ``synthetic``
(data it has never seen: 12 simulated followers with known parameters, 6 of them with the optimum
on a face or a corner of the box (tau = 20 s, beta = 0, T = 0.05 s, s0 = 1 m), measurement noise
0.2 m / 0.1 m/s).

1. the default search (``CalibrationConfig()``: the island search, then the adaptive second
   stage on hard vehicles) and its first stage alone (``non_adaptive``, ``adaptive=False``: the
   default before issue 24) with ``--seeds`` seeds each;
2. references (``--refs``): ``big`` (8 islands of population 100, 1000 generations, 4 must
   agree, no second stage; ``--ref-seeds`` seeds), ``scipy`` (``differential_evolution``,
   popsize 20 x 5 = 100, 1000 generations, polish on; once per vehicle), ``ga`` (the paper's GA on
   the default islands) and ``single`` (one DE/best/1 population), with every seed; cache entries
   of other methods (e.g. ``previous_default``, the default of an earlier version) count too;
3. best_m = the lowest J found for vehicle m by any of them (for ``synthetic`` also J at the true
   parameters); per method and seed the share of vehicles with J > 1.01 best_m and the largest
   J / best_m, pooled over seeds;
4. ``seeds_agree``: the default's seeds against the best of the default's own seeds (the same
   share and largest ratio): whether a run's answer depends on its seed;
5. identity (unless ``--no-identity``): seed 0 of the default, every vehicle calibrated alone and
   in a shuffled batch, must give bit-identical parameters and J.

Seconds are CPU seconds of one thread per run of all vehicles (``cpu_seconds``; wall seconds
``seconds``, which depend on the machine's load); ``time_ratio_to_non_adaptive`` is the default's
CPU time over its first stage's, measured in the same run. Writes one JSON object (per dataset:
``methods`` {name: {share_above_1pct per seed, pooled_share_above_1pct, worst_ratio,
mean_seconds, mean_cpu_seconds, evaluations_per_vehicle, hard_vehicles}}, ``seeds_agree``,
``time_ratio_to_non_adaptive``, ``identity``) and prints it; beside it the same as markdown tables
(``OUT`` with ``.md``) and J / best of every vehicle-seed per method (``.png``).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from scipy.optimize import differential_evolution  # noqa: E402

from gsom_env.recon.calibrate import CalibrationConfig, _cost_arrays, calibrate_pairs, cost_law_args, param_bounds  # noqa: E402
from gsom_env.recon.law_cost import pair_cost  # noqa: E402
from gsom_env.recon.pairing import extract_pairs  # noqa: E402

BIG = dict(islands=8, population=100, generations=1000, min_agree=4, adaptive=False)


SYNTHETIC_TRUE = np.array(
    [
        (1.2, 0.4, 3.0, 1.2, 20.0),
        (0.8, 0.8, 5.0, 0.9, 24.0),
        (2.0, 0.2, 2.0, 1.5, 15.0),
        (0.6, 0.5, 4.0, 1.0, 22.0),
        (3.0, 1.5, 8.0, 0.6, 18.0),
        (1.5, 0.05, 6.0, 2.0, 16.0),
        (20.0, 0.0, 3.0, 1.0, 15.0),  # corner: tau upper, beta lower
        (1.0, 0.0, 1.0, 1.2, 20.0),  # corner: beta lower, s0 lower
        (0.9, 0.3, 4.0, 0.05, 19.0),  # face: T lower
        (20.0, 0.6, 5.0, 1.1, 21.0),  # face: tau upper
        (2.5, 0.0, 2.0, 0.05, 17.0),  # corner: beta, T lower
        (1.1, 5.0, 3.0, 1.3, 23.0),  # face: beta upper
    ]
)


def dataset_pairs(name: str, data_dir):
    """(pairs, the J of known parameters or None)."""
    from gsom_env import datasets

    if name == "openacc":
        return extract_pairs(datasets.load_openacc(data_dir).table, resample_dt_s=0.1), None
    if name == "cats":
        return extract_pairs(datasets.load_cats(data_dir).table, fill_gaps_s=2.0, resample_dt_s=0.1), None
    if name == "cats_1hz":
        return extract_pairs(datasets.load_cats_1hz(data_dir).table), None
    if name == "ngsim":
        p = extract_pairs(datasets.load_ngsim_pairs(data_dir).table, min_duration_s=50)
        return p.select(np.arange(min(20, len(p)))), None
    if name == "arizona":
        d = datasets.load_arizona_ring(data_dir, resample_hz=10)
        return extract_pairs(d.table), None
    if name == "synthetic":
        from gsom_env.micro.synthetic import synthetic_pairs_table
        from gsom_env.recon.calibrate import objectives

        table = synthetic_pairs_table(
            SYNTHETIC_TRUE, duration_s=120.0, position_noise_m=0.2, speed_noise_mps=0.1, seed=5
        )
        pairs = extract_pairs(table)
        order = [int(str(f)[1:]) for f in pairs.follower_id]
        return pairs, objectives(pairs, SYNTHETIC_TRUE[order][:, None, :])[:, 0]
    raise SystemExit(f"unknown dataset {name!r}")


def scipy_reference(pairs, seed):
    obj = np.empty(len(pairs))
    law_args = cost_law_args("ovm")
    for m in range(len(pairs)):
        sub = pairs.select([m])
        arrays = _cost_arrays(sub)
        out = np.empty(1)

        def f(z, arrays=arrays, out=out, law_args=law_args):
            pair_cost(*law_args, 0, z.reshape(1, 5), out, *arrays)
            return float(out[0])

        r = differential_evolution(
            f, param_bounds(sub.dt_s[0]), maxiter=1000, popsize=20, tol=0, atol=0, polish=True, seed=seed + 1000 * m
        )
        obj[m] = r.fun
    return obj


def save_cache(path: Path, cache: dict) -> None:
    """The cache {(dataset, method, seed): {field: number or array}} as one .npz (atomic, no pickle)."""
    import io

    from gsom_env.fileio import write_bytes_atomic

    buf = io.BytesIO()
    np.savez(buf, **{f"{k0}|{k1}|{k2}|{f}": np.asarray(v) for (k0, k1, k2), d in cache.items() for f, v in d.items()})
    write_bytes_atomic(path, buf.getvalue())


def load_cache(path: Path) -> dict:
    """What :func:`save_cache` wrote (read with ``allow_pickle=False``)."""
    cache: dict = {}
    with np.load(path, allow_pickle=False) as z:
        for name in z.files:
            k0, k1, k2, f = name.split("|")
            v = z[name]
            cache.setdefault((k0, k1, int(k2)), {})[f] = float(v) if v.ndim == 0 else v
    return cache


def run_methods(pairs, seeds, ref_seeds, cache: dict, key: str, save, refs) -> dict:
    plan = [("default", {}, range(seeds)), ("non_adaptive", dict(adaptive=False), range(seeds))]
    if "single" in refs:
        plan.append(("single_best1bin", dict(islands=1, strategies=("best1bin",), adaptive=False), range(seeds)))
    if "ga" in refs:
        plan.append(("ga", dict(method="ga", adaptive=False), range(seeds)))
    if "big" in refs:
        plan.append(("big", BIG, range(1000, 1000 + ref_seeds)))
    calibrate_pairs(pairs.select([0]), CalibrationConfig(generations=2), progress=False)  # compile
    for name, kw, ss in plan:
        for s in ss:
            k = (key, name, s)
            if k in cache:
                continue
            t0, c0 = time.perf_counter(), time.process_time()
            r = calibrate_pairs(pairs, CalibrationConfig(seed=s, **kw), progress=False)
            cache[k] = {
                "obj": r.objective,
                "params": r.params,
                "seconds": time.perf_counter() - t0,
                "cpu_seconds": time.process_time() - c0,
                "evals": float(r.n_evaluations.mean()),
                "converged": float(r.converged.mean()),
                "hard": float((r.n_stage2 > 0).sum()),
            }
            save()
            print(f"{key} {name} seed {s}: {cache[k]['cpu_seconds']:.1f} cpu-s", flush=True)
    k = (key, "scipy_de_pop100_g1000", 0)
    if "scipy" in refs and k not in cache:
        t0, c0 = time.perf_counter(), time.process_time()
        cache[k] = {
            "obj": scipy_reference(pairs, 0),
            "seconds": time.perf_counter() - t0,
            "cpu_seconds": time.process_time() - c0,
            "evals": 100.0 * 1001,
        }
        save()
        print(f"{key} scipy: {cache[k]['seconds']:.1f} s", flush=True)
    return {k[1:]: v for k, v in cache.items() if k[0] == key}


def identity(pairs) -> dict:
    cfg = CalibrationConfig(seed=0)
    batch = calibrate_pairs(pairs, cfg, progress=False)
    perm = np.random.default_rng(7).permutation(len(pairs))
    shuffled = calibrate_pairs(pairs.select(perm), cfg, progress=False)
    alone_p = np.empty_like(batch.params)
    alone_j = np.empty_like(batch.objective)
    for m in range(len(pairs)):
        r = calibrate_pairs(pairs.select([m]), cfg, progress=False)
        alone_p[m], alone_j[m] = r.params[0], r.objective[0]
    inv = np.argsort(perm)
    return {
        "vehicles": len(pairs),
        "alone_equals_batch": bool(np.array_equal(alone_p, batch.params) and np.array_equal(alone_j, batch.objective)),
        "shuffled_equals_batch": bool(
            np.array_equal(shuffled.params[inv], batch.params)
            and np.array_equal(shuffled.objective[inv], batch.objective)
        ),
        "max_abs_param_diff_alone": float(np.abs(alone_p - batch.params).max()),
    }


def _share(obj: np.ndarray, best: np.ndarray) -> tuple[float, float, int]:
    ratio = obj / best
    return float(np.mean(ratio > 1.01)), float(ratio.max()), int(np.sum(ratio > 1.01))


def summarise(runs: dict, n: int, known=None) -> dict:
    """Per method: share above 1.01 x best (per seed, pooled), largest ratio, time, evaluations;
    the default's seed agreement and its CPU time over the first stage's."""
    objs = [v["obj"] for v in runs.values()] + ([known] if known is not None else [])
    best = np.min(objs, axis=0)
    methods: dict = {}
    for (name, seed), v in sorted(runs.items(), key=lambda kv: (kv[0][0], kv[0][1])):
        m = methods.setdefault(
            name,
            {
                "seeds": [],
                "share_above_1pct": [],
                "vehicles_above_1pct": [],
                "max_ratio": [],
                "seconds": [],
                "cpu_seconds": [],
                "evaluations_per_vehicle": [],
                "hard_vehicles": [],
            },
        )
        share, mx, k = _share(v["obj"], best)
        m["seeds"].append(seed)
        m["share_above_1pct"].append(share)
        m["vehicles_above_1pct"].append(k)
        m["max_ratio"].append(mx)
        m["seconds"].append(float(v["seconds"]))
        m["cpu_seconds"].append(float(v.get("cpu_seconds", v["seconds"])))
        m["evaluations_per_vehicle"].append(float(v["evals"]))
        m["hard_vehicles"].append(float(v.get("hard", 0.0)))
    for m in methods.values():
        m["pooled_share_above_1pct"] = float(np.mean(m["share_above_1pct"]))
        m["worst_share_above_1pct"] = float(np.max(m["share_above_1pct"]))
        m["worst_ratio"] = float(np.max(m["max_ratio"]))
        m["mean_seconds"] = float(np.mean(m["seconds"]))
        m["mean_cpu_seconds"] = float(np.mean(m["cpu_seconds"]))
    out: dict = {"vehicles": n, "methods": methods}
    own = [v["obj"] for (name, _), v in runs.items() if name == "default"]
    if own:
        own_best = np.min(own, axis=0)
        shares = [_share(o, own_best) for o in own]
        out["seeds_agree"] = {
            "pooled_share_above_1pct": float(np.mean([a for a, _, _ in shares])),
            "worst_ratio": float(np.max([b for _, b, _ in shares])),
            "seeds": len(own),
        }
    if "default" in methods and "non_adaptive" in methods:
        out["time_ratio_to_non_adaptive"] = (
            methods["default"]["mean_cpu_seconds"] / methods["non_adaptive"]["mean_cpu_seconds"]
        )
    if known is not None:
        out["share_of_best_at_true_parameters"] = float(np.mean(best >= known * (1 - 1e-12)))
    return out


def markdown(out: dict) -> str:
    """The JSON as markdown tables: per dataset and method the pooled share of vehicle-seeds above
    1.01 x best (worst seed), the largest J / best, CPU and wall seconds per run of all vehicles,
    evaluations per vehicle and second-stage vehicles; then seed agreement, time ratio, identity."""
    lines = [
        "# Calibration reliability (`scripts/calibration_reliability.py`)",
        "",
        "best = the lowest J any method found for the vehicle (methods and seeds below, plus any cached "
        "ones); share = vehicle-seeds with J > 1.01 x best, pooled over the seeds (the worst seed in "
        f"brackets); seconds per run of all vehicles, one thread (NUMBA_NUM_THREADS={out['numba_threads']}).",
        "",
    ]
    for name, d in out["datasets"].items():
        lines += [
            f"## {name} ({d['vehicles']} vehicles, {d['mean_samples_per_vehicle']:.0f} samples per vehicle)",
            "",
            "| method | seeds | share above 1.01 x best | max J / best | CPU s / run | wall s / run "
            "| evaluations / vehicle | vehicles given the second stage |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for m, v in d["methods"].items():
            lines.append(
                f"| {m} | {len(v['seeds'])} | {100 * v['pooled_share_above_1pct']:.1f} % "
                f"({100 * v['worst_share_above_1pct']:.1f} %) | {v['worst_ratio']:.3f} | {v['mean_cpu_seconds']:.2f} "
                f"| {v['mean_seconds']:.2f} | {np.mean(v['evaluations_per_vehicle']):.0f} "
                f"| {np.mean(v['hard_vehicles']):.1f} |"
            )
        lines.append("")
        if "seeds_agree" in d:
            sa = d["seeds_agree"]
            lines.append(
                f"- seeds of the default against the best of its own {sa['seeds']} seeds: "
                f"{100 * sa['pooled_share_above_1pct']:.1f} % above 1.01 x, max ratio {sa['worst_ratio']:.3f}"
            )
        if "time_ratio_to_non_adaptive" in d:
            lines.append(f"- default / first stage alone, CPU time: {d['time_ratio_to_non_adaptive']:.2f}x")
        ident = d.get("identity")
        if isinstance(ident, dict):
            lines.append(
                f"- identity (seed 0): alone = batch {ident['alone_equals_batch']}, shuffled = batch "
                f"{ident['shuffled_equals_batch']}"
            )
        else:
            lines.append(f"- identity: {ident}")
        lines.append("")
    return "\n".join(lines)


def plot_ratios(ratios: dict, path: Path) -> None:
    """J / best of every vehicle-seed per method, sorted, one panel per dataset (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(ratios), figsize=(5 * len(ratios), 3.6), squeeze=False)
    for ax, (name, by_method) in zip(axes[0], ratios.items()):
        for m, r in by_method.items():
            r = np.sort(r)[::-1]
            ax.plot(np.arange(1, r.size + 1) / r.size, r, label=m, lw=1.2)
        ax.axhline(1.01, color="0.5", lw=0.8, ls="--")
        ax.set_yscale("log")
        ax.set_xscale("log")
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("share of vehicle-seeds")
        ax.set_ylabel("J / best")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--ref-seeds", type=int, default=5)
    ap.add_argument("--datasets", default="openacc,cats,cats_1hz")
    ap.add_argument("--data-dir", default=None)
    ap.add_argument("--refs", default="big,scipy,ga,single", help="reference methods to run (comma-separated)")
    ap.add_argument(
        "--identity",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="check that seed 0 of the default gives bit-identical results alone, in the batch and shuffled "
        "(costs about 3 runs of the default)",
    )
    ap.add_argument(
        "--cache",
        type=Path,
        default=None,
        help="resume from / save partial results here (.npz of the numbers this script wrote; no pickle)",
    )
    a = ap.parse_args()
    cache = load_cache(a.cache) if a.cache and a.cache.exists() else {}

    def save():
        if a.cache:
            save_cache(a.cache, cache)

    out = {
        "config_default": CalibrationConfig().__dict__,
        "config_big": BIG,
        "numba_threads": int(os.environ["NUMBA_NUM_THREADS"]),
        "datasets": {},
    }
    from gsom_env.fileio import atomic_path, write_json_atomic, write_text_atomic

    ratios: dict = {}
    for name in a.datasets.split(","):
        pairs, known = dataset_pairs(name, a.data_dir)
        runs = run_methods(pairs, a.seeds, a.ref_seeds, cache, name, save, set(a.refs.split(",")))
        res = summarise(runs, len(pairs), known)
        res["mean_samples_per_vehicle"] = float(pairs.n.mean())
        res["identity"] = identity(pairs) if a.identity else "not run (--no-identity)"
        out["datasets"][name] = res
        best = np.min([v["obj"] for v in runs.values()] + ([known] if known is not None else []), axis=0)
        ratios[name] = {}
        for (method, _), v in sorted(runs.items()):
            ratios[name].setdefault(method, []).extend(list(v["obj"] / best))
        write_json_atomic(a.json, out, default=str)
    write_text_atomic(a.json.with_suffix(".md"), markdown(out))
    with atomic_path(a.json.with_suffix(".png")) as tmp:
        plot_ratios({k: {m: np.array(r) for m, r in v.items()} for k, v in ratios.items()}, tmp)
    print(json.dumps(out, indent=1, default=str))


if __name__ == "__main__":
    main()
