"""The paper's wave-propagation table: GSOM vs ARZ vs LWR, with the constant and persistence
predictors beside them, on the heterogeneous simulated ring, the Arizona ring data (after its
start-up) and the mixed-platoon ring (hetero_platoon_ring).

    python scripts/reproduce_gsom_vs_arz.py --json runs/gsom_vs_arz/errors.json [--quick] [--out DIR]

OUT holds {dataset: {model: {"density", "speed", "flow" (E_Y, %), "*_rel_l2" (%)}}} for the
models gsom, gsom_inverted, arz, lwr, constant, persistence; DIR (default: the folder of OUT) gets
details.json, table.md, errors.png and space-time PNGs. --quick: 3000 FD epochs (8000 on the
platoon ring), 100 calibration generations (about 4 minutes on 2 cores).
"""

import argparse
import json
from dataclasses import replace

from gsom_env.experiments.gsom_vs_arz import DATASETS, GsomArzConfig, run_gsom_vs_arz
from gsom_env.experiments.script_args import add_common_args, resolve_common_args


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(ap)
    ap.add_argument("--quick", action="store_true", help="fewer FD epochs and calibration generations")
    ap.add_argument("--datasets", nargs="+", default=None, choices=list(DATASETS), help="a subset of the datasets")
    a = ap.parse_args()
    out, json_out, data_dir = resolve_common_args(ap, a, __file__)
    cfg = GsomArzConfig.quick() if a.quick else GsomArzConfig()
    if a.datasets:
        cfg = replace(cfg, datasets=tuple(a.datasets))
    res = run_gsom_vs_arz(out, cfg, json_out=json_out, data_dir=data_dir)
    print(
        json.dumps(
            {
                d: {m: {k: round(e[k], 2) for k in ("density", "speed", "flow")} for m, e in by.items()}
                for d, by in res.items()
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
