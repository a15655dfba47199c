"""Sweep PPO training hyperparameters with Ray Tune on the multi-AV ring (RLlib, multi-agent).

    pip install -e ".[ray]"
    python examples/tune_ppo.py --lr 1e-4 3e-4 1e-3 --gamma 0.99 0.999 --timesteps 20000
    python examples/tune_ppo.py --address 10.0.0.5:6379 ...     # on an existing Ray cluster

A grid over learning rate x discount (every combination one trial; ``num_samples`` repeats
each with the fixed seeds 0, 1, ...), each trial RLlib's PPO (:func:`agents.rllib_train.build_ppo_config`)
trained to ``--timesteps`` env steps; trials run in parallel, one CPU each (Tune schedules them on
the cluster's CPUs). Ranked by the mean episode return of the last iteration
(``env_runners/episode_return_mean``); the table is printed and written to ``OUT/tune_results.csv``,
the trials' own logs and checkpoints stay in ``OUT/`` (Tune's storage).
"""

from __future__ import annotations

import argparse
from pathlib import Path

METRIC = "env_runners/episode_return_mean"


def run_sweep(
    out_dir,
    *,
    lrs=(1e-4, 1e-3),
    gammas=(0.99,),
    timesteps: int = 2000,
    num_samples: int = 1,
    env_config: dict | None = None,
    address: str | None = None,
    num_cpus: int | None = None,
    **training,
):
    """Run the grid; return the results as a DataFrame sorted by :data:`METRIC` (best first)."""
    from ray import tune

    from agents.ray_backend import ray_session
    from agents.rllib_train import RLlibConfig, build_ppo_config
    from gsom_env.fileio import atomic_path

    out = Path(out_dir).resolve()
    env = {"num_avs": 2, "control_steps": 300, "warmup_s": 20.0, **(env_config or {})}
    settings = {"train_batch_size": 600, "minibatch_size": 200, "num_epochs": 5, "hidden": (64, 64), **training}
    base = build_ppo_config(RLlibConfig(task="paper600", timesteps=timesteps, env_config=env, **settings))
    space = base.training(lr=tune.grid_search(list(lrs)), gamma=tune.grid_search(list(gammas)))
    if num_samples > 1:  # repeats with their own (fixed) seeds 0 .. num_samples - 1
        space = space.debugging(seed=tune.grid_search(list(range(num_samples))))
    with ray_session(address, num_cpus):
        tuner = tune.Tuner(
            "PPO",
            param_space=space,
            tune_config=tune.TuneConfig(metric=METRIC, mode="max"),
            run_config=tune.RunConfig(
                storage_path=str(out), name="tune_ppo", verbose=0, stop={"num_env_steps_sampled_lifetime": timesteps}
            ),
        )
        grid = tuner.fit()
    errors = [r.error for r in grid if r.error is not None]
    if errors:
        raise RuntimeError(f"{len(errors)} trial(s) failed; first: {errors[0]}")
    df = grid.get_dataframe()
    keep = [
        c
        for c in (
            "config/lr",
            "config/gamma",
            "config/seed",
            METRIC,
            "num_env_steps_sampled_lifetime",
            "training_iteration",
            "time_total_s",
        )
        if c in df
    ]
    df = df[keep].sort_values(METRIC, ascending=False).reset_index(drop=True)
    with atomic_path(out / "tune_results.csv") as tmp:
        df.to_csv(tmp, index=False)
    return df


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--lr", type=float, nargs="+", default=[1e-4, 3e-4, 1e-3])
    p.add_argument("--gamma", type=float, nargs="+", default=[0.99, 0.999])
    p.add_argument("--timesteps", type=int, default=20_000, help="env steps per trial")
    p.add_argument("--num-samples", type=int, default=1, help="repeats of every grid point (own seeds)")
    p.add_argument("--out", type=Path, default=Path("runs/tune_ppo"))
    p.add_argument("--address", default=None, help="an existing Ray cluster (default: a local Ray)")
    a = p.parse_args(argv)
    df = run_sweep(a.out, lrs=a.lr, gammas=a.gamma, timesteps=a.timesteps, num_samples=a.num_samples, address=a.address)
    print(df.to_string(index=False))


if __name__ == "__main__":
    main()
