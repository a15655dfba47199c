"""Batched multi-start OVM calibration vs scipy.optimize.differential_evolution, per vehicle.

    python scripts/bench_calibrate.py --json [--vehicles 20] [--data-dir DIR] [--seed 0]

Vehicles: the first --vehicles NGSIM I-80 car-following pairs of at least 50 s (real data, the
registry's ``ngsim_i80_cf_pairs``: ``gsom-env data fetch ngsim_i80_cf_pairs``) or, where that is
absent, synthetic pairs with measurement noise. Both searches minimise the same objective J
(DESIGN 2.2, the compiled rollout ``gsom_env.recon.law_cost.pair_cost``) over the same box:

- ours: ``calibrate_pairs`` with its defaults (4 islands of population 50, at most 500
  generations each, DE/best/1 and DE/rand/1 islands, CMA-ES polish, restarts until two islands
  agree), all vehicles in one call, one thread (NUMBA_NUM_THREADS=1);
- the paper's GA on the same islands (``--method ga``), for the record;
- scipy: ``differential_evolution`` (best1bin, popsize 10 x 5 = 50, maxiter 500, tol 0 so it runs
  every generation, polish off), one vehicle at a time, with a lean objective (the compiled
  rollout called directly on precomputed arrays, no per-call preparation).

Prints one JSON object: per method vehicles/s, mean J and seconds; ``speedup`` (ours vs scipy,
vehicles per second); ``per_vehicle`` (J of ours, scipy and the GA, and ours / scipy);
``ours_equal_or_better_every_vehicle`` (ours <= scipy x (1 + 1e-9) on every vehicle),
``n_vehicles_worse`` and ``max_ratio_ours_to_scipy``.
"""

import argparse
import json
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from scipy.optimize import differential_evolution  # noqa: E402

from gsom_env.recon.calibrate import CalibrationConfig, _cost_arrays, calibrate_pairs, cost_law_args, param_bounds  # noqa: E402
from gsom_env.recon.law_cost import pair_cost  # noqa: E402
from gsom_env.recon.pairing import extract_pairs  # noqa: E402

EQUAL_RTOL = 1e-9


def load_pairs(n, data_dir=None):
    try:
        from gsom_env.datasets import load_ngsim_pairs

        d = load_ngsim_pairs(data_dir)
        pairs = extract_pairs(d.table, min_duration_s=50)
        source = "ngsim_i80_cf_pairs"
    except FileNotFoundError:
        from gsom_env.micro.synthetic import synthetic_pairs_table

        rng = np.random.default_rng(0)
        true = np.column_stack(
            [
                rng.uniform(0.5, 2, n),
                rng.uniform(0.1, 0.9, n),
                rng.uniform(2, 6, n),
                rng.uniform(0.8, 1.6, n),
                rng.uniform(14, 24, n),
            ]
        )
        pairs = extract_pairs(
            synthetic_pairs_table(true, duration_s=65.0, position_noise_m=0.3, speed_noise_mps=0.2, seed=1)
        )
        source = "synthetic (noisy)"
    return pairs.select(np.arange(min(n, len(pairs)))), source


def scipy_de(sub, generations, seed):
    """scipy's DE on one pair with the compiled objective on precomputed arrays."""
    arrays = _cost_arrays(sub)
    law_args = cost_law_args("ovm")
    out = np.empty(1)

    def f(z):
        pair_cost(*law_args, 0, z.reshape(1, 5), out, *arrays)
        return float(out[0])

    r = differential_evolution(
        f, param_bounds(sub.dt_s[0]), maxiter=generations, popsize=10, tol=0, atol=0, polish=False, seed=seed
    )
    return float(r.fun)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print one JSON object (always on; kept for the contract)")
    ap.add_argument("--vehicles", type=int, default=20)
    ap.add_argument("--generations", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--data-dir",
        default=None,
        help="folder holding ngsim_i80_cf_pairs/ (default: $GSOM_ENV_DATA or the user cache)",
    )
    a = ap.parse_args()
    pairs, source = load_pairs(a.vehicles, a.data_dir)
    calibrate_pairs(pairs.select([0]), CalibrationConfig(generations=2), progress=False)  # compile
    calibrate_pairs(pairs.select([0]), CalibrationConfig(generations=2, method="ga"), progress=False)
    scipy_de(pairs.select([0]), 1, 0)
    out = {
        "source": source,
        "vehicles": len(pairs),
        "generations": a.generations,
        "population": 50,
        "mean_samples_per_vehicle": float(pairs.n.mean()),
        "numba_threads": int(os.environ["NUMBA_NUM_THREADS"]),
    }
    results = {}
    for name, method in (("ours", "de"), ("ga", "ga")):
        cfg = CalibrationConfig(method=method, generations=a.generations, seed=a.seed)
        t0 = time.perf_counter()
        res = calibrate_pairs(pairs, cfg, progress=False)
        el = time.perf_counter() - t0
        results[name] = res.objective
        out[name] = {
            "method": f"{cfg.islands} islands, {method}",
            "vehicles_per_s": len(pairs) / el,
            "objective": float(res.objective.mean()),
            "seconds": el,
            "evaluations_per_vehicle": float(res.n_evaluations.mean()),
            "converged_share": float(res.converged.mean()),
        }
    t0 = time.perf_counter()
    results["scipy_de"] = np.array([scipy_de(pairs.select([m]), a.generations, a.seed + m) for m in range(len(pairs))])
    el = time.perf_counter() - t0
    out["scipy_de"] = {
        "method": "scipy best1bin, popsize 10 (50), one vehicle at a time, compiled objective",
        "vehicles_per_s": len(pairs) / el,
        "objective": float(results["scipy_de"].mean()),
        "seconds": el,
        "evaluations_per_vehicle": 50.0 * (a.generations + 1),
    }
    out["speedup"] = out["ours"]["vehicles_per_s"] / out["scipy_de"]["vehicles_per_s"]
    ratio = results["ours"] / results["scipy_de"]
    worse = results["ours"] > results["scipy_de"] * (1 + EQUAL_RTOL)
    out["per_vehicle"] = [
        {"vehicle_id": str(v), "ours": float(o), "scipy_de": float(s), "ga": float(g), "ours_over_scipy": float(r)}
        for v, o, s, g, r in zip(pairs.follower_id, results["ours"], results["scipy_de"], results["ga"], ratio)
    ]
    out["ours_equal_or_better_every_vehicle"] = bool(not worse.any())
    out["n_vehicles_worse"] = int(worse.sum())
    out["max_ratio_ours_to_scipy"] = float(ratio.max())
    out["n_vehicles_ga_worse_than_scipy_1pct"] = int((results["ga"] > 1.01 * results["scipy_de"]).sum())
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
