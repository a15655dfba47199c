"""``gsom-env study``: heterogeneity sweeps (AV share x human spread x policy x ring length).

    gsom-env study --task hetero --av-share 0,0.25,0.5 --human-spread 0,1,2 --policy human,pi_saturation \\
        --episodes 10 --out runs/study [--reference human] [--pool-lengths] [--backend local|ray]
    gsom-env study ... --target-ci95 0.02 [--target-metric score] [--max-episodes 50] [--batch-episodes 5]

The rules (grid, spread, populations, seeds, paired differences, stopping, metrics) are in
:mod:`agents.study` and docs/studies.md.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from . import command
from ._common import guard, json_object, positive_float, positive_int
from .env_flags import env_flag_overrides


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


def _lengths(text: str):
    """Ring lengths in m (comma-separated), or ``drawn``."""
    if text.strip() == "drawn":
        return "drawn"
    try:
        return _floats(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is neither 'drawn' nor a comma-separated list of ring lengths in m (e.g. 230,260)"
        ) from None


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
        default=None,
        help="calibrated drivers table (a gsom-env attributes CSV, or a shipped population name such as "
        "ngsim_i80): humans resampled from its HV rows",
    )
    p.add_argument(
        "--av-drivers",
        default=None,
        help="calibrated drivers table (path or shipped name) for the AV slots' own parameters (its AV rows "
        "if it has both kinds), used while they drive as themselves: the warm-up and the human policy",
    )
    p.add_argument(
        "--policy",
        type=_names,
        required=True,
        help="policies, comma-separated: controller names, trained policy folders, module:callable",
    )
    p.add_argument(
        "--reference",
        default=None,
        help="the policy the paired differences are taken against (one of --policy; default: the first)",
    )
    p.add_argument(
        "--lengths",
        type=_lengths,
        default=None,
        help="ring lengths (m), comma-separated, each reported on its own; 'drawn': each episode draws its "
        "length from the task's range; default: the protocol's in-range lengths of the task",
    )
    p.add_argument(
        "--pool-lengths",
        action="store_true",
        help="also report the paired differences pooled over the ring lengths (ring_length_m 'pooled')",
    )
    p.add_argument(
        "--episodes",
        type=positive_int,
        default=None,
        help="episodes per grid point (development seeds 100, 101, ...; at most 100); with --target-ci95 the "
        "first batch (default 5)",
    )
    p.add_argument(
        "--target-ci95",
        type=positive_float,
        default=None,
        help="instead of a fixed --episodes: add episodes (new seeds, in batches) until every paired "
        "difference of --target-metric has a 95 %% half-width <= this, or --max-episodes",
    )
    p.add_argument("--target-metric", default="score", help="the metric --target-ci95 is about (default: score)")
    p.add_argument("--max-episodes", type=positive_int, default=None, help="cap of a --target-ci95 study (default 50)")
    p.add_argument(
        "--batch-episodes",
        type=positive_int,
        default=None,
        help="new seeds per round of a --target-ci95 study (default: the first batch)",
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
    from .env_flags import add_env_flags

    add_env_flags(p)


@command("study", "heterogeneity sweep: AV share x human spread x policy x ring length", _study_args)
def _study(a: argparse.Namespace) -> int:
    from agents.study import make_spec, run_study

    from ..errors import GsomError

    if a.address and a.backend != "ray":
        raise GsomError("--address is for --backend ray")
    tables = [Path(t) for t in (a.drivers, a.av_drivers) if t is not None and Path(t).is_file()]
    guard([a.out / "study.json", a.out / "study.md"], tables)
    spec = make_spec(
        a.task,
        a.av_share,
        a.policy,
        a.episodes,
        human_spreads=a.human_spread,
        lengths=a.lengths,
        drivers=a.drivers,
        av_drivers=a.av_drivers,
        config={**a.config, **env_flag_overrides(a)},
        reference=a.reference,
        pool_lengths=a.pool_lengths,
        target_ci95=a.target_ci95,
        target_metric=a.target_metric,
        max_episodes=a.max_episodes,
        batch_episodes=a.batch_episodes,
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
                "paired": len(res["paired"]),
                "episodes": run["episodes"],
                "episodes_per_point": res["grid"]["episodes"],
                "stopped": res["stopping"].get("stopped", "fixed"),
                "wall_s": run["wall_s"],
                "backend": run["backend"],
                "out": str(a.out / "study.md"),
            }
        )
    )
    return 0
