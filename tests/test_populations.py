"""The shipped calibrated driver populations: present, well-formed, selectable by name, packaged."""

import hashlib
import json
from fnmatch import fnmatch
from importlib import resources
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from gsom_env.datasets.registry import DATASETS
from gsom_env.micro.population import DriverDistribution
from gsom_env.populations import DATA_DIR, KEPT_COLUMNS, list_populations, population_info, resolve_drivers
from gsom_env.recon.calibrate import param_bounds
from gsom_env.recon.drivers import DRIVER_COLUMNS, PARAM_COLUMNS, STAGES

ROOT = Path(__file__).resolve().parents[1]
# name: (vehicle type, registry dataset, fewest ok rows)
SHIPPED = {
    "ngsim_i80": ("HV", "ngsim_i80_cf_pairs", 100),
    "openacc_human": ("HV", "openacc_astazero_pairs", 8),
    "openacc_acc": ("AV", "openacc_astazero_pairs", 8),
    "cats_hv": ("HV", "cats_acc_tampa", 20),
    "cats_acc": ("AV", "cats_acc_tampa", 20),
}


def _read(name: str) -> pd.DataFrame:
    return pd.read_csv(resolve_drivers(name))


def test_the_shipped_names_are_listed():
    assert list_populations() == sorted(SHIPPED)


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_each_table_has_the_documented_columns_and_finite_in_bound_parameters(name):
    vtype, dataset, min_ok = SHIPPED[name]
    path = resolve_drivers(name)
    assert path == DATA_DIR / f"{name}.csv" and path.is_file()
    assert path.stat().st_size < 100_000  # small derived tables, never trajectories
    d = _read(name)
    cols = list(d.columns)
    assert set(DRIVER_COLUMNS) | set(STAGES) <= set(cols)
    assert cols == [c for c in KEPT_COLUMNS if c in cols]  # the order `gsom-env attributes` writes
    assert (d["vehicle_type"] == vtype).all()
    assert d["vehicle_id"].is_unique
    assert (d["pair_status"] != "no_leader").all()
    ok = d[d["status"] == "ok"]
    assert len(ok) >= min_ok
    assert set(d["status"]) <= {"ok", "too_short", "nan_samples", "calib_failed"}
    for _, r in ok.iterrows():
        b = param_bounds(float(r["dt_s"]))
        x = r[list(PARAM_COLUMNS)].to_numpy(float)
        assert np.isfinite(x).all(), (name, r["vehicle_id"])
        assert ((x >= b[:, 0] - 1e-9) & (x <= b[:, 1] + 1e-9)).all(), (name, r["vehicle_id"], x)
    assert np.isfinite(ok[["E_s_pct", "E_v_pct", "objective"]].to_numpy(float)).all()
    assert (ok["calib_status"].isin(["ok", "not_converged"])).all()


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_provenance_beside_each_table_matches_the_registry_and_the_file(name):
    vtype, dataset, _ = SHIPPED[name]
    info = population_info(name)
    ds = DATASETS[dataset]
    assert info["source"] == {
        "dataset": dataset,
        "repo": ds.repo,
        "commit": ds.commit,
        "url": ds.source,
        "terms": ds.terms,
    }
    assert "no license stated upstream" in info["source"]["terms"] and info["cite"]
    assert info["vehicle_type"] == vtype and info["build"]["seed"] == 0
    assert any(c.startswith("python scripts/build_populations.py --data-dir") for c in info["build"]["commands"])
    # the table is the file the build wrote (not edited since), and the summary describes it
    assert hashlib.sha256(resolve_drivers(name).read_bytes()).hexdigest() == info["sha256"]
    d = _read(name)
    ok = d[d["status"] == "ok"]
    s = info["summary"]
    assert s["rows"] == len(d) and s["ok"] == len(ok)
    assert s["params_ok"]["tau_s"]["median"] == pytest.approx(ok["tau_s"].median())
    assert info["columns"] == list(d.columns)
    md = (DATA_DIR / f"{name}.md").read_text()
    assert ds.repo in md and info["sha256"] in md


def test_a_name_that_is_neither_a_file_nor_shipped_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError) as err:
        resolve_drivers("ngsim_i81")
    msg = str(err.value)
    assert "ngsim_i81" in msg and "neither an existing file nor a shipped population" in msg
    assert all(n in msg for n in SHIPPED) and "must exist" in msg
    with pytest.raises(FileNotFoundError, match="neither an existing file"):
        resolve_drivers(tmp_path / "missing" / "drivers.csv")


