"""Abundant-data pipeline: driver attributes -> cell omega -> V(rho, omega) (paper Sec. 4).

    python scripts/reproduce_omega_fd.py --out runs/omega_fd [--quick] [--epochs N]

On the heterogeneous simulated ring and the Arizona ring data. Writes omega_fd.json, table.md,
fd_scatter_omega.png.
"""

import argparse
import json
from dataclasses import replace
from pathlib import Path

from gsom_env.experiments.omega_fd import OmegaFDConfig, run_omega_fd


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--quick", action="store_true", help="3000 FD epochs, 100 calibration generations")
    ap.add_argument("--epochs", type=int, default=None, help="neural FD epochs (default: paper's 50 000)")
    ap.add_argument("--data-dir", type=Path, default=None)
    a = ap.parse_args()
    cfg = OmegaFDConfig.quick() if a.quick else OmegaFDConfig()
    if a.epochs:
        cfg = replace(cfg, epochs=a.epochs)
    print(json.dumps(run_omega_fd(a.out, cfg, data_dir=a.data_dir), indent=1))


if __name__ == "__main__":
    main()
