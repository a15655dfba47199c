"""Agent subcommands: train, evaluate, leaderboard, demo. The ``agents`` package is imported
inside each command (``import gsom_env`` never imports it)."""

from __future__ import annotations

import argparse
import copy
import json
import sys
from pathlib import Path

from . import command
from ._common import guard, json_object, positive_float, positive_int
from .env_flags import env_flag_overrides


def _tasks():
    from ..envs.config import TASKS

    return list(TASKS)


# --------------------------------------------------------------------------------------------- train
def _train_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", choices=_tasks(), required=True)
    p.add_argument("--algo", choices=["ppo", "sac"], default="ppo")
    p.add_argument(
        "--backend",
        choices=["sb3", "rllib"],
        default="sb3",
        help="sb3: Stable-Baselines3 on the batched env; rllib: RLlib's PPO on the PettingZoo multi-agent "
        "ring (--train-config then takes agents.rllib_train.RLlibConfig keys, e.g. policies)",
    )
    p.add_argument("--timesteps", type=positive_int, required=True, help="total environment steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True, help="output folder (model, logs, config)")
    p.add_argument(
        "--num-envs",
        type=positive_int,
        default=None,
        help="rings in the batched training env (default 32, or the recipe's)",
    )
    from agents.recipes import RECIPES

    p.add_argument(
        "--recipe",
        choices=sorted(RECIPES),
        default=None,
        help="start from a committed recipe (agents/recipes.py: the env settings, i.e. action, observation and "
        "reward, and the PPO settings of models/ppo_sugiyama22; any task, with --multi-agent for several AVs; "
        "with --backend rllib its env settings only); --config, --env.<field>, --train-config and the flags "
        "below win over it (reward_weights and human key by key)",
    )
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in OUT")
    p.add_argument(
        "--trust-pickle",
        action="store_true",
        help="--backend rllib --resume: allow RLlib's checkpoint, which holds pickles (only for a folder your own "
        "run wrote); the SB3 checkpoints are safetensors and need no opt-in",
    )
    p.add_argument("--multi-agent", action="store_true", help="shared policy over every AV of every ring")
    from .env_flags import add_env_flags

    add_env_flags(p)
    p.add_argument(
        "--config", type=json_object, default={}, help="env config overrides as JSON, e.g. '{\"num_avs\": 2}'"
    )
    p.add_argument(
        "--train-config",
        type=json_object,
        default={},
        help='TrainConfig field overrides as JSON, e.g. \'{"gamma": 0.999, "log_std_init": -1}\' '
        "(the flags below win over it)",
    )
    p.add_argument("--no-progress", action="store_true")
    from agents.train import TrainConfig  # light at import time: torch and SB3 load inside train()

    from ._common import add_dataclass_flags

    add_dataclass_flags(p, TrainConfig, skip=_TRAIN_OWN, group="training settings (TrainConfig fields)")


_TRAIN_OWN = ("task", "algo", "timesteps", "seed", "num_envs", "multi_agent", "env_config")


@command("train", "train an AV policy (Stable-Baselines3 on the batched env, or RLlib's PPO)", _train_args)
def _train(a: argparse.Namespace) -> int:
    from agents.recipes import RECIPES

    recipe: dict | None = copy.deepcopy(RECIPES[a.recipe]) if a.recipe else None
    env_over: dict = recipe["env_config"] if recipe else {}
    for over in (a.config, env_flag_overrides(a)):  # nested keys (reward_weights, human) merge one level deep
        for k, v in over.items():
            nested = k in ("reward_weights", "human") and isinstance(v, dict) and isinstance(env_over.get(k), dict)
            env_over[k] = {**env_over[k], **v} if nested else v
    if a.backend == "rllib":
        from agents.rllib_train import train_from_cli

        from ..errors import GsomError

        if a.num_envs is not None:
            raise GsomError(
                "--num-envs is a Stable-Baselines3 setting; with --backend rllib give RLlib's settings in "
                "--train-config (agents.rllib_train.RLlibConfig)"
            )
        if recipe:
            print(
                f"--recipe {a.recipe}: its env settings apply; its PPO settings are Stable-Baselines3's",
                file=sys.stderr,
            )

        a.config = env_over  # the recipe's env settings (its PPO settings are Stable-Baselines3's)
        print(json.dumps(train_from_cli(a)))
        return 0
    from agents.train import TrainConfig, train

    from ..errors import GsomError
    from ._common import dataclass_from_flags

    clash = sorted(set(a.train_config) & set(_TRAIN_OWN))
    if clash:
        raise GsomError(f"--train-config keys {clash} have their own flags (--{clash[0].replace('_', '-')})")
    base = {
        **(recipe["train_config"] if recipe else {}),
        **a.train_config,
        "task": a.task,
        "algo": a.algo,
        "timesteps": a.timesteps,
        "seed": a.seed,
        "num_envs": a.num_envs or (recipe["num_envs"] if recipe else 32),
        "multi_agent": a.multi_agent,
        "env_config": env_over,
    }
    cfg = dataclass_from_flags(TrainConfig, a, base, where="--train-config")
    print(json.dumps(train(cfg, a.out, resume=a.resume, progress=not a.no_progress)))
    return 0


# ------------------------------------------------------------------------------------------ evaluate
def _limit_flags(p: argparse.ArgumentParser) -> None:
    from agents.isolation import DEFAULT_LIMITS as d

    g = p.add_argument_group("limits on a Python controller (it runs in its own process; docs/protocol.md)")
    g.add_argument(
        "--step-timeout-s", type=positive_float, default=d.step_s, help=f"one call on the batch (default {d.step_s:g})"
    )
    g.add_argument(
        "--episode-timeout-s",
        type=positive_float,
        default=d.episode_s,
        help=f"the controller's total time over the evaluation's episodes, which run side by side (default {d.episode_s:g})",
    )
    g.add_argument("--load-timeout-s", type=positive_float, default=d.load_s, help=f"loading it (default {d.load_s:g})")


def _limits(a: argparse.Namespace):
    from agents.isolation import TimeLimits

    return TimeLimits(step_s=a.step_timeout_s, episode_s=a.episode_timeout_s, load_s=a.load_timeout_s)


def _evaluate_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", choices=_tasks(), required=True)
    p.add_argument("--policy", required=True, help="controller name, a trained policy folder, or module:callable")
    p.add_argument(
        "--episodes",
        type=positive_int,
        default=10,
        help="seeds per ring length (<= 100 development seeds, <= 10 test seeds)",
    )
    seeds = p.add_mutually_exclusive_group()
    seeds.add_argument(
        "--test-seeds",
        action="store_true",
        help="evaluate on the protocol's test seeds 1000-1009 (report them; never tune or select on them)",
    )
    seeds.add_argument(
        "--dev-seeds",
        action="store_true",
        help="the public development seeds 100-199 (the default; for tuning and model selection)",
    )
    p.add_argument(
        "--json", type=Path, default=None, dest="json_out", help="write the full result (every episode) here"
    )
    p.add_argument(
        "--config", type=json_object, default={}, help="env interface overrides as JSON (the task owns the physics)"
    )
    from gsom_env.envs.tasks import INTERFACE_KEYS

    from .env_flags import add_env_flags

    add_env_flags(
        p, only=INTERFACE_KEYS, title="the policy's interface (EnvConfig fields it may set; the task owns the rest)"
    )
    p.add_argument("--allow-task-mismatch", action="store_true")
    p.add_argument("--trust-pickle", action="store_true", help="allow a pickled policy (SB3 model.zip from elsewhere)")
    _limit_flags(p)


def _per_length_table(res: dict) -> str:
    """Per ring length: mean speed, speed std (mean ± 95 % interval), uniform-flow speed, collision rate."""
    rows = [
        f"{res['policy']} on {res['task']} ({res['protocol_version']}, {res['seed_set']} seeds "
        f"{res['seeds'][0]}-{res['seeds'][-1]})",
        "| ring (m) | range | mean speed (m/s) | speed std (m/s) | uniform-flow speed (m/s) | collision rate |",
        "|---|---|---|---|---|---|",
    ]
    ranges = {float(L): r for r, Ls in res["ring_lengths"].items() for L in Ls}
    for L, b in res["by_length"].items():
        m, s, c = b["mean_speed_mps"], b["speed_std_mps"], b["collision"]
        rows.append(
            f"| {float(L):g} | {ranges.get(float(L), '')} | {m['mean']:.3f} ± {m['ci95']:.3f} | "
            f"{s['mean']:.3f} ± {s['ci95']:.3f} | {b['equilibrium_speed_mps']['mean']:.2f} | {c['mean']:.2f} |"
        )
    return "\n".join(rows)


@command("evaluate", "the fixed evaluation protocol for one policy on one task", _evaluate_args)
def _evaluate(a: argparse.Namespace) -> int:
    from agents.evaluate import evaluate
    from agents.protocol import DEV_SEEDS, TEST_SEEDS

    from ..errors import GsomError
    from ..fileio import write_json_atomic

    if a.json_out is not None:
        guard([a.json_out], [a.policy if Path(a.policy).exists() else None])
    from ..envs.tasks import check_physics

    check_physics(a.task, {**a.config, **env_flag_overrides(a)}, where="--config / --env")
    pool, which = (TEST_SEEDS, "test") if a.test_seeds else (DEV_SEEDS, "development")
    if a.episodes > len(pool):
        raise GsomError(f"--episodes {a.episodes}: there are {len(pool)} {which} seeds")
    print(
        f"seeds: {which} {pool[0]}-{pool[a.episodes - 1]}"
        + (
            " (the protocol's test seeds: report them, never tune or select on them)"
            if a.test_seeds
            else " (public development seeds, for tuning; --test-seeds for the protocol's test seeds)"
        ),
        file=sys.stderr,
    )
    res = evaluate(
        a.task,
        a.policy,
        episodes=a.episodes,
        config={**a.config, **env_flag_overrides(a)},
        allow_task_mismatch=a.allow_task_mismatch,
        trust_pickle=a.trust_pickle,
        seeds=pool[: a.episodes],
        limits=_limits(a),
    )
    if a.json_out is not None:
        write_json_atomic(a.json_out, res)
    print(_per_length_table(res))
    agg = res["aggregate"]
    print(
        json.dumps(
            {
                **{k: agg[k] for k in ("mean_speed_mps", "speed_std_mps", "collision")},
                "primary_score": res["primary_score"],
                "safe": res["safe"],
            }
        )
    )
    return 0


# --------------------------------------------------------------------------------------- leaderboard
def _episodes(text: str) -> int:
    from agents.protocol import TEST_SEEDS

    v = positive_int(text)
    if v > len(TEST_SEEDS):
        raise argparse.ArgumentTypeError(f"at most {len(TEST_SEEDS)} (the protocol's test seeds)")
    return v


def _leaderboard_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="folder for leaderboard.md / .json (e.g. results/)")
    p.add_argument("--registry", type=Path, default=Path("results/policies.json"), help="trained policies")
    p.add_argument(
        "--episodes",
        type=_episodes,
        default=None,
        help="test seeds per ring length (default and ranked: the protocol's 10; fewer make unranked previews)",
    )
    p.add_argument("--tasks", nargs="+", default=None, choices=_tasks())
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--address", default=None, help="Ray cluster address (--backend ray; default: a local Ray)")
    p.add_argument("--force", action="store_true", help="replace an existing leaderboard in --out")
    p.add_argument(
        "--trust-code",
        action="store_true",
        help="run registry entries that are Python code (module:callable, file.py:callable), in an isolated "
        "process; without it they are listed as not evaluable",
    )
    p.add_argument(
        "--fresh-seeds",
        type=positive_int,
        default=0,
        metavar="K",
        help="also evaluate every entry on K seeds drawn from OS entropy (recorded) and flag entries whose "
        "fresh-seed score falls outside their test interval",
    )
    _limit_flags(p)


