"""Driver attributes (OVM calibration, jerk omega^L, CE) on the real datasets in ../shared/data.

    python scripts/reproduce_driver_attributes.py --out runs/drivers [--quick] [--data-dir DIR]

Writes drivers_*.csv, param_hist.png, jerk_scatter.png, ce_omega.png, summary.json, summary.md.
"""

import argparse
import json
from pathlib import Path

from gsom_env.experiments.driver_attributes import DriverStudyConfig, run_driver_attributes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--quick", action="store_true", help="80 generations, 2 CATS tests, one NGSIM period")
    ap.add_argument("--data-dir", type=Path, default=None, help="default: $GSOM_ENV_DATA or ../shared/data")
    a = ap.parse_args()
    s = run_driver_attributes(a.out, DriverStudyConfig.quick() if a.quick else DriverStudyConfig(),
                              data_dir=a.data_dir)
    print(json.dumps(s["by_type"], indent=1))


if __name__ == "__main__":
    main()
