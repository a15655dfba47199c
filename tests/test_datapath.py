"""The data path as a user meets it (issue 24): every valid layout works, every bad table is named
(file, row, column, fix) the same way by every command, outputs never carry an unexplained NaN,
gridded commands refuse what cannot fit before allocating, downloads say what to do offline,
interrupted writes are swept."""

import json
import os
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from gsom_env.cli import main
from gsom_env.micro.synthetic import synthetic_pairs_table

FAST = ["--generations", "40", "--islands", "2", "--population", "8", "--min-agree", "1"]
TRUE = np.array([[1.0, 0.5, 3.0, 1.1, 20.0], [1.5, 0.3, 4.0, 1.3, 18.0]])


def _pairs_table(int_ids=True, duration_s=60.0):
    """Simulated leader-follower trajectories whose leaders have a blank leader_id."""
    df = synthetic_pairs_table(TRUE, duration_s=duration_s)
    if int_ids:
        ids = {v: i for i, v in enumerate(df.vehicle_id.unique())}
        df["vehicle_id"] = df.vehicle_id.map(ids)
        df["leader_id"] = df.leader_id.map(ids)
    return df


def _err(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "internal error" not in err and "Traceback" not in err, err
    return err


@pytest.mark.parametrize("int_ids", [True, False])
def test_attributes_on_leaders_with_blank_leader_id_writes_everything(tmp_path, capsys, int_ids):
    traj = tmp_path / "traj.csv"
    _pairs_table(int_ids).to_csv(traj, index=False)
    assert ",," in traj.read_text()  # the leaders' leader_id is blank in the file
    out = tmp_path / "run" / "drivers.csv"
    assert main(["attributes", str(traj), "--out", str(out), *FAST]) == 0
    for f in ("drivers.csv", "summary.json", "summary.md", "fits.png", "params_hist.png", "errors_hist.png"):
        assert (out.parent / f).stat().st_size > 0, f
    s = json.loads((out.parent / "summary.json").read_text())
    assert s["status"] == {"ok": 2, "no_leader": 2}
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert last["validation"].startswith("2404/2404 rows kept")


def _bad_rows(kind: str) -> pd.DataFrame:
    df = _pairs_table().reset_index(drop=True)
    if kind == "duplicate":
        return pd.concat([df.iloc[:11], df.iloc[[10]], df.iloc[11:]], ignore_index=True)
    if kind == "backwards":
        df.loc[[10, 11], "time_s"] = df.loc[[11, 10], "time_s"].to_numpy()
        return df
    if kind == "nan":
        df.loc[10, "speed_mps"] = np.nan
        return df
    raise ValueError(kind)


@pytest.mark.parametrize(
    "kind, words, dropped",
    [
        ("duplicate", ["row 11", "duplicate sample"], "dropped 1 (duplicate (vehicle_id, time_s))"),
        ("backwards", ["row 11", "goes backwards", "time_s"], "dropped 1 (time going backwards)"),
        ("nan", ["row 10", "'speed_mps' is nan", "--drop-bad"], "dropped 1 (NaN/inf speed_mps)"),
    ],
)
def test_attributes_and_reconstruct_refuse_or_drop_bad_rows_the_same_way(tmp_path, capsys, kind, words, dropped):
    traj = tmp_path / "traj.csv"
    _bad_rows(kind).to_csv(traj, index=False)
    assert main(["attributes", str(traj), "--out", str(tmp_path / "a" / "d.csv"), *FAST]) == 2
    e_attr = _err(capsys).split("error: ", 1)[1]
    assert main(["reconstruct", str(traj), "--dx-m", "50", "--dt-s", "10", "--out", str(tmp_path / "c.csv")]) == 2
    e_rec = _err(capsys).split("error: ", 1)[1]
    assert e_attr == e_rec and str(traj) in e_attr and all(w in e_attr for w in words), e_attr
    assert not (tmp_path / "a").exists()
    out = tmp_path / "b" / "d.csv"
    assert main(["attributes", str(traj), "--out", str(out), "--drop-bad", "--no-plots", *FAST]) == 0
    v_attr = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["validation"]
    assert (
        main(["reconstruct", str(traj), "--dx-m", "50", "--dt-s", "10", "--out", str(tmp_path / "c.csv"), "--drop-bad"])
        == 0
    )
    v_rec = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["validation"]
    assert v_attr == v_rec and dropped in v_attr
    assert dropped in (out.parent / "summary.md").read_text()


@pytest.mark.parametrize(
    "text, words",
    [
        ("vehicle_id,time_s,position_m,speed_mps\n", ["has no rows"]),
        ("", ["could not be read"]),
        ("time_s,position_m,speed_mps\n0,0,1\n", ["missing required column", "vehicle_id"]),
    ],
)
def test_attributes_on_empty_header_only_or_idless_tables_is_one_clear_line(tmp_path, capsys, text, words):
    traj = tmp_path / "t.csv"
    traj.write_text(text)
    assert main(["attributes", str(traj), "--out", str(tmp_path / "d.csv")]) == 2
    err = _err(capsys)
    assert all(w in err for w in words), err


def test_one_row_with_length_zero_is_refused_a_whole_point_vehicle_is_not(tmp_path):
    from gsom_env.micro.trajectory import TrajectoryError, validate_trajectory

    df = _pairs_table()
    df.loc[5, "length_m"] = 0.0
    with pytest.raises(TrajectoryError, match=r"row 5 .*length_m = 0.0 m but this vehicle's other rows say 5.0 m"):
        validate_trajectory(df)
    ok = _pairs_table()
    ok.loc[ok.vehicle_id == 1, "length_m"] = 0.0  # a leader given as a point (net-gap data)
    ok.loc[ok.vehicle_id == 1, "position_m"] -= 5.0
    validate_trajectory(ok)


# ------------------------------------------------------------------------------ drivers tables
def _drivers(tmp_path, **cols):
    d = pd.DataFrame(
        {
            "vehicle_id": [0, 2],
            "tau_s": [1.0, 1.5],
            "beta_per_s": [0.5, 0.3],
            "s0_m": [3.0, 4.0],
            "T_s": [1.1, 1.3],
            "v_free_mps": [20.0, 18.0],
            "omega_L": [1.0, 2.0],
            "status": ["ok", "ok"],
        }
    )
    for k, v in cols.items():
        d[k] = v
    path = tmp_path / "drivers.csv"
    d.to_csv(path, index=False)
    return path


@pytest.mark.parametrize(
    "cols, words",
    [
        ({"tau_s": [1.0, 0.0]}, ["row 1", "'tau_s' = 0.0", "> 0 s"]),
        ({"tau_s": [-1.0, 1.0]}, ["row 0", "'tau_s' = -1.0"]),
        ({"T_s": [1.0, np.nan]}, ["row 1", "'T_s' = nan", "status ok"]),
        ({"v_free_mps": ["fast", 3]}, ["row 0", "'v_free_mps' is not a number"]),
        ({"vehicle_id": [3, 3]}, ["rows 0 and 1", "appears twice"]),
    ],
)
def test_bad_drivers_tables_are_refused_naming_row_and_column_never_clamped(tmp_path, cols, words):
    from gsom_env.errors import GsomError
    from gsom_env.micro.population import DriverDistribution
    from gsom_env.recon.drivers import read_drivers

    path = _drivers(tmp_path, **cols)
    with pytest.raises(GsomError) as e:
        read_drivers(path)
    assert str(path) in str(e.value) and all(w in str(e.value) for w in words), str(e.value)
    with pytest.raises(GsomError) as e:
        DriverDistribution.from_drivers_table(pd.read_csv(path))
    assert all(w in str(e.value) for w in words), str(e.value)


def test_rows_that_are_not_usable_may_lack_parameters(tmp_path):
    from gsom_env.micro.population import DriverDistribution
    from gsom_env.recon.drivers import read_drivers

    d = read_drivers(_drivers(tmp_path, tau_s=[np.nan, 1.5], status=["too_short", "ok"]))
    dist = DriverDistribution.from_drivers_table(d, vehicle_type=None)
    assert dist.table["tau_s"].tolist() == [1.5]


def test_reconstruct_drivers_that_match_no_vehicle_is_an_error_not_nan_omega(tmp_path, capsys):
    traj = tmp_path / "traj.csv"
    _pairs_table().to_csv(traj, index=False)
    cmd = ["reconstruct", str(traj), "--dx-m", "50", "--dt-s", "10", "--out", str(tmp_path / "c.csv")]
    other = _drivers(tmp_path, vehicle_id=["x", "y"])
    assert main(cmd + ["--drivers", str(other)]) == 2
    assert "none of its usable vehicles" in _err(capsys) and not (tmp_path / "c.csv").exists()
    # vehicles 0 and 2 (the followers) are attributed, the leaders are not: NaN omega, and the JSON says why
    assert main(cmd + ["--drivers", str(_drivers(tmp_path))]) == 0
    line = json.loads(capsys.readouterr().out)
    cells = pd.read_csv(tmp_path / "c.csv")
    assert line["omega"]["vehicles"] == 4 and line["omega"]["vehicles_attributed"] == 2
    assert line["omega"]["cells_without_omega"] == int(cells["omega"].isna().sum()) > 0 and "why" in line["omega"]
    assert main(cmd + ["--drivers", str(_drivers(tmp_path, T_s=[np.nan, 1.0]))]) == 2
    assert "'T_s' = nan" in _err(capsys)


def test_reconstruct_refuses_a_grid_that_cannot_fit_before_allocating(tmp_path, capsys, monkeypatch):
    from gsom_env import limits

    traj = tmp_path / "traj.csv"
    _pairs_table().to_csv(traj, index=False)
    monkeypatch.setattr(limits, "available_memory_bytes", lambda: 200 * 1024**2)
    t0 = time.perf_counter()
    assert main(["reconstruct", str(traj), "--dx-m", "1e-4", "--dt-s", "1", "--out", str(tmp_path / "c.csv")]) == 2
    err = _err(capsys)
    assert "memory" in err and "--dx-m" in err and time.perf_counter() - t0 < 10
    assert main(["reconstruct", str(traj), "--dx-m", "5", "--dt-s", "1", "--out", str(tmp_path / "c.csv")]) == 0


def test_edie_memory_estimate_bounds_what_it_measures():
    from gsom_env.recon.edie import memory_estimate

    # measured on a 30 x 200 000 grid with 590 000 occupied cells: 283 MB peak
    assert memory_estimate(30, 200_000, 590_000, per_vehicle=False) >= 283e6
    assert memory_estimate(30, 200_000, 590_000, per_vehicle=False) < 3 * 283e6


# ------------------------------------------------------------------------------------ cells tables
def _cells(path, rows=None, **cols):
    n = 40
    t0 = np.repeat(np.arange(4) * 10.0, 10)
    x0 = np.tile(np.arange(10) * 20.0, 4)
    rho = 0.02 + 0.04 * np.abs(np.sin(np.arange(n)))
    v = 25.0 * (1 - rho / 0.14)
    d = pd.DataFrame(
        {
            "t0_s": t0,
            "t1_s": t0 + 10,
            "x0_m": x0,
            "x1_m": x0 + 20,
            "density_vpm": rho,
            "flow_vps": rho * v,
            "speed_mps": v,
            "n_vehicles": 3,
        }
    )
    for k, val in cols.items():
        d[k] = d[k].astype(object)
        d.loc[5, k] = val
    if rows is not None:
        d = rows(d)
    d.to_csv(path, index=False)
    return path


@pytest.mark.parametrize(
    "rows, cols, words",
    [
        (lambda d: pd.concat([d, d.iloc[[7]]], ignore_index=True), {}, ["rows 7 and 40", "appears twice"]),
        (lambda d: d.iloc[:1], {}, ["1 time row", ">= 2"]),
        (lambda d: d.iloc[:0], {}, ["has no rows", "only a header"]),
        (None, {"speed_mps": -3.0}, ["row 5", "'speed_mps' = -3.0"]),
        (None, {"density_vpm": 1.4e5}, ["row 5", "'density_vpm' = 140000.0", "veh/km"]),
        (None, {"speed_mps": "fast"}, ["row 5", "'speed_mps' is not a number"]),
        (None, {"density_vpm": np.nan}, ["row 5", "'density_vpm' = nan"]),
    ],
)
def test_macro_refuses_bad_cells_tables_naming_file_row_and_column(tmp_path, capsys, rows, cols, words):
    cells = _cells(tmp_path / "cells.csv", rows, **cols)
    assert main(["macro", "--cells", str(cells), "--model", "arz", "--out", str(tmp_path / "m")]) == 2
    err = _err(capsys)
    assert str(cells) in err and all(w in err for w in words), err
    assert not (tmp_path / "m").exists()


@pytest.mark.parametrize(
    "cols, words",
    [
        ({"speed_mps": -3.0}, ["row 5", "'speed_mps' = -3.0"]),
        ({"density_vpm": 1.4e5}, ["row 5", "'density_vpm' = 140000.0"]),
        ({"speed_mps": "12 m/s"}, ["row 5", "'speed_mps' is not a number", "'12 m/s'"]),
    ],
)
def test_fd_fit_and_eval_name_the_file_row_and_column_of_bad_inputs(tmp_path, capsys, cols, words):
    from gsom_env.recon.fd import GreenshieldsFD, save_analytic

    fd = tmp_path / "fd.safetensors"
    save_analytic(GreenshieldsFD(25.0, 0.14), fd)
    cells = _cells(tmp_path / "cells.csv", None, **cols)
    for argv in (
        ["fd", "eval", str(fd), str(cells)],
        ["fd", "fit", str(cells), "--inputs", "rho", "--out", str(tmp_path / "o.safetensors")],
    ):
        assert main(argv) == 2
        err = _err(capsys)
        assert str(cells) in err and all(w in err for w in words), err


def test_macro_runs_on_a_valid_ring_cells_table(tmp_path, capsys):
    cells = _cells(tmp_path / "cells.csv")
    assert main(["macro", "--cells", str(cells), "--model", "arz", "--out", str(tmp_path / "m")]) == 0
    errors = json.loads(capsys.readouterr().out)
    assert all(np.isfinite(v) for v in errors.values() if isinstance(v, float))


def test_macro_refuses_a_grid_that_cannot_fit(tmp_path, capsys, monkeypatch):
    from gsom_env import limits

    cells = _cells(tmp_path / "cells.csv")
    monkeypatch.setattr(limits, "available_memory_bytes", lambda: 1000)
    assert main(["macro", "--cells", str(cells), "--model", "arz", "--out", str(tmp_path / "m")]) == 2
    err = _err(capsys)
    assert "memory" in err and "4 x 10" in err and "--sub-cells" in err


# ------------------------------------------------------------------------------- import-pairs
@pytest.mark.parametrize(
    "text, words",
    [
        ("t,v_follower,v_leader,spacing\n", ["has no rows", "only a header"]),
        ("", ["is empty"]),
        ("t,v_follower,v_leader,spacing\n0,10,10,20\n0.1,,10,20\n", ["row 1", "'v_follower'", "nan", "--drop-bad"]),
        ("t,v_follower,v_leader,spacing\n0,10,10,20\n0.2,10,10,20\n0.1,10,10,20\n", ["row 2", "goes backwards"]),
    ],
)
def test_import_pairs_names_the_files_row(tmp_path, capsys, text, words):
    src = tmp_path / "pairs.csv"
    src.write_text(text)
    assert main(["import-pairs", str(src), "--layout", "long", "--out", str(tmp_path / "t.csv")]) == 2
    err = _err(capsys)
    assert str(src) in err and all(w in err for w in words), err


# ------------------------------------------------------------------------------------ data
def test_data_fetch_offline_says_offline_and_where_to_put_the_files(tmp_path):
    import requests

    from gsom_env.datasets.registry import DATASETS, fetch
    from gsom_env.errors import GsomError

    def offline(url, output_file, pooch_obj=None):
        raise requests.exceptions.ConnectionError(
            "HTTPSConnectionPool(host='raw.githubusercontent.com', port=443): Max retries exceeded (Caused by "
            "NameResolutionError(\"Failed to resolve 'raw.githubusercontent.com'\"))"
        )

    with pytest.raises(GsomError) as e:
        fetch("cats_acc_tampa", tmp_path, downloader=offline)
    msg = str(e.value)
    assert "offline?" in msg and str(tmp_path / "cats_acc_tampa") in msg and DATASETS["cats_acc_tampa"].source in msg
    assert "gsom-env data list --verify" in msg


def test_data_list_does_not_count_a_damaged_copy_as_present(tmp_path, monkeypatch, capsys):
    import hashlib

    from gsom_env.datasets import registry
    from gsom_env.datasets.registry import Dataset, RemoteFile, dataset_status

    src = tmp_path / "up.csv"
    src.write_bytes(b"t,v\n0,1\n1,2\n")
    f = RemoteFile("a.csv", src.as_uri(), hashlib.sha256(src.read_bytes()).hexdigest(), src.stat().st_size)
    reg = {"demo": Dataset("demo", "demo", "o/r", "0" * 40, "", "x", "none", (f,))}
    folder = tmp_path / "data" / "demo"
    folder.mkdir(parents=True)
    (folder / "a.csv").write_bytes(b"t,v\n0,1\n")  # truncated
    st = dataset_status("demo", tmp_path / "data", registry=reg)
    assert st["present"] == 0 and st["corrupt"][0]["file"] == "a.csv" and "size" in st["corrupt"][0]["reason"]
    (folder / "a.csv").write_bytes(b"t,v\n0,1\n1,3\n")  # same size, other content
    assert dataset_status("demo", tmp_path / "data", registry=reg)["present"] == 1
    st = dataset_status("demo", tmp_path / "data", registry=reg, verify=True)
    assert st["present"] == st["verified"] == 0 and "SHA-256" in st["corrupt"][0]["reason"]
    monkeypatch.setattr(registry, "DATASETS", reg)
    monkeypatch.setenv("GSOM_ENV_DATA", str(tmp_path / "data"))
    assert main(["data", "list", "--verify"]) == 0
    assert "0/1 files here" in (out := capsys.readouterr().out) and "CORRUPT" in out


# ---------------------------------------------------------------------------- temporary files
def test_a_killed_writers_temporary_is_swept_by_the_next_write_and_nothing_else(tmp_path):
    from gsom_env.fileio import TEMP_PATTERN, write_text_atomic

    code = (
        "import sys, time\nfrom gsom_env.fileio import atomic_path\n"
        f"with atomic_path({str(tmp_path / 'cells.csv')!r}) as t:\n"
        "    t.write_bytes(b'x' * 10000)\n    print(t.name, flush=True)\n    time.sleep(60)\n"
    )
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env={**os.environ})
    name = p.stdout.readline().strip()
    assert TEMP_PATTERN.match(name), name
    write_text_atomic(tmp_path / "other.txt", "x")  # its writer is alive: kept
    assert (tmp_path / name).exists()
    p.kill()
    p.wait()
    keep = [".hidden", ".cells.csv.swp", "cells.gsomtmp-notes.txt", ".x.gsomtmp-zz-1-abcdefgh.csv"]
    for k in keep:
        (tmp_path / k).write_text("mine")
    write_text_atomic(tmp_path / "other.txt", "y")
    assert not (tmp_path / name).exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(keep + ["other.txt"])