@command("leaderboard", "evaluate every baseline and registered policy on every task preset", _leaderboard_args)
def _leaderboard(a: argparse.Namespace) -> int:
    from agents.leaderboard import load_registry, run_leaderboard

    guard([a.out / "leaderboard.json", a.out / "leaderboard.md"], [a.registry])
    load_registry(a.registry)  # a bad registry (names, tasks) is refused before anything runs
    entries = run_leaderboard(
        a.out,
        registry=a.registry,
        episodes=a.episodes,
        tasks=a.tasks,
        backend=a.backend,
        force=a.force,
        address=a.address,
        trust_code=a.trust_code,
        fresh_seeds=a.fresh_seeds,
        limits=_limits(a),
    )
    summary: dict = {"entries": len(entries), "errors": sum("error" in e for e in entries)}
    if a.fresh_seeds:
        flagged = [
            f"{e['task']}/{e['name']}" for e in entries if (e.get("fresh_seeds") or {}).get("outside_test_interval")
        ]
        summary.update(
            {
                "fresh_seeds": next((e["fresh_seeds"]["seeds"] for e in entries if e.get("fresh_seeds")), []),
                "outside_test_interval": flagged,
            }
        )
    print(json.dumps({**summary, "out": str(a.out / "leaderboard.md")}))
    return 0


