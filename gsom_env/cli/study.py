"""``gsom-env study``: heterogeneity sweeps (AV share x human spread x policy x ring length).

    gsom-env study --task hetero --av-share 0,0.25,0.5 --human-spread 0,1,2 --policy human,pi_saturation \\
        --episodes 10 --out runs/study [--backend local|ray] [--address HOST:PORT]

The rules (grid, spread, populations, seeds, metrics) are in :mod:`agents.study` and
docs/studies.md.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from . import command
from ._common import guard, json_object, positive_int


def _tasks():
    from ..envs.config import TASKS

    return list(TASKS)


def _floats(text: str) -> list[float]:
    """A comma-separated list of finite numbers."""
    import math

    parts = [p.strip() for p in text.split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a comma-separated list of numbers (e.g. 0,0.25,0.5)"
        ) from None
    if not vals or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of finite numbers")
    return vals


def _names(text: str) -> list[str]:
    vals = [p.strip() for p in text.split(",")]
    if not all(vals):
        raise argparse.ArgumentTypeError(f"{text!r}: give comma-separated policies without empty entries")
    return vals


def _study_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", choices=_tasks(), required=True)
    p.add_argument(
        "--av-share",
        type=_floats,
        required=True,
        help="AV shares in [0, 1], comma-separated; 0 = uncontrolled traffic (AVs per ring: round(share N))",
    )
    p.add_argument(
        "--human-spread",
        type=_floats,
        default=None,
        help="driver heterogeneity h >= 0: the human parameter ranges scaled about their centre (0 = "
        "homogeneous, 1 = the task's; with --drivers about the median); default: the task's humans",
    )
    p.add_argument(
        "--drivers",
        type=Path,
        default=None,
        help="calibrated drivers table (gsom-env attributes): humans resampled from its HV rows",
    )
    p.add_argument(
        "--av-drivers",
        type=Path,
        default=None,
        help="calibrated drivers table for the AV slots' own parameters (its AV rows if it has both "
        "kinds), used while they drive as themselves: the warm-up and the human policy",
    )
    p.add_argument(
        "--policy",
        type=_names,
        required=True,
        help="policies, comma-separated: controller names, trained policy folders, module:callable",
    )
    p.add_argument(
        "--lengths",
        type=_floats,
        default=None,
        help="ring lengths (m), comma-separated; default: drawn per episode from the task's range",
    )
    p.add_argument(
        "--episodes",
        type=positive_int,
        required=True,
        help="episodes per grid point (development seeds 100, 101, ...; at most 100)",
    )
    p.add_argument("--out", type=Path, required=True, help="output folder (study.json, study.md, PNGs)")
    p.add_argument(
        "--backend",
        choices=["local", "ray"],
        default="local",
        help="local: batched jobs in this process; ray: the grid fanned out as Ray tasks",
    )
    p.add_argument("--address", default=None, help="Ray cluster address (--backend ray; default: a local Ray)")
    p.add_argument(
        "--num-cpus",
        type=positive_int,
        default=None,
        help="CPUs of the local Ray instance (--backend ray without --address; default: all)",
    )
    p.add_argument(
        "--config",
        type=json_object,
        default={},
        help="env config overrides for every point as JSON, e.g. '{\"control_steps\": 1500}'",
    )
    p.add_argument("--force", action="store_true", help="replace an existing study in --out")
    p.add_argument("--no-progress", action="store_true")


@command("study", "heterogeneity sweep: AV share x human spread x policy x ring length", _study_args)
def _study(a: argparse.Namespace) -> int:
    from agents.study import make_spec, run_study

    from ..errors import GsomError

    if a.address and a.backend != "ray":
        raise GsomError("--address is for --backend ray")
    guard([a.out / "study.json", a.out / "study.md"], [a.drivers, a.av_drivers])
    spec = make_spec(
        a.task,
        a.av_share,
        a.policy,
        a.episodes,
        human_spreads=a.human_spread,
        lengths=a.lengths,
        drivers=a.drivers,
        av_drivers=a.av_drivers,
        config=a.config,
    )
    res = run_study(
        spec,
        a.out,
        backend=a.backend,
        address=a.address,
        progress=not a.no_progress,
        force=a.force,
        num_cpus=a.num_cpus,
    )
    run = res["run"]
    print(
        json.dumps(
            {
                "points": len(res["points"]),
                "episodes": run["episodes"],
                "wall_s": run["wall_s"],
                "backend": run["backend"],
                "out": str(a.out / "study.md"),
            }
        )
    )
    return 0