def test_an_existing_path_wins_over_a_shipped_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "ngsim_i80").write_text("vehicle_id\n")
    assert resolve_drivers("ngsim_i80") == Path("ngsim_i80")
    mine = tmp_path / "mine.csv"
    mine.write_text("x\n")
    assert resolve_drivers(mine) == mine and resolve_drivers(str(mine)) == Path(str(mine))


def test_driver_distribution_takes_the_ok_rows_of_the_right_type():
    for name, (vtype, _, _) in SHIPPED.items():
        d = _read(name)
        n_ok = int((d["status"] == "ok").sum())
        if vtype == "HV":
            dist = DriverDistribution.from_drivers_table(d)
        else:  # AV tables are for the AV slots (av_drivers_csv: every row, vehicle_type=None)
            with pytest.raises(ValueError, match="no usable calibrated drivers"):
                DriverDistribution.from_drivers_table(d)
            dist = DriverDistribution.from_drivers_table(d, vehicle_type=None)
        assert len(dist.table) == n_ok
        draw = dist.sample((3, 7), np.random.default_rng(0))
        vf = set(d.loc[d["status"] == "ok", "v_free_mps"].round(12))
        assert set(np.round(draw.params.v_free_mps.ravel(), 12)) <= vf


def test_package_data_ships_every_population_file():
    tomllib = pytest.importorskip("tomllib", reason="tomllib is in the standard library from Python 3.11")
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    globs = cfg["tool"]["setuptools"]["package-data"]["gsom_env.populations"]
    files = sorted(p.name for p in DATA_DIR.iterdir() if p.is_file())
    assert {f"{n}.{ext}" for n in SHIPPED for ext in ("csv", "json", "md")} <= set(files)
    for f in files:
        assert any(fnmatch(f"data/{f}", g) for g in globs), f
    root = resources.files("gsom_env.populations")
    for n in SHIPPED:
        assert root.joinpath("data", f"{n}.csv").is_file() and root.joinpath("data", f"{n}.json").is_file()
        json.loads(root.joinpath("data", f"{n}.json").read_text())


# ------------------------------------------------------------------ every consumer takes a name
def test_read_drivers_takes_a_shipped_name_and_a_real_path_still_wins(tmp_path, monkeypatch):
    from gsom_env.recon.drivers import read_drivers

    d = read_drivers("ngsim_i80")
    assert len(d) == population_info("ngsim_i80")["summary"]["rows"]
    monkeypatch.chdir(tmp_path)
    d.head(3).to_csv(tmp_path / "ngsim_i80", index=False)
    assert len(read_drivers("ngsim_i80")) == 3  # the file in the working folder, not the shipped table
    with pytest.raises(FileNotFoundError, match="neither an existing file nor a shipped population"):
        read_drivers("ngsim_i8O")


def test_gym_env_config_takes_a_population_name():
    import gymnasium as gym

    import gsom_env  # noqa: F401
    from gsom_env.envs import ENV_ID

    cfg = {"drivers_csv": "ngsim_i80", "av_policy": "human", "warmup_s": 10.0, "control_steps": 20}
    env = gym.make(ENV_ID, config=cfg)
    obs, info = env.reset(seed=3)
    for _ in range(20):
        obs, r, term, trunc, info = env.step(env.action_space.sample() * 0)
    assert trunc and not term and np.isfinite(r)
    d = _read("ngsim_i80")
    vf = set(d.loc[d["status"] == "ok", "v_free_mps"].round(12))
    drawn = env.unwrapped.core.driver_params(0).v_free_mps
    assert set(np.round(drawn, 12)) <= vf  # every driver (the AV slot included) from the table
    env.close()
    with pytest.raises(FileNotFoundError, match="shipped population"):
        gym.make(ENV_ID, config={**cfg, "drivers_csv": "no_such_population"}).reset(seed=0)


def test_data_list_shows_the_shipped_populations(capsys):
    from gsom_env.cli import main

    assert main(["data", "list", "--json"]) == 0
    pops = json.loads(capsys.readouterr().out)["populations"]
    assert [p["name"] for p in pops] == sorted(SHIPPED)
    assert {p["name"]: p["ok"] for p in pops}["ngsim_i80"] == population_info("ngsim_i80")["summary"]["ok"]
    assert main(["data", "list"]) == 0
    out = capsys.readouterr().out
    assert "shipped with the package" in out and all(n in out for n in SHIPPED)
