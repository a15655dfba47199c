"""Sensitivity of the data-driven omega (paper Sec. 5): train ratio, density/omega/time splits,
feature ablation and network size.

    python scripts/reproduce_sensitivity.py --out runs/sensitivity [--quick] [--dataset NAME]

NAME is one of the FD-table datasets (default ngsim_i80_0400, the per-lane NGSIM cells;
ngsim_all_lanes is the paper's layout). Writes DIR/sensitivity.json, sensitivity.md and
sensitivity.png (atomically).
"""

import argparse
import json
from dataclasses import replace

from gsom_env.experiments.fd_table import DATASETS
from gsom_env.experiments.script_args import add_common_args, resolve_common_args
from gsom_env.experiments.sensitivity import SensitivityConfig, run_sensitivity


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(ap, "sensitivity.json")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--dataset", default=None, choices=list(DATASETS))
    a = ap.parse_args()
    out, _, data_dir = resolve_common_args(ap, a, __file__, "sensitivity.json")
    cfg = SensitivityConfig.quick() if a.quick else SensitivityConfig()
    if a.dataset:
        cfg = replace(cfg, dataset=a.dataset)
    res = run_sensitivity(out, cfg, data_dir=data_dir)
    print(json.dumps({k: v for k, v in res.items() if k in ("dataset", "split", "features")}, indent=1, default=str))


if __name__ == "__main__":
    main()
