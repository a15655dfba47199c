"""1-variable vs 2-variable calibration error (paper Sec. 5 tables).

    python scripts/reproduce_fd_table.py --json runs/fd_table/errors.json [--quick] [--out DIR]

OUT holds {dataset: {"V_rho_pct", "V_rho_omega_pct", "mean_speed_baseline_pct", "cells",
"slow_cells", "split", "persistence_pct", "in_cell_mean_pct", "constant_pct", "rms_pct", ...}}
(test cells; E_FD, the RMS of relative errors, with the mean absolute error and a bootstrap
interval beside each) for sim_ring, ngsim_i80_0400 (per-lane cells), ngsim_all_lanes (84 m x 5 s
over all lanes; time-blocked split, with random_split, vehicle_split and scarce_data) and
highway_sim; fd_table.md, fd_table.png and fd_table_config.json are written to DIR (default: the
folder of OUT). --quick: 3000 FD epochs, 800 mapping epochs, 3 draws per scarce fraction (about
7 minutes of CPU on 2 cores).
"""

import argparse
import json
from dataclasses import replace

from gsom_env.experiments.fd_table import DATASETS, FDTableConfig, run_fd_table
from gsom_env.experiments.script_args import add_common_args, resolve_common_args


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(ap)
    ap.add_argument("--quick", action="store_true", help="3000 FD epochs, 800 mapping epochs, 3 scarce-data draws")
    ap.add_argument("--datasets", nargs="+", default=None, choices=list(DATASETS), help="a subset of the datasets")
    a = ap.parse_args()
    out, json_out, data_dir = resolve_common_args(ap, a, __file__)
    cfg = FDTableConfig.quick() if a.quick else FDTableConfig()
    if a.datasets:
        cfg = replace(cfg, datasets=tuple(a.datasets))
    res = run_fd_table(out, cfg, json_out=json_out, data_dir=data_dir)
    keys = (
        "split",
        "V_rho_pct",
        "V_rho_omega_pct",
        "aggregation",
        "persistence_pct",
        "in_cell_mean_pct",
        "constant_pct",
        "mean_speed_baseline_pct",
        "cells",
        "slow_cells",
    )
    print(json.dumps({k: {f: r[f] for f in keys} for k, r in res.items()}, indent=1))


if __name__ == "__main__":
    main()
