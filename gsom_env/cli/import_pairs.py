"""``gsom-env import-pairs``: leader-follower CSVs (long or wide layout) -> the trajectory table.

    gsom-env import-pairs pairs.csv --layout long --out traj.csv [--units ft] [--spacing net] [--dt-s 0.1]

Layouts, signals and position rules: :mod:`gsom_env.micro.pairs_import` and ``docs/data.md``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from . import command
from ._common import add_trajectory_check_flags, guard, nonneg_float, positive_float, trajectory_checks


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", type=Path, help="leader-follower file (.csv, .csv.gz, .parquet)")
    p.add_argument("--out", type=Path, required=True, help="trajectory table (.csv or .parquet)")
    p.add_argument(
        "--layout",
        choices=["long", "wide"],
        required=True,
        help="long: one row per sample, a column per signal (+ a run column); wide: one row per time "
        "step, a column <signal><sep><run> per signal and run",
    )
    p.add_argument("--units", choices=["m", "ft"], default="m", help="positions, gaps, lengths (and speeds per s)")
    p.add_argument(
        "--spacing",
        choices=["net", "front"],
        default="net",
        help="the gap column: net = leader rear bumper to follower front bumper (default); front = front "
        "bumper to front bumper",
    )
    p.add_argument(
        "--dt-s",
        type=positive_float,
        default=None,
        help="sampling interval (s): needed without a time column, checked against one",
    )
    p.add_argument(
        "--leader-length-m",
        type=nonneg_float,
        default=5.0,
        help="leader length (m) when no column gives it (0 = positions are net-gap points)",
    )
    p.add_argument("--follower-length-m", type=nonneg_float, default=5.0, help="follower length (m)")
    p.add_argument("--follower-type", choices=["AV", "HV"], default=None, help="vehicle_type of every follower")
    p.add_argument("--leader-type", choices=["AV", "HV"], default=None, help="vehicle_type of every leader")
    p.add_argument("--sep", default="_", help="wide layout: separator between signal and run in column names")
    p.add_argument("--drop-bad", action="store_true", help="drop bad rows (NaN, duplicates) and report counts")
    g = p.add_argument_group("column names (default: the usual names, see docs/data.md)")
    for sig in ("time", "follower-x", "follower-v", "leader-x", "leader-v", "spacing", "leader-length", "run"):
        g.add_argument(f"--{sig}-col", default=None, metavar="NAME")
    add_trajectory_check_flags(p)


@command("import-pairs", "convert leader-follower CSVs (long or wide layout) to the trajectory table", _args)
def _import_pairs(a: argparse.Namespace) -> int:
    from ..errors import GsomError
    from ..micro.pairs_import import ColumnMap, import_pairs
    from ..micro.trajectory import write_trajectory

    if a.out.suffix not in (".csv", ".parquet", ".pq"):
        raise GsomError(f"--out {a.out}: unknown trajectory file type; use .csv or .parquet")
    guard([a.out], [a.src])
    cols = ColumnMap(
        time=a.time_col,
        x_follower=a.follower_x_col,
        v_follower=a.follower_v_col,
        x_leader=a.leader_x_col,
        v_leader=a.leader_v_col,
        spacing=a.spacing_col,
        leader_length=a.leader_length_col,
        run=a.run_col,
    )
    df, report = import_pairs(
        a.src,
        layout=a.layout,
        columns=cols,
        units=a.units,
        spacing=a.spacing,
        dt_s=a.dt_s,
        leader_length_m=a.leader_length_m,
        follower_length_m=a.follower_length_m,
        follower_type=a.follower_type,
        leader_type=a.leader_type,
        sep=a.sep,
        drop_bad=a.drop_bad,
        **trajectory_checks(a),
    )
    write_trajectory(df, a.out)
    print(
        json.dumps(
            {
                "out": str(a.out),
                "rows": len(df),
                "vehicles": int(df["vehicle_id"].nunique()),
                "runs": int(df["run_id"].nunique()),
                "validation": report.summary(),
            }
        )
    )
    return 0
