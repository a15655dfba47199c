"""Property-based tests of the data path (issue 24): generated valid tables in every layout the docs
allow go through every command that reads them with no internal error, and each documented kind
of bad input is refused (or, where the docs allow, dropped and counted) the same way by every
command, naming the file, the row, the column and the fix.

Layouts (docs/data.md, docs/contracts.md): ``leader_id`` present / blank for the leaders / absent
(leaders inferred), integer or string ids, with or without ``run_id`` and ``lane_id``, net-gap
point leaders (``length_m = 0``) or 5 m vehicles or no ``length_m`` column, 1 to 30 Hz, rings
(positions wrapped or unwrapped, the ring length in the file) and open roads. Commands:
``attributes``, ``reconstruct``, ``import-pairs``, ``macro``, ``fd fit``, ``fd eval``.

Every example runs the real CLI in-process; "internal error" or a traceback anywhere is a failure.
Example counts are small (profile ``datapath``, derandomized, no deadline) so the module stays
well under a minute once the kernels are compiled.
"""

from __future__ import annotations

import contextlib
import io
import json
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gsom_env.cli import main

settings.register_profile(
    "datapath",
    max_examples=6,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
VALID = settings(settings.get_profile("datapath"), max_examples=6)
BAD = settings(settings.get_profile("datapath"), max_examples=2)  # per kind of bad input
FAST = ["--generations", "5", "--islands", "1", "--population", "8", "--min-agree", "1", "--min-pair-s", "5"]


def run(argv, cwd: Path) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of ``gsom-env argv``; a traceback is reported as rc -1."""
    import os
    import traceback

    out, err = io.StringIO(), io.StringIO()
    old = os.getcwd()
    os.chdir(cwd)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = main([str(a) for a in argv])
            except SystemExit as e:
                rc = e.code if isinstance(e.code, int) else 2
            except BaseException:  # noqa: BLE001 - a traceback is what this test looks for
                traceback.print_exc()
                rc = -1
    finally:
        os.chdir(old)
    return rc, out.getvalue(), err.getvalue()


def no_internal_error(rc: int, err: str, what: str) -> None:
    assert rc != -1 and "internal error" not in err and "Traceback" not in err, f"{what}: {err[-600:]}"


# ------------------------------------------------------------------------------- valid tables
@dataclass(frozen=True)
class Layout:
    n_veh: int
    hz: float
    ids: str  # "int" | "str"
    leader: str  # "present" | "blank" | "absent"
    runs: bool
    lanes: bool
    lengths: str  # "5m" | "net" | "none"
    ring: str  # "open" | "unwrapped" | "wrapped"


layouts = st.builds(
    Layout,
    n_veh=st.integers(2, 4),
    hz=st.sampled_from([1.0, 2.0, 10.0, 25.0, 30.0]),
    ids=st.sampled_from(["int", "str"]),
    leader=st.sampled_from(["present", "blank", "absent"]),
    runs=st.booleans(),
    lanes=st.booleans(),
    lengths=st.sampled_from(["5m", "net", "none"]),
    ring=st.sampled_from(["open", "unwrapped", "wrapped"]),
)

DELAY_S, GAP_M, DURATION_S = 1.5, 12.0, 40.0


def _X(t):
    """Distance of the speed profile v(t) = 12 + 4 sin(2 pi t / 20) (m/s), exactly integrated."""
    return 12.0 * t + 4.0 * 20.0 / (2 * np.pi) * (1 - np.cos(2 * np.pi * t / 20.0))


def _v(t):
    return 12.0 + 4.0 * np.sin(2 * np.pi * t / 20.0)


def make_table(lay: Layout) -> tuple[pd.DataFrame, float | None]:
    """A platoon (per run) whose vehicle k drives the leader's profile k x 1.5 s later and k x 12 m
    further back; on a ring the ring length leaves every gap positive around the ring."""
    dt = 1.0 / lay.hz
    t = np.round(np.arange(0.0, DURATION_S + 1e-9, dt), 9)
    n_runs = 2 if lay.runs else 1
    ring_L = None
    if lay.ring != "open":
        ring_L = lay.n_veh * GAP_M + (lay.n_veh - 1) * DELAY_S * 16.0 + 40.0
    frames = []
    for r in range(n_runs):
        for k in range(lay.n_veh):
            x = _X(t - k * DELAY_S) - k * GAP_M + 100.0
            length = 0.0 if (lay.lengths == "net" and k == 0) else 5.0
            vid = r * 10 + k if lay.ids == "int" else f"r{r}-veh{k}"
            lead = (r * 10 + k - 1 if lay.ids == "int" else f"r{r}-veh{k - 1}") if k > 0 else None
            if ring_L is not None and k == 0 and lay.leader == "present":
                lead = r * 10 + lay.n_veh - 1 if lay.ids == "int" else f"r{r}-veh{lay.n_veh - 1}"
            f = pd.DataFrame(
                {
                    "vehicle_id": vid,
                    "time_s": t,
                    "position_m": np.mod(x, ring_L) if lay.ring == "wrapped" else x,
                    "speed_mps": _v(t - k * DELAY_S),
                    "length_m": length,
                    "leader_id": lead,
                    "vehicle_type": "AV" if k == 1 else "HV",
                }
            )
            if lay.runs:
                f["run_id"] = f"run{r}"
            if lay.lanes:
                f["lane_id"] = 1 + r
            frames.append(f)
    df = pd.concat(frames, ignore_index=True)
    if lay.leader == "absent":
        df = df.drop(columns="leader_id")
    if lay.lengths == "none":
        df = df.drop(columns="length_m")
    if lay.ring != "open" and lay.runs:  # a ring is one experiment: keep runs apart in time
        df.loc[df["run_id"] == "run1", "time_s"] += 1000.0
    return df, ring_L


def write_csv(df: pd.DataFrame, path: Path, ring_L: float | None) -> Path:
    with open(path, "w") as fh:
        if ring_L is not None:
            fh.write(f"# gsom_env trajectory; ring_length_m={ring_L}\n")
        df.to_csv(fh, index=False)
    return path


def pairs_file(df: pd.DataFrame, path: Path) -> Path:
    """The leader-follower (long layout) file of the table's first follower of each run."""
    rows = []
    key = "run_id" if "run_id" in df else None
    groups = df.groupby(key, sort=False) if key else [("pair", df)]
    for run_name, g in groups:
        ids = list(dict.fromkeys(g["vehicle_id"]))
        lead, fol = g[g.vehicle_id == ids[0]], g[g.vehicle_id == ids[1]]
        ln = float(lead["length_m"].iloc[0]) if "length_m" in lead else 5.0
        rows.append(
            pd.DataFrame(
                {
                    "t": fol["time_s"].to_numpy(),
                    "v_follower": fol["speed_mps"].to_numpy(),
                    "v_leader": lead["speed_mps"].to_numpy(),
                    "spacing": _X(fol["time_s"].to_numpy()) - _X(fol["time_s"].to_numpy() - DELAY_S) + GAP_M - ln,
                    "leader_length": ln,
                    "run": str(run_name),
                }
            )
        )
    pd.concat(rows, ignore_index=True).to_csv(path, index=False)
    return path


@VALID
@given(layouts)
def test_every_valid_layout_goes_through_every_command(lay):
    df, ring_L = make_table(lay)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        traj = write_csv(df, tmp / "traj.csv", ring_L)
        rc, out, err = run(["attributes", traj, "--out", tmp / "a" / "drivers.csv", "--no-plots", *FAST], tmp)
        no_internal_error(rc, err, f"attributes {lay}")
        assert rc == 0, f"{lay}: {err}"
        d = pd.read_csv(tmp / "a" / "drivers.csv")
        assert len(d) == df["vehicle_id"].nunique() and (tmp / "a" / "summary.json").exists()
        ok = d[d["status"] == "ok"]
        assert len(ok) >= 1 and np.isfinite(ok[["tau_s", "beta_per_s", "s0_m", "T_s", "v_free_mps"]].to_numpy()).all()
        dx = ring_L / 8 if ring_L else 25.0
        rc, out, err = run(["reconstruct", traj, "--dx-m", dx, "--dt-s", 5, "--out", tmp / "cells.csv"], tmp)
        no_internal_error(rc, err, f"reconstruct {lay}")
        assert rc == 0, f"{lay}: {err}"
        cells = pd.read_csv(tmp / "cells.csv")
        assert np.isfinite(cells[["density_vpm", "flow_vps", "speed_mps"]].to_numpy()).all()
        rc, out, err = run(
            ["import-pairs", pairs_file(df, tmp / "p.csv"), "--layout", "long", "--out", tmp / "t2.csv"], tmp
        )
        no_internal_error(rc, err, f"import-pairs {lay}")
        assert rc == 0, f"{lay}: {err}"
        from gsom_env.recon.fd import GreenshieldsFD, save_analytic

        save_analytic(GreenshieldsFD(25.0, 0.14), tmp / "fd.safetensors")
        rc, out, err = run(["fd", "eval", tmp / "fd.safetensors", tmp / "cells.csv"], tmp)
        no_internal_error(rc, err, f"fd eval {lay}")
        assert rc == 0 and np.isfinite(json.loads(out)["E_FD_pct"]), f"{lay}: {err}"
        rc, out, err = run(
            ["fd", "fit", tmp / "cells.csv", "--inputs", "rho", "--out", tmp / "fit.safetensors", "--epochs", 5], tmp
        )
        no_internal_error(rc, err, f"fd fit {lay}")
        # a short fit may fail its own constraint check (exit 1, said so), or the cells may all have one density
        assert rc == 0 or (rc in (1, 2) and err.strip().count("\n") == 0 and "error:" in err), f"{lay}: {err}"
        if ring_L is not None and not lay.runs:
            rc, out, err = run(["macro", "--cells", tmp / "cells.csv", "--model", "arz", "--out", tmp / "m"], tmp)
            no_internal_error(rc, err, f"macro {lay}")
            assert rc == 0, f"{lay}: {err}"


# ---------------------------------------------------------------------------------- bad tables
TRAJ_KINDS = {
    # kind: (corrupt, words every message must hold, whether --drop-bad drops and counts it)
    "out_of_order": ("time_s", ["row", "goes backwards", "time_s", "sort"], "time going backwards"),
    "duplicate": ("dup", ["row", "duplicate", "remove duplicates"], "duplicate (vehicle_id, time_s)"),
    "nan": ("nan", ["row", "'position_m' is nan", "--drop-bad"], "NaN/inf position_m"),
    "units": ("kmh", ["speed_mps", "km/h", "--no-check-units"], None),
    "overlap": ("overlap", ["row", "overlaps its leader", "--allow-overlap"], None),
    "magnitude": ("length", ["row", "length_m = 40 m", "--no-check-units"], None),
    "empty": ("empty", ["could not be read"], None),
    "header_only": ("header", ["has no rows"], None),
}


def corrupt(df: pd.DataFrame, how: str, rng: np.random.Generator) -> pd.DataFrame | str:
    df = df.copy().reset_index(drop=True)
    first = df.index[df["vehicle_id"] == df["vehicle_id"].iloc[0]]
    i = int(rng.integers(3, len(first) - 3))
    if how == "time_s":
        df.loc[[first[i], first[i + 1]], "time_s"] = df.loc[[first[i + 1], first[i]], "time_s"].to_numpy()
    elif how == "dup":
        df = pd.concat([df.iloc[: first[i] + 1], df.iloc[[first[i]]], df.iloc[first[i] + 1 :]], ignore_index=True)
    elif how == "nan":
        df.loc[first[i], "position_m"] = np.nan
    elif how == "kmh":
        df["speed_mps"] *= 3.6
    elif how == "overlap":
        back = df.index[df["vehicle_id"] == df["vehicle_id"].unique()[1]]
        df.loc[back, "position_m"] += GAP_M + 8.0  # inside the vehicle ahead
    elif how == "length":
        df["length_m"] = 5.0
        df.loc[first, "length_m"] = 40.0
    elif how == "empty":
        return ""
    elif how == "header":
        return ",".join(df.columns) + "\n"
    return df


open_road = st.builds(
    Layout,
    n_veh=st.integers(2, 3),
    hz=st.sampled_from([1.0, 10.0, 30.0]),
    ids=st.sampled_from(["int", "str"]),
    leader=st.sampled_from(["present", "blank", "absent"]),
    runs=st.booleans(),
    lanes=st.booleans(),
    lengths=st.just("5m"),
    ring=st.just("open"),
)


def _message(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "error: " in lines[0], err
    return lines[0].split("error: ", 1)[1]


@pytest.mark.parametrize("kind", sorted(TRAJ_KINDS))
@BAD
@given(lay=open_road, seed=st.integers(0, 2**31 - 1))
def test_each_bad_trajectory_is_refused_the_same_way_by_every_command(kind, lay, seed):
    how, words, dropped = TRAJ_KINDS[kind]
    df, ring_L = make_table(lay)
    bad = corrupt(df, how, np.random.default_rng(seed))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        traj = tmp / "traj.csv"
        if isinstance(bad, str):
            traj.write_text(bad)
        else:
            write_csv(bad, traj, ring_L)
        msgs = []
        for argv in (
            ["attributes", traj, "--out", tmp / "a" / "d.csv", "--no-plots", "--no-adaptive", *FAST],
            ["reconstruct", traj, "--dx-m", 25, "--dt-s", 5, "--out", tmp / "c.csv"],
        ):
            rc, out, err = run(argv, tmp)
            no_internal_error(rc, err, f"{argv[0]} {kind} {lay}")
            assert rc == 2, f"{argv[0]} accepted {kind}: {out[-300:]}"
            msgs.append(_message(err))
        assert msgs[0] == msgs[1], msgs
        assert str(traj) in msgs[0] and all(w in msgs[0] for w in words), (kind, msgs[0])
        assert not (tmp / "a").exists() and not (tmp / "c.csv").exists()
        if dropped is not None:
            lines = []
            for argv in (
                ["attributes", traj, "--out", tmp / "a" / "d.csv", "--no-plots", "--no-adaptive", "--drop-bad", *FAST],
                ["reconstruct", traj, "--dx-m", 25, "--dt-s", 5, "--out", tmp / "c.csv", "--drop-bad"],
            ):
                rc, out, err = run(argv, tmp)
                no_internal_error(rc, err, f"{argv[0]} --drop-bad {kind}")
                assert rc == 0, err
                lines.append(json.loads(out.strip().splitlines()[-1])["validation"])
            assert lines[0] == lines[1] and f"dropped 1 ({dropped})" in lines[0], lines


CELL_KINDS = {
    "duplicate": (lambda d, i: pd.concat([d, d.iloc[[i]]], ignore_index=True), ["appears twice"], {"macro"}),
    "nan": (lambda d, i: d.assign(density_vpm=d.density_vpm.where(d.index != i)), ["'density_vpm' = nan"], None),
    "negative_speed": (
        lambda d, i: d.assign(speed_mps=d.speed_mps.where(d.index != i, -5.0)),
        ["'speed_mps' = -5.0"],
        None,
    ),
    "huge_density": (
        lambda d, i: d.assign(density_vpm=d.density_vpm.where(d.index != i, 0.14e6)),
        ["'density_vpm' = 140000.0", "veh/km"],
        None,
    ),
    "string": (
        lambda d, i: d.astype({"speed_mps": object}).assign(
            **{"speed_mps": ["fast" if k == i else v for k, v in enumerate(d.speed_mps)]}
        ),
        ["'speed_mps' is not a number"],
        None,
    ),
    "header_only": (lambda d, i: d.iloc[:0], ["has no rows"], None),
    "one_row": (lambda d, i: d.iloc[:1], ["1 time row"], {"macro"}),
}


@pytest.mark.parametrize("kind", sorted(CELL_KINDS))
@BAD
@given(seed=st.integers(0, 2**31 - 1))
def test_each_bad_cells_table_is_refused_by_macro_fd_fit_and_fd_eval_naming_file_row_column(kind, seed):
    from gsom_env.recon.fd import GreenshieldsFD, save_analytic

    change, words, only = CELL_KINDS[kind]
    lay = Layout(3, 2.0, "int", "present", False, False, "5m", "unwrapped")
    df, ring_L = make_table(lay)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        traj = write_csv(df, tmp / "traj.csv", ring_L)
        assert run(["reconstruct", traj, "--dx-m", ring_L / 8, "--dt-s", 5, "--out", tmp / "good.csv"], tmp)[0] == 0
        good = pd.read_csv(tmp / "good.csv")
        i = int(np.random.default_rng(seed).integers(0, len(good)))
        change(good, i).to_csv(tmp / "cells.csv", index=False)
        save_analytic(GreenshieldsFD(25.0, 0.14), tmp / "fd.safetensors")
        commands = {
            "macro": ["macro", "--cells", tmp / "cells.csv", "--model", "arz", "--out", tmp / "m"],
            "fd fit": [
                "fd",
                "fit",
                tmp / "cells.csv",
                "--inputs",
                "rho",
                "--out",
                tmp / "o.safetensors",
                "--epochs",
                5,
            ],
            "fd eval": ["fd", "eval", tmp / "fd.safetensors", tmp / "cells.csv"],
        }
        for name, argv in commands.items():
            if only is not None and name not in only:
                continue
            rc, out, err = run(argv, tmp)
            no_internal_error(rc, err, f"{name} {kind}")
            assert rc == 2, f"{name} accepted {kind}: {out[-300:]}"
            msg = _message(err)
            assert str(tmp / "cells.csv") in msg and all(w in msg for w in words), (name, kind, msg)
            if kind not in ("header_only", "one_row"):
                assert "row" in msg, msg


PAIR_KINDS = {
    "nan": (
        lambda d, i: d.assign(v_follower=d.v_follower.where(d.index != i)),
        ["row", "'v_follower'", "nan", "--drop-bad"],
    ),
    "out_of_order": (lambda d, i: d.assign(t=d.t.where(d.index != i, d.t.iloc[i] - 3.0)), ["row", "goes backwards"]),
    "duplicate": (
        lambda d, i: pd.concat([d.iloc[: i + 1], d.iloc[[i]], d.iloc[i + 1 :]], ignore_index=True),
        ["row", "repeats"],
    ),
    "header_only": (lambda d, i: d.iloc[:0], ["has no rows"]),
    "units": (lambda d, i: d.assign(v_follower=d.v_follower * 3.6, v_leader=d.v_leader * 3.6), ["km/h"]),
}


@pytest.mark.parametrize("kind", sorted(PAIR_KINDS))
@BAD
@given(seed=st.integers(0, 2**31 - 1))
def test_each_bad_pairs_file_is_refused_by_import_pairs_naming_the_files_row(kind, seed):
    change, words = PAIR_KINDS[kind]
    lay = Layout(2, 10.0, "str", "blank", False, False, "5m", "open")
    df, _ = make_table(lay)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        good = pd.read_csv(pairs_file(df, tmp / "good.csv"))
        i = int(np.random.default_rng(seed).integers(5, len(good) - 5))
        change(good, i).to_csv(tmp / "p.csv", index=False)
        rc, out, err = run(["import-pairs", tmp / "p.csv", "--layout", "long", "--out", tmp / "t.csv"], tmp)
        no_internal_error(rc, err, f"import-pairs {kind}")
        assert rc == 2, f"import-pairs accepted {kind}"
        msg = _message(err)
        assert str(tmp / "p.csv") in msg and all(w in msg for w in words), (kind, msg)
        if "row" in words:
            assert f"row {i}" in msg or f"row {i + 1}" in msg, (i, msg)
