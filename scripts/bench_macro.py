"""Throughput of the macro solver (cell updates/s, one core): analytic FD and tabulated neural FD.

    python scripts/bench_macro.py --json

A 2000-cell ring (dx = 2 m) with a smooth density and attribute profile, run for >= 1000 steps
with the adaptive CFL step: GSOM with omega x Greenshields (closed form), the same through a
table, and GSOM with a neural V(rho, omega) (trained briefly on samples of that FD, then
tabulated on 401 x 101 nodes; its tabulation error is reported). Median of --repeats runs.
"""

import argparse
import json
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from gsom_env.macro import GSOMSolver, MacroModel, gsom_model, tabulate  # noqa: E402
from gsom_env.macro import fd_kernels as K  # noqa: E402
from gsom_env.recon.fd import GreenshieldsFD, NeuralFDConfig, ScaledFD, fit_neural_fd  # noqa: E402


def measure(model, rho0, w0, dx, t_end, repeats):
    solver = GSOMSolver(model, dx)
    solver.run(rho0, w0, [1.0])  # compile / warm
    times, steps = [], 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        run = solver.run(rho0, w0, [t_end])
        times.append(time.perf_counter() - t0)
        steps = run.steps
    t = float(np.median(times))
    return {"cells": rho0.size, "steps": steps, "seconds": t, "cell_updates_per_s": rho0.size * steps / t}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print one JSON object (always on; kept for the contract)")
    ap.add_argument("--cells", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    n, dx = a.cells, 2.0
    x = (np.arange(n) + 0.5) * dx
    L = n * dx
    rho0 = 0.05 + 0.04 * np.sin(2 * np.pi * x / L)
    w0 = 1.0 + 0.3 * np.cos(4 * np.pi * x / L)
    fd = ScaledFD(GreenshieldsFD(25.0, 0.15), 0.6, 1.4)
    t_end = 2000 * 0.9 * dx / (25.0 * 1.4)  # the adaptive step runs >= 1000 steps (max speed < 25 x 1.4)
    out = {"analytic": measure(gsom_model(fd), rho0, w0, dx, t_end, a.repeats)}
    table, rep = tabulate(fd, 0.15, (0.6, 1.4))
    out["analytic_tabulated"] = measure(
        MacroModel.make("gsom", K.TABLE, (), 0.15, (0.6, 1.4), table), rho0, w0, dx, t_end, a.repeats
    )
    rng = np.random.default_rng(0)
    r, om = rng.uniform(0, 0.15, 3000), rng.uniform(0.6, 1.4, 3000)
    nfd = fit_neural_fd(r, fd(r, om), om, NeuralFDConfig(inputs=2, epochs=1500), progress=False)
    model = gsom_model(nfd)
    out["neural_tabulated"] = measure(model, rho0, w0, dx, t_end, a.repeats)
    out["neural_tabulated"]["tabulation"] = model.info["tabulation"]
    out["cell_updates_per_s"] = out["analytic"]["cell_updates_per_s"]
    out["cell_updates_per_s_neural_tabulated"] = out["neural_tabulated"]["cell_updates_per_s"]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
