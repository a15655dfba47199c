"""Batched OVM calibration vs scipy.optimize.differential_evolution (same objective, same budget).

    python scripts/bench_calibrate.py --json [--vehicles 20] [--generations 500]

Vehicles: the first --vehicles NGSIM I-80 car-following pairs (../shared/data, real data) or,
where the data is absent, synthetic pairs. Both searches get the same generations and
population (scipy: popsize 10 x 5 parameters = 50, tol = 0 so it runs every generation,
polish off since ours does not polish) and the same objective function (the compiled rollout
of gsom_env.recon.calibrate, called once per candidate by scipy). Ours calibrates all vehicles
in one batched run. Prints {"ours": {...}, "scipy_de": {...}, "ga": {...}, "speedup": ...}.
"""

import argparse
import json
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from scipy.optimize import differential_evolution  # noqa: E402

from gsom_env.recon.calibrate import CalibrationConfig, calibrate_pairs, objectives, param_bounds  # noqa: E402
from gsom_env.recon.pairing import extract_pairs  # noqa: E402


def load_pairs(n):
    try:
        from gsom_env.datasets import load_ngsim_pairs

        d = load_ngsim_pairs()
        pairs = extract_pairs(d.table, min_duration_s=50)
        source = "ngsim_i80_cf_pairs"
    except FileNotFoundError:
        from gsom_env.micro.synthetic import synthetic_pairs_table

        rng = np.random.default_rng(0)
        true = np.column_stack([rng.uniform(0.5, 2, n), rng.uniform(0.1, 0.9, n), rng.uniform(2, 6, n),
                                rng.uniform(0.8, 1.6, n), rng.uniform(14, 24, n)])
        pairs = extract_pairs(synthetic_pairs_table(true, duration_s=65.0))
        source = "synthetic"
    return pairs.select(np.arange(min(n, len(pairs)))), source


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print one JSON object (always on; kept for the contract)")
    ap.add_argument("--vehicles", type=int, default=20)
    ap.add_argument("--generations", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    pairs, source = load_pairs(a.vehicles)
    warm = calibrate_pairs(pairs.select([0]), CalibrationConfig(generations=2), progress=False)  # compile
    del warm
    out = {"source": source, "vehicles": len(pairs), "generations": a.generations, "population": 50,
           "mean_samples_per_vehicle": float(pairs.n.mean())}
    for name, method in (("ours", "de"), ("ga", "ga")):
        t0 = time.perf_counter()
        res = calibrate_pairs(pairs, CalibrationConfig(method=method, generations=a.generations, seed=a.seed),
                              progress=False)
        el = time.perf_counter() - t0
        out[name] = {"method": f"batched {method}", "vehicles_per_s": len(pairs) / el,
                     "objective": float(res.objective.mean()), "seconds": el}
    t0 = time.perf_counter()
    objs = []
    for m in range(len(pairs)):
        sub = pairs.select([m])
        r = differential_evolution(lambda z: float(objectives(sub, z[None, None, :])[0, 0]), param_bounds(sub.dt_s[0]),
                                   maxiter=a.generations, popsize=10, tol=0, atol=0, polish=False, seed=a.seed + m)
        objs.append(r.fun)
    el = time.perf_counter() - t0
    out["scipy_de"] = {"method": "scipy best1bin, one vehicle at a time", "vehicles_per_s": len(pairs) / el,
                       "objective": float(np.mean(objs)), "seconds": el}
    out["speedup"] = out["ours"]["vehicles_per_s"] / out["scipy_de"]["vehicles_per_s"]
    out["ours_objective_no_worse"] = out["ours"]["objective"] <= out["scipy_de"]["objective"] * (1 + 1e-9)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
