"""``gsom-env attributes``: per-vehicle car-following calibration and the jerk attribute omega^L.

    gsom-env attributes traj.csv --out runs/x/drivers.csv [--model ovm|idm] [--jerk-window-s 1] [--islands 8] ...

``--model`` picks the car-following law calibrated (:mod:`gsom_env.micro.laws`): ``ovm`` (the
default, the paper's: columns tau_s, beta_per_s, s0_m, T_s, v_free_mps) or ``idm`` (columns
v_free_mps, T_s, s0_m, a_mps2, b_mps2 and delta = 4).

Writes ``--out`` (the drivers table, :mod:`gsom_env.recon.drivers`) and next to it
``summary.json``, ``summary.md``, ``fits.png`` (measured vs fitted gap and speed of the best,
median and worst fit), ``params_hist.png`` and ``errors_hist.png``; prints a short summary table
and a last JSON line. Every output is written atomically; an output that is the input is refused
before anything is written.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from . import command
from ._common import add_trajectory_check_flags, guard, nonneg_float, positive_float, positive_int, trajectory_checks

MODELS = ("ovm", "idm")  # the laws of gsom_env.micro.laws.LAWS (not imported here: --help stays fast)
REPORT_FILES = ("summary.json", "summary.md", "fits.png", "params_hist.png", "errors_hist.png")


def _attributes_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("traj", type=Path, help="trajectory table (.parquet, .csv, .csv.gz)")
    p.add_argument(
        "--out", type=Path, required=True, help="drivers table (.csv); the summary and figures go next to it"
    )
    p.add_argument("--segment-s", type=positive_float, default=10.0, help="jerk segment length (s)")
    p.add_argument(
        "--jerk-window-s",
        type=positive_float,
        default=1.0,
        help="Savitzky-Golay window for jerk (s); widened to 5 samples at coarse sampling (reported)",
    )
    p.add_argument(
        "--jerk-floor-rel",
        type=nonneg_float,
        default=0.05,
        help="segments with mean |jerk| below this fraction of the vehicle's median are quiet",
    )
    g = p.add_argument_group("calibration search (gsom_env.recon.calibrate)")
    g.add_argument(
        "--model",
        choices=MODELS,
        default="ovm",
        help="car-following law to calibrate: ovm (default; tau_s, beta_per_s, s0_m, T_s, v_free_mps) or idm "
        "(v_free_mps, T_s, s0_m, a_mps2, b_mps2; delta = 4)",
    )
    g.add_argument("--method", choices=["de", "ga"], default="de", help="DE islands (default) or the paper's GA")
    g.add_argument("--generations", type=positive_int, default=500, help="most generations per island")
    g.add_argument("--population", type=positive_int, default=30, help="population per island (even, >= 4)")
    g.add_argument("--islands", type=positive_int, default=8, help="independent populations per vehicle")
    g.add_argument("--min-agree", type=positive_int, default=3, help="islands that must agree on the best J to stop")
    g.add_argument("--seed", type=int, default=0, help="seed (>= 0); each vehicle's stream also hashes its id")
    g.add_argument(
        "--adaptive",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="second search stage on hard vehicles (islands disagreed, best near a corner, not converged)",
    )
    p.add_argument("--min-pair-s", type=positive_float, default=20.0, help="shortest car-following pair used (s)")
    p.add_argument("--resample-dt-s", type=positive_float, default=None, help="calibrate at this interval (e.g. 0.1)")
    p.add_argument("--fill-gaps-s", type=nonneg_float, default=0.0, help="interpolate recording gaps up to this long")
    p.add_argument("--ring-length-m", type=positive_float, default=None)
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument(
        "--drop-bad", action="store_true", help="drop bad rows (NaN, duplicates, time going back) and report counts"
    )
    add_trajectory_check_flags(p)


@command(
    "attributes", "per-vehicle car-following (OVM or IDM) calibration and jerk attribute omega^L", _attributes_args
)
def _attributes(a: argparse.Namespace) -> int:
    from ..fileio import atomic_path, write_json_atomic, write_text_atomic
    from ..micro.trajectory import read_trajectory
    from ..recon.calibrate import CalibrationConfig
    from ..recon.drivers import driver_attributes, pairs_of
    from ..recon.drivers_report import (
        example_vehicles,
        plot_fits,
        plot_histograms,
        summarize_drivers,
        summary_lines,
        summary_markdown,
    )

    folder = a.out.parent
    outputs = [a.out] + [folder / f for f in REPORT_FILES if a.no_plots is False or not f.endswith(".png")]
    guard(outputs, [a.traj])
    cfg = CalibrationConfig(
        law=a.model,
        method=a.method,
        generations=a.generations,
        population=a.population,
        islands=a.islands,
        min_agree=a.min_agree,
        seed=a.seed,
        adaptive=a.adaptive,
    ).validate()
    # one validation, as every command that reads a trajectory does (bad rows: an error, or dropped
    # and counted with --drop-bad)
    table, rep = read_trajectory(a.traj, drop_bad=a.drop_bad, ring_length_m=a.ring_length_m, **trajectory_checks(a))
    opts = dict(min_pair_s=a.min_pair_s, resample_dt_s=a.resample_dt_s, fill_gaps_s=a.fill_gaps_s)
    out = driver_attributes(
        table,
        segment_s=a.segment_s,
        calibration=cfg,
        jerk_window_s=a.jerk_window_s,
        jerk_floor_rel=a.jerk_floor_rel,
        validated=True,
        **opts,
    )
    out.attrs["report"]["notes"] = list(rep.notes) + [f"dropped {n} rows ({k})" for k, n in rep.dropped.items() if n]
    out.attrs["report"]["dropped"] = {k: int(n) for k, n in rep.dropped.items() if n}
    out.attrs["report"]["validation"] = rep.summary()
    summary = summarize_drivers(out)
    summary["config"] = {
        "calibration": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(cfg).items()},
        "segment_s": a.segment_s,
        "jerk_window_s": a.jerk_window_s,
        "ring_length_m": a.ring_length_m,
        "drop_bad": a.drop_bad,
        **opts,
        **trajectory_checks(a),
    }
    with atomic_path(a.out) as tmp:
        out.to_csv(tmp, index=False)
    figures = []
    if not a.no_plots:
        ex = example_vehicles(out)  # the ids as they are in the table (the summary holds their text)
        if ex:
            pairs = pairs_of(table, ex.values(), validated=True, **opts)
            with atomic_path(folder / "fits.png") as tmp:
                plot_fits(pairs, out, tmp)
            figures.append("fits.png")
        with atomic_path(folder / "params_hist.png") as tp, atomic_path(folder / "errors_hist.png") as te:
            plot_histograms(out, tp, te)
        figures += ["params_hist.png", "errors_hist.png"]
    write_json_atomic(folder / "summary.json", summary, default=str)
    write_text_atomic(folder / "summary.md", summary_markdown(summary, figures))
    for line in summary_lines(summary):
        print(line)
    print(
        json.dumps(
            {
                "out": str(a.out),
                "vehicles": len(out),
                "status": summary.get("status", {}),
                "validation": rep.summary(),
                "report": [str(folder / f) for f in ("summary.json", "summary.md", *figures)],
            }
        )
    )
    return 0
