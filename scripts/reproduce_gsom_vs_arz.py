"""The paper's wave-propagation table: GSOM vs ARZ (and LWR) on the heterogeneous simulated ring
and the Arizona ring data.

    python scripts/reproduce_gsom_vs_arz.py --out runs/gsom_vs_arz [--quick]

Writes DIR/errors.json ({dataset: {model: {density_pct, speed_pct, flow_pct}}}), DIR/table.md,
DIR/details.json and space-time PNGs.
"""

import argparse
import json
from pathlib import Path

from gsom_env.experiments.gsom_vs_arz import GsomArzConfig, run_gsom_vs_arz


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--quick", action="store_true", help="3000 FD epochs, 100 calibration generations")
    ap.add_argument("--data-dir", type=Path, default=None)
    a = ap.parse_args()
    print(json.dumps(run_gsom_vs_arz(a.out, GsomArzConfig.quick() if a.quick else GsomArzConfig(),
                                     data_dir=a.data_dir), indent=1))


if __name__ == "__main__":
    main()
