"""The ``gsom-env`` command. Each subcommand is a small function registered in ``COMMANDS``.

    gsom-env demo
    gsom-env simulate --scenario hv_av1 --vehicles 22 --duration-s 600 --out traj.parquet
    gsom-env reconstruct traj.parquet --dx-m 30 --dt-s 30 --out cells.csv
    gsom-env import-ngsim data.mat --out ngsim.parquet
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Callable

__all__ = ["main", "COMMANDS"]

COMMANDS: dict[str, tuple[Callable[[argparse.ArgumentParser], None], Callable[[argparse.Namespace], int], str]] = {}


def command(name: str, help: str):
    def register(fn):
        COMMANDS[name] = (fn.configure, fn, help)
        return fn

    return register


def _configure(configure):
    def deco(fn):
        fn.configure = configure
        return fn

    return deco


# --------------------------------------------------------------------------------------------- simulate
def _simulate_args(p: argparse.ArgumentParser) -> None:
    from .micro.scenarios import SCENARIOS

    p.add_argument("--scenario", required=True, choices=list(SCENARIOS), help="vehicle mix (Appendix C)")
    p.add_argument("--vehicles", type=int, required=True, help="number of vehicles N")
    p.add_argument("--duration-s", type=float, required=True, help="simulated time (s)")
    p.add_argument("--out", type=Path, required=True, help="trajectory file (.parquet or .csv)")
    p.add_argument("--dt-s", type=float, default=0.1, help="integration step (s)")
    p.add_argument("--sample-dt-s", type=float, default=0.5, help="recording interval (s), a multiple of dt")
    p.add_argument("--ring-length-m", type=float, default=None, help="ring length (default: the scenario's 600 m)")
    p.add_argument("--wrap", action="store_true", help="write positions modulo the ring length")
    p.add_argument("--render", type=Path, default=None, help="also write a video (.gif or .mp4) of the run")


@command("simulate", "simulate a ring scenario and write its trajectory table")
@_configure(_simulate_args)
def _simulate(a: argparse.Namespace) -> int:
    from dataclasses import replace

    from .micro.ring import simulate
    from .micro.scenarios import get_scenario
    from .micro.trajectory import trajectory_from_simulation, write_trajectory

    sc = get_scenario(a.scenario)
    if a.ring_length_m is not None:
        sc = replace(sc, ring_length_m=a.ring_length_m)
    every = int(round(a.sample_dt_s / a.dt_s))
    if every < 1 or abs(every * a.dt_s - a.sample_dt_s) > 1e-9:
        raise SystemExit(f"--sample-dt-s {a.sample_dt_s} must be a positive multiple of --dt-s {a.dt_s}")
    n_steps = int(round(a.duration_s / a.dt_s))
    sim = simulate(sc.initial_state(a.vehicles), sc.params(a.vehicles).broadcast((1, a.vehicles)), sc.ring_length_m,
                   a.dt_s, n_steps, record_every=every)
    df = trajectory_from_simulation(sim, vehicle_types=sc.vehicle_types(a.vehicles), wrap=a.wrap)
    write_trajectory(df, a.out)
    status = {"out": str(a.out), "rows": len(df), "vehicles": a.vehicles, "ring_length_m": sc.ring_length_m,
              "collided": bool(sim.collided[0]), "min_gap_m": float(sim.min_gap_m[0]),
              "string_unstable": sc.is_string_unstable(a.vehicles)}
    if a.render is not None:
        from .envs.render import render_simulation_video

        render_simulation_video(sim, a.render, vehicle_types=sc.vehicle_types(a.vehicles))
        status["render"] = str(a.render)
    print(json.dumps(status))
    return 1 if sim.collided[0] else 0


# ------------------------------------------------------------------------------------------ reconstruct
def _reconstruct_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("traj", type=Path, help="trajectory table (.parquet, .csv, .csv.gz)")
    p.add_argument("--dx-m", type=float, required=True, help="cell length (m)")
    p.add_argument("--dt-s", type=float, required=True, help="cell duration (s)")
    p.add_argument("--ring-length-m", type=float, default=None, help="ring length (default: from the file)")
    p.add_argument("--lane", type=int, default=None, help="only this lane_id")
    p.add_argument("--drop-bad", action="store_true", help="drop bad rows (NaN, duplicates) and report counts")
    p.add_argument("--drivers", type=Path, default=None,
                   help="drivers.csv (gsom-env attributes): add the cell attribute omega (DESIGN 2.5)")
    p.add_argument("--out", type=Path, required=True, help="cells table (.csv or .parquet)")


@command("reconstruct", "exact Edie cells of a trajectory table")
@_configure(_reconstruct_args)
def _reconstruct(a: argparse.Namespace) -> int:
    from .micro.trajectory import read_trajectory
    from .recon.edie import reconstruct

    df, report = read_trajectory(a.traj, drop_bad=a.drop_bad, ring_length_m=a.ring_length_m)
    edie = reconstruct(df, dx_m=a.dx_m, dt_s=a.dt_s, lane=a.lane, per_vehicle=a.drivers is not None)
    extra = {}
    if a.drivers is not None:
        import pandas as pd

        from .recon.attribute import DriverTable, cell_omega

        drivers = pd.read_csv(a.drivers)
        if drivers["vehicle_id"].dtype != df["vehicle_id"].dtype:
            drivers["vehicle_id"] = drivers["vehicle_id"].astype(df["vehicle_id"].dtype)
        extra["omega"] = cell_omega(edie, DriverTable.from_frame(drivers, edie.per_vehicle.vehicle_ids)).omega
    cells = edie.to_frame(extra=extra)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    if a.out.suffix == ".parquet":
        cells.to_parquet(a.out, index=False)
    else:
        cells.to_csv(a.out, index=False)
    print(json.dumps({"out": str(a.out), "cells": len(cells), "validation": report.summary()}))
    return 0


# ----------------------------------------------------------------------------------------- import-ngsim
def _import_ngsim_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", type=Path, help="NGSIM file (.mat with 'data', or CSV/TXT with NGSIM headers)")
    p.add_argument("--out", type=Path, required=True, help="trajectory table (.parquet or .csv)")
    p.add_argument("--frame-s", type=float, default=0.1, help="frame period (s)")
    p.add_argument("--drop-bad", action="store_true")


@command("import-ngsim", "convert NGSIM (feet, frames) to the SI trajectory table")
@_configure(_import_ngsim_args)
def _import_ngsim(a: argparse.Namespace) -> int:
    from .micro.ngsim import import_ngsim
    from .micro.trajectory import write_trajectory

    df, report = import_ngsim(a.src, frame_s=a.frame_s, drop_bad=a.drop_bad)
    write_trajectory(df, a.out)
    print(json.dumps({"out": str(a.out), "rows": len(df), "validation": report.summary()}))
    return 0


# ------------------------------------------------------------------------------------------- attributes
def _attributes_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("traj", type=Path, help="trajectory table (.parquet, .csv, .csv.gz)")
    p.add_argument("--out", type=Path, required=True, help="drivers table (.csv)")
    p.add_argument("--segment-s", type=float, default=10.0, help="jerk segment length (s)")
    p.add_argument("--generations", type=int, default=500, help="evolutionary generations")
    p.add_argument("--population", type=int, default=50, help="population per vehicle")
    p.add_argument("--method", choices=["de", "ga"], default="de", help="batched DE (default) or the paper's GA")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--min-pair-s", type=float, default=20.0, help="shortest car-following pair used (s)")
    p.add_argument("--resample-dt-s", type=float, default=None, help="calibrate at this interval (e.g. 0.1)")
    p.add_argument("--fill-gaps-s", type=float, default=0.0, help="interpolate recording gaps up to this long")
    p.add_argument("--ring-length-m", type=float, default=None)


@command("attributes", "per-vehicle OVM calibration and jerk attribute omega^L")
@_configure(_attributes_args)
def _attributes(a: argparse.Namespace) -> int:
    from .micro.trajectory import read_table
    from .recon.calibrate import CalibrationConfig
    from .recon.drivers import driver_attributes

    cfg = CalibrationConfig(method=a.method, generations=a.generations, population=a.population, seed=a.seed)
    out = driver_attributes(read_table(a.traj), segment_s=a.segment_s, calibration=cfg, min_pair_s=a.min_pair_s,
                            resample_dt_s=a.resample_dt_s, ring_length_m=a.ring_length_m,
                            fill_gaps_s=a.fill_gaps_s)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    out.to_csv(a.out, index=False)
    counts = out["status"].value_counts().to_dict()
    print(json.dumps({"out": str(a.out), "vehicles": len(out), "status": counts}))
    return 0


# --------------------------------------------------------------------------------------------------- fd
def _fd_args(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="fd_command", required=True, metavar="ACTION")
    fit = sub.add_parser("fit", help="train a physics-constrained neural FD on a cells table")
    fit.add_argument("cells", type=Path, help="cells table (.csv/.parquet) with density_vpm, speed_mps (+ omega)")
    fit.add_argument("--inputs", choices=["rho", "rho,omega"], required=True, help="V(rho) or V(rho, omega)")
    fit.add_argument("--out", type=Path, required=True, help="FD file (.pt)")
    fit.add_argument("--epochs", type=int, default=50_000, help="Adam epochs (paper: 50 000)")
    fit.add_argument("--hidden-layers", type=int, default=3)
    fit.add_argument("--width", type=int, default=50)
    fit.add_argument("--seed", type=int, default=0)
    ev = sub.add_parser("eval", help="E_FD and the constraint check of an FD file on a cells table")
    ev.add_argument("fd", type=Path, help="FD file (.pt)")
    ev.add_argument("cells", type=Path, help="cells table")


def _read_cells(path: Path):
    import pandas as pd

    if not path.exists():
        raise FileNotFoundError(f"cells table {path} does not exist")
    df = pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path)
    missing = [c for c in ("density_vpm", "speed_mps") if c not in df]
    if missing:
        raise ValueError(f"{path}: cells table lacks {missing}; make it with `gsom-env reconstruct`")
    return df


@command("fd", "fit or evaluate a fundamental diagram V(rho) / V(rho, omega)")
@_configure(_fd_args)
def _fd(a: argparse.Namespace) -> int:
    from .recon import fd as fdm

    cells = _read_cells(a.cells)
    two = getattr(a, "inputs", "rho") == "rho,omega"
    if a.fd_command == "fit":
        if two and "omega" not in cells:
            raise ValueError(f"{a.cells}: no omega column; add it with `gsom-env reconstruct --drivers drivers.csv`")
        cfg = fdm.NeuralFDConfig(inputs=2 if two else 1, epochs=a.epochs, hidden_layers=a.hidden_layers,
                                 width=a.width, seed=a.seed)
        fd = fdm.fit_neural_fd(cells["density_vpm"].to_numpy(), cells["speed_mps"].to_numpy(),
                               cells["omega"].to_numpy() if two else None, cfg)
        fd.save(a.out)
        print(json.dumps({"out": str(a.out), **fd.report.as_dict()}))
        return 0 if fd.report.ok else 1
    fd = fdm.load(a.fd)
    omega = None
    if fd.inputs == 2:
        if "omega" not in cells:
            raise ValueError(f"{a.fd} is V(rho, omega) but {a.cells} has no omega column")
        omega = cells["omega"].to_numpy()
    rho, v, omega = fdm.validate_fd_data(cells["density_vpm"].to_numpy(), cells["speed_mps"].to_numpy(), omega,
                                         inputs=fd.inputs)
    err, n = fdm.fd_error_pct(fd, rho, v, omega)
    out = {"E_FD_pct": err, "cells_used": n, "cells": int(rho.size)}
    if isinstance(fd, fdm.NeuralFD):
        neg, ncc = fdm.constraint_check(fd)
        out.update({"neg_speed_fraction": neg, "nonconcave_fraction": ncc, "constraints_ok": neg == 0 and ncc < 0.01})
    print(json.dumps(out))
    return 0


# ------------------------------------------------------------------------------------------------ macro
def _macro_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cells", type=Path, required=True,
                   help="ring cells table (gsom-env reconstruct; with omega for --omega-init attribute)")
    p.add_argument("--fd", type=Path, default=None, help="FD file (gsom-env fd fit): V(rho, omega) for gsom, "
                                                        "V(rho) for lwr; arz calibrates its pressure on the cells")
    p.add_argument("--model", choices=["gsom", "arz", "lwr"], required=True)
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--ring-length-m", type=float, default=None, help="default: the cells' largest x1_m")
    p.add_argument("--sub-cells", type=int, default=4, help="solver cells per Edie cell")
    p.add_argument("--flux", choices=["godunov", "hll", "rusanov"], default="godunov")
    p.add_argument("--omega-init", choices=["inverted", "attribute"], default="inverted",
                   help="GSOM initial omega: invert the FD to the observed speed, or the cells' omega column")


@command("macro", "run GSOM / ARZ / LWR from the first cell row and compare with the later rows")
@_configure(_macro_args)
def _macro(a: argparse.Namespace) -> int:
    import numpy as np

    from .macro.compare import fields_from_cells_table, macro_errors, plot_space_time, predict_fields
    from .macro.models import arz_model, calibrate_arz_pressure, gsom_model, lwr_model
    from .recon import fd as fdm

    fields = fields_from_cells_table(_read_cells(a.cells), a.ring_length_m)
    occ = fields.density_vpm > 0
    if a.model == "arz":
        pres = calibrate_arz_pressure(fields.density_vpm[occ], fields.speed_mps[occ])
        w = fields.speed_mps[occ] + pres(fields.density_vpm[occ])
        model = arz_model(pres, (float(w.min()), float(w.max())))
    else:
        if a.fd is None:
            raise ValueError(f"--model {a.model} needs --fd (a file from `gsom-env fd fit`)")
        fd = fdm.load(a.fd)
        if a.model == "gsom" and fd.inputs != 2:
            raise ValueError(f"{a.fd} is V(rho); GSOM needs V(rho, omega) (fit with --inputs rho,omega)")
        if a.model == "lwr" and fd.inputs != 1:
            raise ValueError(f"{a.fd} is V(rho, omega); LWR needs V(rho) (fit with --inputs rho)")
        model = gsom_model(fd) if a.model == "gsom" else lwr_model(fd)
    pred = predict_fields(model, fields, sub=a.sub_cells, flux=a.flux, omega_init=a.omega_init)
    errors = macro_errors(fields, pred)
    a.out.mkdir(parents=True, exist_ok=True)
    n_t, n_x = fields.shape
    jj, ii = np.meshgrid(np.arange(n_t), np.arange(n_x), indexing="ij")
    import pandas as pd

    dx = fields.dx_m
    pd.DataFrame({"t0_s": fields.t_edges_s[jj].ravel(), "t1_s": fields.t_edges_s[jj + 1].ravel(),
                  "x0_m": (ii * dx).ravel(), "x1_m": ((ii + 1) * dx).ravel(),
                  "density_vpm": pred.density_vpm.ravel(), "flow_vps": pred.flow_vps.ravel(),
                  "speed_mps": pred.speed_mps.ravel()}).to_csv(a.out / "predicted_cells.csv", index=False)
    info = {"model": a.model, "errors": errors, "flux": a.flux, "sub_cells": a.sub_cells, **model.info}
    (a.out / "errors.json").write_text(json.dumps(info, indent=2, default=str))
    plot_space_time(fields, pred, a.out / "space_time.png", title=f"{a.model.upper()} vs Edie cells")
    print(json.dumps(errors))
    return 0


# ------------------------------------------------------------------------------------------------ train
def _train_args(p: argparse.ArgumentParser) -> None:
    from gsom_env.envs.config import TASKS

    p.add_argument("--task", choices=list(TASKS), required=True)
    p.add_argument("--algo", choices=["ppo", "sac"], default="ppo")
    p.add_argument("--timesteps", type=int, required=True, help="total environment steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True, help="output folder (model, logs, config)")
    p.add_argument("--num-envs", type=int, default=32, help="rings in the batched training env")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in OUT")
    p.add_argument("--multi-agent", action="store_true", help="shared policy over every AV of every ring")
    p.add_argument("--config", type=json.loads, default={}, help='env config overrides as JSON, e.g. \'{"num_avs": 2}\'')
    p.add_argument("--train-config", type=json.loads, default={},
                   help='TrainConfig field overrides as JSON, e.g. \'{"gamma": 0.999, "log_std_init": -1}\'')
    p.add_argument("--no-progress", action="store_true")


@command("train", "train an AV policy with Stable-Baselines3 on the batched env")
@_configure(_train_args)
def _train(a: argparse.Namespace) -> int:
    from agents.train import TrainConfig, train

    cfg = TrainConfig(task=a.task, algo=a.algo, timesteps=a.timesteps, seed=a.seed, num_envs=a.num_envs,
                      multi_agent=a.multi_agent, env_config=a.config)
    for k, v in a.train_config.items():
        if not hasattr(cfg, k) or k in ("task", "algo", "timesteps", "seed", "num_envs", "multi_agent", "env_config"):
            raise ValueError(f"--train-config key {k!r} is not a TrainConfig field (or has its own flag)")
        cur = getattr(cfg, k)
        setattr(cfg, k, tuple(v) if isinstance(cur, tuple) else v if cur is None else type(cur)(v))
    print(json.dumps(train(cfg, a.out, resume=a.resume, progress=not a.no_progress)))
    return 0


# --------------------------------------------------------------------------------------------- evaluate
def _evaluate_args(p: argparse.ArgumentParser) -> None:
    from gsom_env.envs.config import TASKS

    p.add_argument("--task", choices=list(TASKS), required=True)
    p.add_argument("--policy", required=True, help="controller name or a trained policy folder / model.zip")
    p.add_argument("--episodes", type=int, default=10, help="episodes per ring length (fixed seeds)")
    p.add_argument("--json", type=Path, required=True, dest="json_out")
    p.add_argument("--config", type=json.loads, default={}, help="env config overrides as JSON")
    p.add_argument("--allow-task-mismatch", action="store_true")


@command("evaluate", "the fixed evaluation protocol for one policy on one task")
@_configure(_evaluate_args)
def _evaluate(a: argparse.Namespace) -> int:
    from agents.evaluate import evaluate

    res = evaluate(a.task, a.policy, episodes=a.episodes, config=a.config, allow_task_mismatch=a.allow_task_mismatch)
    a.json_out.parent.mkdir(parents=True, exist_ok=True)
    a.json_out.write_text(json.dumps(res, indent=2))
    agg = res["aggregate"]
    print(json.dumps({k: agg[k] for k in ("mean_speed_mps", "speed_std_mps", "collision")}))
    return 0


# ------------------------------------------------------------------------------------------ leaderboard
def _leaderboard_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=Path("results"), help="folder for leaderboard.md / .json")
    p.add_argument("--registry", type=Path, default=Path("results/policies.json"), help="trained policies")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--tasks", nargs="+", default=None)
    p.add_argument("--backend", choices=["local", "ray"], default="local")


@command("leaderboard", "evaluate every baseline and registered policy on every task preset")
@_configure(_leaderboard_args)
def _leaderboard(a: argparse.Namespace) -> int:
    from agents.leaderboard import run_leaderboard

    entries = run_leaderboard(a.out, registry=a.registry, episodes=a.episodes, tasks=a.tasks, backend=a.backend)
    print(json.dumps({"entries": len(entries), "out": str(a.out / "leaderboard.md")}))
    return 0


# ------------------------------------------------------------------------------------------------- demo
def _demo_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=Path("runs/demo"), help="output folder")
    p.add_argument("--quick", action="store_true", help="a smaller run")


@command("demo", "the main job on its embedded default (no data files needed)")
@_configure(_demo_args)
def _demo(a: argparse.Namespace) -> int:
    from agents.demo import run_demo

    metrics = run_demo(a.out, episodes=2 if a.quick else 5)
    print(json.dumps({n: {k: round(m["aggregate"][k]["mean"], 3) for k in ("mean_speed_mps", "speed_std_mps")}
                      for n, m in metrics.items()}))
    print(f"report: {a.out / 'report.md'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gsom-env", description="Mixed-autonomy traffic: micro to macro.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (configure, _, help_text) in COMMANDS.items():
        configure(sub.add_parser(name, help=help_text, description=help_text))
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    _, run, _ = COMMANDS[args.command]
    try:
        return run(args)
    except (ValueError, FileNotFoundError) as err:
        print(f"gsom-env {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