# -------------------------------------------------------------------------------------------- submit
def _submit_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", choices=_tasks(), required=True)
    p.add_argument(
        "--policy",
        required=True,
        help="a trained policy folder, or module:callable / file.py:callable (a Python controller: a function "
        "obs -> action or a class with act(obs); it runs in its own process that sees only observations)",
    )
    p.add_argument("--name", required=True, help="the entry's name (1-64 of A-Z a-z 0-9 _ . + -)")
    p.add_argument("--out", type=Path, default=Path("results"), help="leaderboard folder")
    p.add_argument(
        "--episodes",
        type=_episodes,
        default=None,
        help="test seeds per ring length (default and ranked: the protocol's 10; fewer make an unranked preview)",
    )
    p.add_argument("--replace", action="store_true", help="replace an entry of the same name on this task")
    p.add_argument("--notes", default="", help="one line shown with the entry")
    p.add_argument("--trust-pickle", action="store_true", help="allow a pickled policy (SB3 model.zip)")
    _limit_flags(p)


@command("submit", "evaluate one policy under the protocol and add it to the leaderboard", _submit_args)
def _submit(a: argparse.Namespace) -> int:
    from agents.leaderboard import submit, validate_name

    validate_name(a.name)  # before anything is read or written
    guard([a.out / "leaderboard.json", a.out / "leaderboard.md"], [a.policy if Path(a.policy).exists() else None])
    e = submit(
        a.task,
        a.policy,
        a.name,
        out_dir=a.out,
        episodes=a.episodes,
        trust_pickle=a.trust_pickle,
        notes=a.notes,
        replace=a.replace,
        limits=_limits(a),
    )
    print(
        json.dumps(
            {
                "name": e["name"],
                "task": e["task"],
                "rank": e.get("rank"),
                "preview": e.get("preview", False),
                "safe": e["safe"],
                "primary_score": e["primary_score"],
                "out": str(a.out / "leaderboard.md"),
            }
        )
    )
    return 0


# ---------------------------------------------------------------------------------------------- demo
def _demo_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=Path("runs/demo"), help="output folder")
    p.add_argument("--quick", action="store_true", help="a smaller run")
    p.add_argument(
        "--video",
        action="store_true",
        help="also write a video per policy of the shown episode (video_<policy>.mp4: the ring and its "
        "space-time diagram), linked from report.md",
    )
    p.add_argument(
        "--config",
        type=json_object,
        default={},
        help="env config overrides for every run as JSON, e.g. '{\"control_steps\": 600}' (a shorter demo)",
    )


@command("demo", "the main job on its embedded default (no data files needed)", _demo_args)
def _demo(a: argparse.Namespace) -> int:
    from agents.demo import run_demo

    metrics = run_demo(a.out, episodes=2 if a.quick else 5, video=a.video, config=a.config or None)
    print(
        json.dumps(
            {
                n: {k: round(m["aggregate"][k]["mean"], 3) for k in ("mean_speed_mps", "speed_std_mps")}
                for n, m in metrics.items()
            }
        )
    )
    print(f"report: {a.out / 'report.md'}")
    return 0
