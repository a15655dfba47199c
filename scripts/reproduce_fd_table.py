"""1-variable vs 2-variable calibration error (paper Sec. 5 tables).

    python scripts/reproduce_fd_table.py --json runs/fd_table/errors.json [--quick]

OUT holds {dataset: {"error_1d_pct", "error_2d_pct", ...}} (test split) for sim_ring and
ngsim_i80_0400; fd_table.md and fd_table.png are written next to it.
"""

import argparse
import json
from pathlib import Path

from gsom_env.experiments.fd_table import FDTableConfig, run_fd_table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", type=Path, required=True, dest="json_out", help="output JSON path")
    ap.add_argument("--quick", action="store_true", help="3000 FD epochs, 800 mapping epochs")
    ap.add_argument("--data-dir", type=Path, default=None)
    ap.add_argument("--datasets", nargs="+", default=None, help="subset of sim_ring ngsim_i80_0400 highway_sim")
    a = ap.parse_args()
    cfg = FDTableConfig.quick() if a.quick else FDTableConfig()
    if a.datasets:
        cfg.datasets = tuple(a.datasets)
    print(json.dumps(run_fd_table(a.json_out, cfg, data_dir=a.data_dir), indent=1))


if __name__ == "__main__":
    main()
