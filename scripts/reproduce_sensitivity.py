"""Sensitivity of the data-driven omega (paper Sec. 5): train ratio, density/omega/time splits,
feature ablation and network size.

    python scripts/reproduce_sensitivity.py --out runs/sensitivity [--quick] [--dataset ngsim_i80_0400|sim_ring]
"""

import argparse
import json
from dataclasses import replace
from pathlib import Path

from gsom_env.experiments.sensitivity import SensitivityConfig, run_sensitivity


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--dataset", default=None, choices=["ngsim_i80_0400", "sim_ring", "highway_sim"])
    ap.add_argument("--data-dir", type=Path, default=None)
    a = ap.parse_args()
    cfg = SensitivityConfig.quick() if a.quick else SensitivityConfig()
    if a.dataset:
        cfg = replace(cfg, dataset=a.dataset)
    res = run_sensitivity(a.out, cfg, data_dir=a.data_dir)
    print(json.dumps({k: v for k, v in res.items() if k in ("dataset", "split", "features")}, indent=1, default=str))


if __name__ == "__main__":
    main()
