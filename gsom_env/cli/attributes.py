"""``gsom-env attributes``: per-vehicle OVM calibration and the jerk attribute omega^L."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from . import command
from ._common import guard, nonneg_float, positive_float, positive_int


def _attributes_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("traj", type=Path, help="trajectory table (.parquet, .csv, .csv.gz)")
    p.add_argument("--out", type=Path, required=True, help="drivers table (.csv)")
    p.add_argument("--segment-s", type=positive_float, default=10.0, help="jerk segment length (s)")
    p.add_argument("--generations", type=positive_int, default=500, help="evolutionary generations")
    p.add_argument("--population", type=positive_int, default=50, help="population per vehicle (even, >= 4)")
    p.add_argument("--method", choices=["de", "ga"], default="de", help="batched DE (default) or the paper's GA")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--min-pair-s", type=positive_float, default=20.0, help="shortest car-following pair used (s)")
    p.add_argument("--resample-dt-s", type=positive_float, default=None, help="calibrate at this interval (e.g. 0.1)")
    p.add_argument("--fill-gaps-s", type=nonneg_float, default=0.0, help="interpolate recording gaps up to this long")
    p.add_argument("--ring-length-m", type=positive_float, default=None)


@command("attributes", "per-vehicle OVM calibration and jerk attribute omega^L", _attributes_args)
def _attributes(a: argparse.Namespace) -> int:
    from ..fileio import atomic_path
    from ..micro.trajectory import read_table
    from ..recon.calibrate import CalibrationConfig
    from ..recon.drivers import driver_attributes

    guard([a.out], [a.traj])
    cfg = CalibrationConfig(method=a.method, generations=a.generations, population=a.population, seed=a.seed)
    out = driver_attributes(read_table(a.traj), segment_s=a.segment_s, calibration=cfg, min_pair_s=a.min_pair_s,
                            resample_dt_s=a.resample_dt_s, ring_length_m=a.ring_length_m,
                            fill_gaps_s=a.fill_gaps_s)
    with atomic_path(a.out) as tmp:
        out.to_csv(tmp, index=False)
    counts = out["status"].value_counts().to_dict()
    print(json.dumps({"out": str(a.out), "vehicles": len(out), "status": counts}))
    return 0
