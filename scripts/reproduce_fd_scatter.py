"""Appendix C reproduction: FD scatter of the four mixes on the 600 m ring.

    python scripts/reproduce_fd_scatter.py --out runs/appendix_c [--quick]

Writes DIR/fd_scatter.png, DIR/metrics.json ({mix: {"spread": veh/h, ...}}), DIR/summary.md,
DIR/config.json and DIR/cells.csv.
"""

import argparse
import json
from pathlib import Path

from gsom_env.experiments.appendix_c import AppendixCConfig, run_appendix_c


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--quick", action="store_true", help="7 vehicle counts, 900 s (instead of 13, 1800 s)")
    a = ap.parse_args()
    metrics = run_appendix_c(a.out, AppendixCConfig.quick() if a.quick else AppendixCConfig())
    print(json.dumps({k: round(v["spread"], 2) for k, v in metrics.items()}))


if __name__ == "__main__":
    main()