def test_a_failing_write_leaves_no_temporary(tmp_path):
    from gsom_env.fileio import atomic_path

    with pytest.raises(RuntimeError):
        with atomic_path(tmp_path / "out.csv") as t:
            t.write_text("half")
            raise RuntimeError("interrupted")
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------- policy folders
def test_a_corrupt_policy_safetensors_is_called_corrupt_not_pickled(tmp_path):
    from agents.policy_io import POLICY_FORMAT, load_policy_folder
    from gsom_env.errors import FileFormatError

    block = {
        "format": POLICY_FORMAT,
        "algo": "ppo",
        "net_arch": [8],
        "activation": "tanh",
        "observation_space": {"shape": [3], "low": [-1.0] * 3, "high": [1.0] * 3},
        "action_space": {"shape": [1], "low": [-1.0], "high": [1.0]},
        "normalization": False,
    }
    (tmp_path / "config.json").write_text(json.dumps({"policy": block}))
    # a truncated safetensors whose header length starts with byte 0x80 (a 384-byte header)
    (tmp_path / "policy.safetensors").write_bytes((384).to_bytes(8, "little") + b'{"a":')
    with pytest.raises(FileFormatError) as e:
        load_policy_folder(tmp_path)
    msg = str(e.value)
    assert "corrupt" in msg and "does not apply" in msg and "pass --trust-pickle" not in msg
