"""Traffic-flow subcommands: simulate, reconstruct, import-ngsim, fd (fit / eval), macro."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from . import command
from ._common import add_trajectory_check_flags, guard, positive_float, positive_int, read_cells, trajectory_checks


def _write_table(df, path: Path) -> None:
    from ..fileio import atomic_path

    with atomic_path(path) as tmp:
        if path.suffix in (".parquet", ".pq"):
            df.to_parquet(tmp, index=False)
        else:
            df.to_csv(tmp, index=False)


# ------------------------------------------------------------------------------------------ simulate
def _simulate_args(p: argparse.ArgumentParser) -> None:
    from ..micro.scenarios import SCENARIOS

    p.add_argument("--scenario", required=True, choices=list(SCENARIOS), help="vehicle mix (Appendix C)")
    p.add_argument("--vehicles", type=positive_int, required=True, help="number of vehicles N (>= 2)")
    p.add_argument("--duration-s", type=positive_float, required=True, help="simulated time (s)")
    p.add_argument("--out", type=Path, required=True, help="trajectory file (.parquet or .csv)")
    p.add_argument("--dt-s", type=positive_float, default=0.1, help="integration step (s)")
    p.add_argument("--sample-dt-s", type=positive_float, default=0.5, help="recording interval (s), a multiple of dt")
    p.add_argument(
        "--ring-length-m", type=positive_float, default=None, help="ring length (default: the scenario's 600 m)"
    )
    p.add_argument("--wrap", action="store_true", help="write positions modulo the ring length")
    p.add_argument("--render", type=Path, default=None, help="also write a video (.gif or .mp4) of the run")


@command("simulate", "simulate a ring scenario and write its trajectory table", _simulate_args)
def _simulate(a: argparse.Namespace) -> int:
    from dataclasses import replace

    from ..errors import GsomError
    from ..limits import require_memory
    from ..micro.ring import simulate
    from ..micro.scenarios import get_scenario
    from ..micro.trajectory import trajectory_from_simulation, write_trajectory

    if a.vehicles < 2:
        raise GsomError(f"--vehicles must be >= 2 (a ring needs a leader for every vehicle), got {a.vehicles}")
    if a.out.suffix not in (".csv", ".parquet", ".pq"):
        raise GsomError(f"--out {a.out}: unknown trajectory file type; use .csv or .parquet")
    sc = get_scenario(a.scenario)
    if a.ring_length_m is not None:
        sc = replace(sc, ring_length_m=a.ring_length_m)
    need = a.vehicles * 5.0
    if not sc.ring_length_m > need:
        raise GsomError(
            f"--ring-length-m {sc.ring_length_m} is too short for {a.vehicles} vehicles of 5 m ({need:.0f} m "
            f"of vehicles): use a ring longer than {need:.0f} m or fewer --vehicles"
        )
    every = int(round(a.sample_dt_s / a.dt_s))
    if every < 1 or abs(every * a.dt_s - a.sample_dt_s) > 1e-9:
        raise GsomError(f"--sample-dt-s {a.sample_dt_s} must be a positive multiple of --dt-s {a.dt_s}")
    n_steps = int(round(a.duration_s / a.dt_s))
    n_rec = n_steps // every + 1
    require_memory(
        3 * 8.0 * n_rec * a.vehicles * 3,
        f"recording {n_rec} samples of {a.vehicles} vehicles",
        "shorten --duration-s or raise --sample-dt-s",
    )
    guard([a.out, a.render], [])
    sim = simulate(
        sc.initial_state(a.vehicles),
        sc.params(a.vehicles).broadcast((1, a.vehicles)),
        sc.ring_length_m,
        a.dt_s,
        n_steps,
        record_every=every,
    )
    df = trajectory_from_simulation(sim, vehicle_types=sc.vehicle_types(a.vehicles), wrap=a.wrap)
    write_trajectory(df, a.out)
    status = {
        "out": str(a.out),
        "rows": len(df),
        "vehicles": a.vehicles,
        "ring_length_m": sc.ring_length_m,
        "collided": bool(sim.collided[0]),
        "min_gap_m": float(sim.min_gap_m[0]),
        "string_unstable": sc.is_string_unstable(a.vehicles),
    }
    if a.render is not None:
        from ..envs.render import render_simulation_video

        render_simulation_video(sim, a.render, vehicle_types=sc.vehicle_types(a.vehicles))
        status["render"] = str(a.render)
    print(json.dumps(status))
    return 1 if sim.collided[0] else 0


# --------------------------------------------------------------------------------------- reconstruct
def _reconstruct_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("traj", type=Path, help="trajectory table (.parquet, .csv, .csv.gz)")
    p.add_argument("--dx-m", type=positive_float, required=True, help="cell length (m)")
    p.add_argument("--dt-s", type=positive_float, required=True, help="cell duration (s)")
    p.add_argument("--ring-length-m", type=positive_float, default=None, help="ring length (default: from the file)")
    p.add_argument("--lane", type=int, default=None, help="only this lane_id")
    p.add_argument("--drop-bad", action="store_true", help="drop bad rows (NaN, duplicates) and report counts")
    p.add_argument(
        "--drivers",
        type=Path,
        default=None,
        help="drivers.csv (gsom-env attributes): add the cell attribute omega (DESIGN 2.5)",
    )
    p.add_argument("--out", type=Path, required=True, help="cells table (.csv or .parquet)")
    add_trajectory_check_flags(p)


@command("reconstruct", "exact Edie cells of a trajectory table", _reconstruct_args)
def _reconstruct(a: argparse.Namespace) -> int:
    from ..errors import GsomError
    from ..micro.trajectory import read_trajectory
    from ..recon.edie import reconstruct

    guard([a.out], [a.traj, a.drivers])
    if a.out.suffix not in (".csv", ".parquet", ".pq"):
        raise GsomError(f"--out {a.out}: unknown cells file type; use .csv or .parquet")
    drivers = None
    if a.drivers is not None:  # checked before the (long) reconstruction
        from ..recon.drivers import read_drivers

        drivers = read_drivers(a.drivers)
        if "omega_L" not in drivers:
            raise GsomError(
                f"drivers table {a.drivers} lacks column 'omega_L' (the jerk attribute the cell omega needs); "
                "give the drivers.csv written by `gsom-env attributes`"
            )
    df, report = read_trajectory(a.traj, drop_bad=a.drop_bad, ring_length_m=a.ring_length_m, **trajectory_checks(a))
    edie = reconstruct(df, dx_m=a.dx_m, dt_s=a.dt_s, lane=a.lane, per_vehicle=drivers is not None)
    extra = {}
    status = {"out": str(a.out)}
    if drivers is not None:
        extra["omega"], status["omega"] = _cell_omega(edie, drivers, a.drivers, a.traj)
    cells = edie.to_frame(extra=extra)
    _write_table(cells, a.out)
    print(json.dumps({**status, "cells": len(cells), "validation": report.summary()}))
    return 0


def _cell_omega(edie, drivers, drivers_path: Path, traj_path: Path):
    """omega of every cell, and what the JSON line says about it: how many of the trajectory's
    vehicles have usable attributes, and how many occupied cells have no omega and why. A drivers
    table that attributes no vehicle of the trajectory is an error (it would make every omega NaN)."""
    import numpy as np
    import pandas as pd

    from ..errors import GsomError
    from ..micro.plausibility import id_keys
    from ..recon.attribute import DriverTable, cell_omega

    per_vehicle = edie.per_vehicle
    if per_vehicle is None:  # reconstruct(per_vehicle=True) keeps them
        raise RuntimeError("the reconstruction kept no per-vehicle cell data")
    if "status" in drivers:
        drivers = drivers[drivers["status"] == "ok"]
    # match ids as text: 3, 3.0 and "3" are one vehicle whichever way each file was read
    drivers = drivers.assign(vehicle_id=id_keys(drivers["vehicle_id"]))
    keys = id_keys(pd.Series(per_vehicle.vehicle_ids, dtype=object))
    table = DriverTable.from_frame(drivers, keys)
    usable = np.isfinite(table.v_free_mps) & np.isfinite(table.s0_m) & np.isfinite(table.time_gap_s)
    with_omega_l = usable & np.isfinite(table.omega_L)
    if not usable.any():
        raise GsomError(
            f"drivers table {drivers_path}: none of its usable vehicles (status ok; ids e.g. "
            f"{list(drivers['vehicle_id'][:3])}) is a vehicle of {traj_path} (ids e.g. {list(keys[:3])}); give the "
            "drivers.csv that `gsom-env attributes` wrote for this trajectory"
        )
    if not with_omega_l.any():
        raise GsomError(
            f"drivers table {drivers_path}: none of the {int(usable.sum())} vehicles of {traj_path} it calibrated "
            "has a jerk attribute omega_L (jerk_status not ok: records too short or at constant speed), so no cell "
            "could have omega; use longer records (omega_L needs >= 3 segments of --segment-s)"
        )
    res = cell_omega(edie, table)
    occupied = edie.total_time_s > 0
    missing = int((occupied & ~np.isfinite(res.omega)).sum())
    info: dict[str, object] = {
        "vehicles": int(len(keys)),
        "vehicles_attributed": int(with_omega_l.sum()),
        "cells_without_omega": missing,
    }
    if missing:
        info["why"] = (
            f"{int(len(keys) - with_omega_l.sum())} vehicles have no usable driver row or no omega_L; a cell whose "
            "vehicles are all among them has omega = NaN (unknown)"
        )
    return res.omega, info


# -------------------------------------------------------------------------------------- import-ngsim
def _import_ngsim_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", type=Path, help="NGSIM file (.mat with 'data', or CSV/TXT with NGSIM headers)")
    p.add_argument("--out", type=Path, required=True, help="trajectory table (.parquet or .csv)")
    p.add_argument("--frame-s", type=positive_float, default=0.1, help="frame period (s)")
    p.add_argument("--drop-bad", action="store_true")
    p.add_argument(
        "--no-check-units",
        dest="check_units",
        action="store_false",
        help="do not check speed against d(position)/dt nor the magnitudes",
    )
    p.add_argument("--allow-overlap", action="store_true", help="keep overlapping vehicles (nominal lengths)")


@command("import-ngsim", "convert NGSIM (feet, frames) to the SI trajectory table", _import_ngsim_args)
def _import_ngsim(a: argparse.Namespace) -> int:
    from ..fileio import require_file
    from ..micro.ngsim import import_ngsim
    from ..micro.trajectory import write_trajectory

    guard([a.out], [a.src])
    df, report = import_ngsim(
        require_file(a.src, "NGSIM file"),
        frame_s=a.frame_s,
        drop_bad=a.drop_bad,
        allow_overlap=a.allow_overlap or None,
        check_units=a.check_units,
    )
    write_trajectory(df, a.out)
    print(json.dumps({"out": str(a.out), "rows": len(df), "validation": report.summary()}))
    return 0


# ------------------------------------------------------------------------------------------------ fd
def _fd_args(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="fd_command", required=True, metavar="ACTION", parser_class=type(p))
    fit = sub.add_parser("fit", help="train a physics-constrained neural FD on a cells table")
    fit.prog = "gsom-env fd fit"
    fit.add_argument("cells", type=Path, help="cells table (.csv/.parquet) with density_vpm, speed_mps (+ omega)")
    fit.add_argument("--inputs", choices=["rho", "rho,omega"], required=True, help="V(rho) or V(rho, omega)")
    fit.add_argument("--out", type=Path, required=True, help="FD file (.safetensors)")
    fit.add_argument("--epochs", type=positive_int, default=50_000, help="Adam epochs (paper: 50 000)")
    fit.add_argument("--hidden-layers", type=positive_int, default=3)
    fit.add_argument("--width", type=positive_int, default=50)
    fit.add_argument("--seed", type=int, default=0)
    from ..recon.fd.neural import NeuralFDConfig
    from .env_flags import add_dataclass_flags

    add_dataclass_flags(
        fit,
        NeuralFDConfig,
        "fd",
        skip=("inputs",),
        title="neural FD settings (NeuralFDConfig fields; over --epochs/--hidden-layers/--width/--seed)",
    )
    ev = sub.add_parser("eval", help="E_FD and the constraint check of an FD file on a cells table")
    ev.prog = "gsom-env fd eval"
    ev.add_argument("fd", type=Path, help="FD file (gsom-env fd fit)")
    ev.add_argument("cells", type=Path, help="cells table")
    ev.add_argument("--trust-pickle", action="store_true", help="allow loading a pickled (older) FD file")


def fd_config(a: argparse.Namespace, *, inputs: int):
    """The NeuralFDConfig of ``fd fit``: --epochs/--hidden-layers/--width/--seed, then ``--fd.<field>``
    over them; a wrong value names the flag and what it must be."""
    import dataclasses
    import math
    import typing

    from ..errors import GsomError
    from ..recon import fd as fdm
    from .env_flags import dataclass_flag_overrides

    values = {"epochs": a.epochs, "hidden_layers": a.hidden_layers, "width": a.width, "seed": a.seed}
    flag = {"epochs": "--epochs", "hidden_layers": "--hidden-layers", "width": "--width", "seed": "--seed"}
    fd_flags = dataclass_flag_overrides(a, "fd")
    values.update(fd_flags)
    flag.update({k: f"--fd.{k}" for k in fd_flags})
    hints = typing.get_type_hints(fdm.NeuralFDConfig)
    for k, v in values.items():
        t = hints[k]
        ok_types = tuple(x for x in typing.get_args(t) if x is not type(None)) or (t,)
        none_ok = type(None) in typing.get_args(t)
        if v is None and none_ok:
            continue
        if float in ok_types and isinstance(v, int) and not isinstance(v, bool):
            values[k] = v = float(v)
        if isinstance(v, bool) or not isinstance(v, ok_types):
            raise GsomError(f"{flag[k]} = {v!r}: must be {'a number' if float in ok_types else 'an integer'}")
        if k == "seed":
            if v < 0:
                raise GsomError(f"{flag[k]} = {v!r}: must be a non-negative integer")
        elif (float in ok_types and not math.isfinite(v)) or v <= 0:
            raise GsomError(f"{flag[k]} = {v!r}: must be a finite positive number")
    if not 0.0 < values.get("train_fraction", 0.6) < 1.0:
        raise GsomError(f"--fd.train_fraction = {values['train_fraction']!r}: must be in (0, 1)")
    if values.get("learning_rate_final_factor", 0.03) > 1.0:
        raise GsomError("--fd.learning_rate_final_factor: must be in (0, 1]")
    fields = {f.name for f in dataclasses.fields(fdm.NeuralFDConfig)}
    return fdm.NeuralFDConfig(inputs=inputs, **{k: v for k, v in values.items() if k in fields})


@command("fd", "fit or evaluate a fundamental diagram V(rho) / V(rho, omega)", _fd_args)
def _fd(a: argparse.Namespace) -> int:
    from ..recon import fd as fdm

    if a.fd_command == "fit":
        guard([a.out], [a.cells])
        two = a.inputs == "rho,omega"
        cfg = fd_config(a, inputs=2 if two else 1)  # bad settings are named before the table is read
        cells = read_cells(a.cells, purpose="fd", inputs=2 if two else 1)
        fd = fdm.fit_neural_fd(
            cells["density_vpm"].to_numpy(),
            cells["speed_mps"].to_numpy(),
            cells["omega"].to_numpy() if two else None,
            cfg,
        )
        report = {"out": str(a.out), **fd.report.as_dict()}
        if not fd.report.ok:  # a failed fit leaves an existing output untouched
            report["out"] = None
            print(json.dumps(report))
            print(
                f"gsom-env fd fit: error: {fd.report.message}; {a.out} was not written", file=__import__("sys").stderr
            )
            return 1
        fd.save(a.out)
        print(json.dumps(report))
        return 0
    fd = fdm.load(a.fd, trust_pickle=a.trust_pickle)
    cells = read_cells(a.cells, purpose="fd", inputs=fd.inputs)
    omega = cells["omega"].to_numpy() if fd.inputs == 2 else None
    rho, v, omega = fdm.validate_fd_data(
        cells["density_vpm"].to_numpy(), cells["speed_mps"].to_numpy(), omega, inputs=fd.inputs
    )
    err, n = fdm.fd_error_pct(fd, rho, v, omega)
    out = {"E_FD_pct": err, "cells_used": n, "cells": int(rho.size)}
    if isinstance(fd, fdm.NeuralFD):
        neg, ncc = fdm.constraint_check(fd)
        out.update({"neg_speed_fraction": neg, "nonconcave_fraction": ncc, "constraints_ok": neg == 0 and ncc < 0.01})
    print(json.dumps(out))
    return 0


# --------------------------------------------------------------------------------------------- macro
def _macro_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--cells",
        type=Path,
        required=True,
        help="ring cells table (gsom-env reconstruct; with omega for --omega-init attribute)",
    )
    p.add_argument(
        "--fd",
        type=Path,
        default=None,
        help="FD file (gsom-env fd fit): V(rho, omega) for gsom, "
        "V(rho) for lwr; arz calibrates its pressure on the cells",
    )
    p.add_argument("--model", choices=["gsom", "arz", "lwr"], required=True)
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--ring-length-m", type=positive_float, default=None, help="default: the cells' largest x1_m")
    p.add_argument("--sub-cells", type=positive_int, default=4, help="solver cells per Edie cell (>= 1)")
    p.add_argument("--flux", choices=["godunov", "hll", "rusanov"], default="godunov")
    p.add_argument(
        "--omega-init",
        choices=["inverted", "attribute"],
        default="inverted",
        help="GSOM initial omega: invert the FD to the observed speed, or the cells' omega column",
    )
    p.add_argument("--trust-pickle", action="store_true", help="allow loading a pickled (older) FD file")


def _macro_grid_fits(cells, sub_cells: int) -> None:
    """Refuse, before allocating, a cells table whose grid (distinct t0_s x distinct x0_m, times
    --sub-cells for the solver) would not fit in memory."""
    import numpy as np

    from ..limits import require_grid

    n_t = np.unique(cells["t0_s"].to_numpy()).size
    n_x = np.unique(cells["x0_m"].to_numpy()).size
    # observed, predicted and table fields (~20 doubles per cell), the solver's per-row means (3 per sub-cell)
    require_grid(
        (n_t, n_x),
        8.0 * (20 + 3 * sub_cells),
        f"the macro grid of the cells table with --sub-cells {sub_cells}",
        "use a cells table with larger cells (reconstruct with larger --dx-m / --dt-s) or fewer --sub-cells",
    )


@command("macro", "run GSOM / ARZ / LWR from the first cell row and compare with the later rows", _macro_args)
def _macro(a: argparse.Namespace) -> int:
    import numpy as np
    import pandas as pd

    from ..errors import GsomError
    from ..fileio import atomic_path, require_dir_or_new, write_json_atomic
    from ..macro.compare import fields_from_cells_table, macro_errors, plot_space_time, predict_fields
    from ..macro.models import arz_model, calibrate_arz_pressure, gsom_model, lwr_model
    from ..recon import fd as fdm

    out = require_dir_or_new(a.out)
    guard([out, out / "predicted_cells.csv", out / "errors.json", out / "space_time.png"], [a.cells, a.fd])
    cells = read_cells(a.cells, purpose="macro")
    _macro_grid_fits(cells, a.sub_cells)
    fields = fields_from_cells_table(cells, a.ring_length_m)
    occ = fields.density_vpm > 0
    if a.model == "arz":
        pres = calibrate_arz_pressure(fields.density_vpm[occ], fields.speed_mps[occ])
        w = fields.speed_mps[occ] + pres(fields.density_vpm[occ])
        model = arz_model(pres, (float(w.min()), float(w.max())))
    else:
        if a.fd is None:
            raise GsomError(f"--model {a.model} needs --fd (a file from `gsom-env fd fit`)")
        fd = fdm.load(a.fd, trust_pickle=a.trust_pickle)
        if a.model == "gsom" and fd.inputs != 2:
            raise GsomError(f"{a.fd} is V(rho); GSOM needs V(rho, omega) (fit with --inputs rho,omega)")
        if a.model == "lwr" and fd.inputs != 1:
            raise GsomError(f"{a.fd} is V(rho, omega); LWR needs V(rho) (fit with --inputs rho)")
        model = gsom_model(fd) if a.model == "gsom" else lwr_model(fd)
    pred = predict_fields(model, fields, sub=a.sub_cells, flux=a.flux, omega_init=a.omega_init)
    errors = macro_errors(fields, pred)
    out.mkdir(parents=True, exist_ok=True)
    n_t, n_x = fields.shape
    jj, ii = np.meshgrid(np.arange(n_t), np.arange(n_x), indexing="ij")
    dx = fields.dx_m
    table = pd.DataFrame(
        {
            "t0_s": fields.t_edges_s[jj].ravel(),
            "t1_s": fields.t_edges_s[jj + 1].ravel(),
            "x0_m": (ii * dx).ravel(),
            "x1_m": ((ii + 1) * dx).ravel(),
            "density_vpm": pred.density_vpm.ravel(),
            "flow_vps": pred.flow_vps.ravel(),
            "speed_mps": pred.speed_mps.ravel(),
        }
    )
    _write_table(table, out / "predicted_cells.csv")
    info = {"model": a.model, "errors": errors, "flux": a.flux, "sub_cells": a.sub_cells, **model.info}
    write_json_atomic(out / "errors.json", json.loads(json.dumps(info, default=str)))
    with atomic_path(out / "space_time.png") as tmp:
        plot_space_time(fields, pred, tmp, title=f"{a.model.upper()} vs Edie cells")
    print(json.dumps(errors))
    return 0
