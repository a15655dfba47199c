"""Abundant-data pipeline: driver attributes -> cell omega -> V(rho, omega) (paper Sec. 4).

    python scripts/reproduce_omega_fd.py --out runs/omega_fd [--quick] [--epochs N]

On the heterogeneous simulated ring and the Arizona ring data (cells that divide the ring, start-up
excluded). Reports E_FD on the test cells and over all cells (the paper's figure), with the spread
over random splits on the Arizona ring. Writes omega_fd.json, table.md, fd_scatter_omega.png.
"""

import argparse
import json
from dataclasses import replace

from gsom_env.experiments.omega_fd import OmegaFDConfig, run_omega_fd
from gsom_env.experiments.script_args import add_common_args, resolve_common_args


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(ap, "omega_fd.json")
    ap.add_argument("--quick", action="store_true", help="3000 FD epochs, 100 calibration generations, 3 splits")
    ap.add_argument("--epochs", type=int, default=None, help="neural FD epochs (default: paper's 50 000)")
    ap.add_argument("--datasets", nargs="+", default=None, choices=["sim_ring", "arizona_ring"])
    a = ap.parse_args()
    out, _, data_dir = resolve_common_args(ap, a, __file__, "omega_fd.json")
    cfg = OmegaFDConfig.quick() if a.quick else OmegaFDConfig()
    if a.epochs:
        cfg = replace(cfg, epochs=a.epochs)
    if a.datasets:
        cfg = replace(cfg, datasets=tuple(a.datasets))
    print(json.dumps(run_omega_fd(out, cfg, data_dir=data_dir), indent=1, default=str))


if __name__ == "__main__":
    main()
