"""How reliable is the default OVM calibration search on real data? (issue 13, "Must show")

    python scripts/calibration_reliability.py --json runs/reliability.json [--seeds 10] [--ref-seeds 5]
        [--datasets openacc,cats,cats_1hz] [--data-dir DIR] [--cache runs/reliability_cache.npz]

Per dataset (OpenACC AstaZero platoons and CATS Tampa platoons at 10 Hz, CATS 2-car ACC runs at
1 Hz; the pairs exactly as ``gsom-env attributes`` / the driver-attributes study build them):

1. the default search (``CalibrationConfig()``) with ``--seeds`` seeds;
2. reference searches: ``--ref-seeds`` seeds of a much larger search (8 islands of population 100,
   1000 generations, 4 islands must agree), scipy's ``differential_evolution`` (popsize 20 x 5 = 100,
   1000 generations, polish on) once per vehicle, the paper's GA on the default islands, and a
   single DE/best/1 population (the old default's shape) with every seed;
3. best_m = the lowest J found for vehicle m by any of them; for every method and seed the share of
   vehicles with J > 1.01 best_m and the largest J / best_m;
4. identity: seed 0 of the default, every vehicle calibrated alone and in a shuffled batch, must
   give bit-identical parameters and J.

Writes one JSON object (per dataset: ``methods`` {name: {share_above_1pct per seed, pooled share,
max_ratio, seconds per run, evaluations per vehicle}}, ``identity``) and prints it.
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

from gsom_env.recon.calibrate import CalibrationConfig, _cost_arrays, calibrate_pairs, param_bounds  # noqa: E402
from gsom_env.recon.ovm_cost import pair_cost  # noqa: E402
from gsom_env.recon.pairing import extract_pairs  # noqa: E402

BIG = dict(islands=8, population=100, generations=1000, min_agree=4)


def dataset_pairs(name: str, data_dir):
    from gsom_env import datasets

    if name == "openacc":
        return extract_pairs(datasets.load_openacc(data_dir).table, resample_dt_s=0.1)
    if name == "cats":
        return extract_pairs(datasets.load_cats(data_dir).table, fill_gaps_s=2.0, resample_dt_s=0.1)
    if name == "cats_1hz":
        return extract_pairs(datasets.load_cats_1hz(data_dir).table)
    raise SystemExit(f"unknown dataset {name!r}")


def scipy_reference(pairs, seed):
    obj = np.empty(len(pairs))
    for m in range(len(pairs)):
        sub = pairs.select([m])
        arrays = _cost_arrays(sub)
        out = np.empty(1)

        def f(z, arrays=arrays, out=out):
            pair_cost(0, z.reshape(1, 5), out, *arrays)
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


def run_methods(pairs, seeds, ref_seeds, cache: dict, key: str, save) -> dict:
    plan = [
        ("default", {}, range(seeds)),
        ("single_best1bin", dict(islands=1, strategies=("best1bin",)), range(seeds)),
        ("ga", dict(method="ga"), range(seeds)),
        ("big", BIG, range(1000, 1000 + ref_seeds)),
    ]
    for name, kw, ss in plan:
        for s in ss:
            k = (key, name, s)
            if k in cache:
                continue
            t0 = time.perf_counter()
            r = calibrate_pairs(pairs, CalibrationConfig(seed=s, **kw), progress=False)
            cache[k] = {
                "obj": r.objective,
                "params": r.params,
                "seconds": time.perf_counter() - t0,
                "evals": float(r.n_evaluations.mean()),
                "converged": float(r.converged.mean()),
            }
            save()
            print(f"{key} {name} seed {s}: {cache[k]['seconds']:.1f} s", flush=True)
    k = (key, "scipy_de_pop100_g1000", 0)
    if k not in cache:
        t0 = time.perf_counter()
        cache[k] = {"obj": scipy_reference(pairs, 0), "seconds": time.perf_counter() - t0, "evals": 100.0 * 1001}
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


def summarise(runs: dict, n: int) -> dict:
    best = np.min([v["obj"] for v in runs.values()], axis=0)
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
                "evaluations_per_vehicle": [],
            },
        )
        ratio = v["obj"] / best
        m["seeds"].append(seed)
        m["share_above_1pct"].append(float(np.mean(ratio > 1.01)))
        m["vehicles_above_1pct"].append(int(np.sum(ratio > 1.01)))
        m["max_ratio"].append(float(ratio.max()))
        m["seconds"].append(float(v["seconds"]))
        m["evaluations_per_vehicle"].append(float(v["evals"]))
    for m in methods.values():
        m["pooled_share_above_1pct"] = float(np.mean(m["share_above_1pct"]))
        m["worst_share_above_1pct"] = float(np.max(m["share_above_1pct"]))
        m["worst_ratio"] = float(np.max(m["max_ratio"]))
        m["mean_seconds"] = float(np.mean(m["seconds"]))
    return {"vehicles": n, "methods": methods}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--ref-seeds", type=int, default=5)
    ap.add_argument("--datasets", default="openacc,cats,cats_1hz")
    ap.add_argument("--data-dir", default=None)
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
    for name in a.datasets.split(","):
        pairs = dataset_pairs(name, a.data_dir)
        runs = run_methods(pairs, a.seeds, a.ref_seeds, cache, name, save)
        res = summarise(runs, len(pairs))
        res["mean_samples_per_vehicle"] = float(pairs.n.mean())
        res["identity"] = identity(pairs)
        out["datasets"][name] = res
        from gsom_env.fileio import write_json_atomic

        write_json_atomic(a.json, out, default=str)
    print(json.dumps(out, indent=1, default=str))


if __name__ == "__main__":
    main()
