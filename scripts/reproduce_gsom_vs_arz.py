"""The paper's wave-propagation comparison as a fair test: GSOM vs ARZ vs LWR (and an ARZ on GSOM's
neural-FD machinery, ARZ by simulation error, a multi-class LWR, the constant and persistence
predictors), each calibrated on training data only and scored on held-out data, over the
pre-registered ring scenarios (gsom_env/experiments/ring_scenarios.json) and the Arizona ring
recording (time-blocked split).

    python scripts/reproduce_gsom_vs_arz.py --json runs/gsom_vs_arz/errors.json [--quick] [--out DIR]

OUT holds `scenarios` (one item per scenario: `name`, `status`, per model `test_speed_pct` (the
paper's E_Y, RMS of relative errors), `test_speed_mean_abs_pct`, density and flow likewise, the
fits), `win_rate` and `paired_difference` per model pair with 95 % intervals, `calibration`, and
per dataset (sim_ring, hetero_platoon_ring, arizona_ring) the models' {density, speed, flow};
DIR gets table.md, errors.png, win_rate.png and space-time PNGs. --quick: the file's 5-scenario
quick subset, 1500 FD epochs, 100 calibration generations. --population NAME=PATH uses a drivers
table of your own for a population name.
"""

import argparse
import json
from dataclasses import replace

from gsom_env.experiments.gsom_vs_arz import GsomArzConfig, run_gsom_vs_arz
from gsom_env.experiments.script_args import add_common_args, resolve_common_args


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(ap)
    ap.add_argument("--quick", action="store_true", help="the scenario file's quick subset, fewer epochs")
    ap.add_argument("--scenarios", nargs="+", default=None, help="scenario names (default: all, or the quick subset)")
    ap.add_argument("--scenario-file", default=None, help="another scenario file (default: the committed one)")
    ap.add_argument("--population", action="append", default=[], metavar="NAME=PATH", help="drivers table for a name")
    ap.add_argument("--no-recording", action="store_true", help="skip the Arizona ring recording")
    a = ap.parse_args()
    out, json_out, data_dir = resolve_common_args(ap, a, __file__)
    files = {}
    for spec in a.population:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            ap.error(f"--population needs NAME=PATH, got {spec!r}")
        files[name] = path
    cfg = GsomArzConfig.quick() if a.quick else GsomArzConfig()
    cfg = replace(cfg, population_files=files, arizona=not a.no_recording, scenario_file=a.scenario_file)
    if a.scenarios:
        cfg = replace(cfg, scenarios=tuple(a.scenarios))
    res = run_gsom_vs_arz(out, cfg, json_out=json_out, data_dir=data_dir)
    show = ("gsom", "arz", "arz_neural", "lwr", "lwr_multiclass", "constant", "persistence")
    print(
        json.dumps(
            {
                "scenarios": {
                    it["name"]: {m: round(it[m]["test_speed_pct"], 2) for m in show} for it in res["scenarios"]
                },
                "win_rate": {
                    k: [round(v["rate"], 2), [round(x, 2) for x in v["ci95"]]]
                    for k, v in res["win_rate"].items()
                    if k.startswith("gsom_vs_")
                },
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
