"""Throughput of exact Edie reconstruction (samples/s, one core).

    python scripts/bench_edie.py --json

A 22-vehicle ring simulated for long enough to give >= 1e6 samples (0.1 s sampling), then
reconstructed on 30 m x 30 s cells: cell totals only, and with the per-vehicle X_ijk, T_ijk.
Median of --repeats timings.
"""

import argparse
import json
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from gsom_env.micro.ring import simulate  # noqa: E402
from gsom_env.micro.scenarios import get_scenario  # noqa: E402
from gsom_env.recon.edie import EdieGrid, edie_cells  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print one JSON object (always on; kept for the contract)")
    ap.add_argument("--samples", type=int, default=1_100_000)
    ap.add_argument("--repeats", type=int, default=7)
    a = ap.parse_args()
    sc = get_scenario("hv_av1")
    n = 22
    n_steps = a.samples // n
    sim = simulate(sc.initial_state(n), sc.params(n).broadcast((1, n)), 600.0, 0.1, n_steps)
    pos = np.ascontiguousarray(sim.position_m[:, 0, :].T).ravel()
    t = np.tile(sim.time_s, n)
    veh = np.repeat(np.arange(n), sim.time_s.size)
    grid = EdieGrid.regular(dx_m=30.0, dt_s=30.0, t0_s=0.0, t1_s=float(sim.time_s[-1]), ring_length_m=600.0)
    out = {"samples": int(t.size), "cells": int(np.prod(grid.shape))}
    for label, pv in (("", False), ("_per_vehicle", True)):
        edie_cells(veh[:1000], t[:1000], pos[:1000], grid, per_vehicle=pv)  # compile / warm
        times = []
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            edie_cells(veh, t, pos, grid, per_vehicle=pv)
            times.append(time.perf_counter() - t0)
        out["samples_per_s" + label] = t.size / float(np.median(times))
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
