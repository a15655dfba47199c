"""Driver attributes (OVM calibration, jerk omega^L, CE) on the real datasets of the data registry.

    python scripts/reproduce_driver_attributes.py --out runs/drivers [--quick] [--data-dir DIR]
        [--datasets openacc,cats,cats_1hz,ngsim_i80,arizona_ring]

Get the data first (``gsom-env data fetch openacc_astazero_pairs`` etc., see ``gsom-env data list``);
``--data-dir`` (default ``$GSOM_ENV_DATA`` or the user cache) is the folder holding them. A dataset
that is absent is skipped (the summary says why). Writes drivers_*.csv, param_hist.png,
jerk_scatter.png, ce_omega.png, summary.json, summary.md.
"""

import argparse
import json
from dataclasses import replace
from pathlib import Path

from gsom_env.experiments.driver_attributes import DATASETS, DriverStudyConfig, run_driver_attributes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--quick", action="store_true", help="80 generations, 4 islands, 2 CATS tests, one NGSIM period")
    ap.add_argument("--data-dir", type=Path, default=None, help="default: $GSOM_ENV_DATA or the user cache")
    ap.add_argument("--datasets", default=",".join(DATASETS), help="comma-separated subset")
    a = ap.parse_args()
    cfg = DriverStudyConfig.quick() if a.quick else DriverStudyConfig()
    cfg = replace(cfg, datasets=tuple(a.datasets.split(",")))
    s = run_driver_attributes(a.out, cfg, data_dir=a.data_dir)
    print(json.dumps(s["by_type"], indent=1))


if __name__ == "__main__":
    main()
