"""The data registry: local (file://) registries only; no test touches the network."""

import hashlib
import json

import numpy as np
import pandas as pd
import pytest

from gsom_env.cli import main
from gsom_env.datasets import registry
from gsom_env.datasets.registry import DATASETS, Dataset, RemoteFile, dataset_dir, dataset_status, fetch
from gsom_env.errors import GsomError

from ..conftest import DATA_DIR, data_path


def _local_registry(tmp_path, files: dict) -> dict:
    src = tmp_path / "upstream"
    src.mkdir()
    entries = []
    for rel, data in files.items():
        p = src / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
        entries.append(RemoteFile(rel, p.as_uri(), hashlib.sha256(data).hexdigest(), len(data)))
    ds = Dataset("demo_pairs", "demo", "owner/repo", "0" * 40, "", "load_demo", "none", tuple(entries))
    return {"demo_pairs": ds}


def test_fetch_downloads_checks_and_keeps_files(tmp_path):
    reg = _local_registry(tmp_path, {"a.csv": b"t,v\n0,1\n", "sub/b.json": b"{}"})
    folder = fetch("demo_pairs", tmp_path / "data", registry=reg)
    assert (folder / "a.csv").read_bytes() == b"t,v\n0,1\n" and (folder / "sub" / "b.json").exists()
    assert dataset_status("demo_pairs", tmp_path / "data", verify=True, registry=reg)["verified"] == 2
    mtime = (folder / "a.csv").stat().st_mtime_ns
    fetch("demo_pairs", tmp_path / "data", registry=reg)  # present with the right hash: kept
    assert (folder / "a.csv").stat().st_mtime_ns == mtime
    (folder / "a.csv").write_bytes(b"tampered")
    fetch("demo_pairs", tmp_path / "data", registry=reg)  # wrong hash: fetched again
    assert (folder / "a.csv").read_bytes() == b"t,v\n0,1\n"


def test_a_download_that_is_not_the_registered_file_is_refused(tmp_path):
    reg = _local_registry(tmp_path, {"a.csv": b"good"})
    (tmp_path / "upstream" / "a.csv").write_bytes(b"changed upstream")
    with pytest.raises(GsomError, match=r"demo_pairs/a.csv: .*not the registered file"):
        fetch("demo_pairs", tmp_path / "data", registry=reg)
    assert not (tmp_path / "data" / "demo_pairs" / "a.csv").exists()


def test_unknown_dataset_and_missing_folder_say_how_to_get_it(tmp_path, monkeypatch):
    with pytest.raises(GsomError, match="unknown dataset 'nope'"):
        fetch("nope", tmp_path)
    monkeypatch.setenv("GSOM_ENV_DATA", str(tmp_path))
    assert registry.data_dir() == tmp_path
    with pytest.raises(FileNotFoundError, match=r"gsom-env data fetch openacc_astazero_pairs"):
        dataset_dir("openacc_astazero_pairs")
    from gsom_env.datasets import load_openacc

    with pytest.raises(FileNotFoundError, match="gsom-env data fetch openacc_astazero_pairs"):
        load_openacc()  # the default is the registry's data folder, never ../shared/data


def test_default_data_dir_is_the_user_cache_not_a_relative_path(monkeypatch):
    monkeypatch.delenv("GSOM_ENV_DATA", raising=False)
    d = registry.data_dir()
    assert d.is_absolute() and "shared" not in d.parts and d.name == "gsom_env"


def test_loaders_read_a_dataset_found_through_gsom_env_data(tmp_path, monkeypatch):
    folder = tmp_path / "ngsim_i80_cf_pairs" / "train"
    folder.mkdir(parents=True)
    t = np.round(np.arange(10.0, 80.0, 0.1), 1)
    v = 30 + 5 * np.sin(t / 9)
    x = np.concatenate([[100.0], 100 + np.cumsum(0.5 * (v[1:] + v[:-1]) * 0.1)])
    pd.DataFrame(
        {
            "t": t,
            "x_follower": x,
            "v_follower": v,
            "a_follower": 0.0,
            "x_leader": x + 60,
            "v_leader": v,
            "a_leader": 0.0,
            "leader_length": 15.0,
            "spacing": 45.0,
            "dv": 0.0,
        }
    ).to_csv(folder / "p.csv", index=False)
    pd.DataFrame(
        {
            "src": ["final_I80_trajectories-0400pm-0415pm"],
            "follower": [7],
            "leader": [5],
            "lane": [2],
            "split": ["train"],
            "path": ["train/p.csv"],
        }
    ).to_csv(folder.parent / "manifest.csv", index=False)
    monkeypatch.setenv("GSOM_ENV_DATA", str(tmp_path))
    from gsom_env.datasets import load_ngsim_pairs

    d = load_ngsim_pairs()
    assert set(d.table.vehicle_id) == {"0400pm:7", "0400pm:5"}


def test_the_registered_hashes_are_those_of_the_shared_copies():
    data_path("openacc_astazero_pairs")
    for name, ds in DATASETS.items():
        st = dataset_status(name, DATA_DIR, verify=True)
        assert st["present"] == st["verified"] == len(ds.files), name
    urls = [f.url for ds in DATASETS.values() for f in ds.files]
    assert all(u.startswith("https://raw.githubusercontent.com/") for u in urls)
    assert all(len(f.sha256) == 64 for ds in DATASETS.values() for f in ds.files)


def test_data_cli_lists_and_fetches_from_a_local_registry(tmp_path, monkeypatch, capsys):
    reg = _local_registry(tmp_path, {"a.csv": b"x"})
    monkeypatch.setattr(registry, "DATASETS", {**DATASETS, **reg})
    monkeypatch.setenv("GSOM_ENV_DATA", str(tmp_path / "data"))
    assert main(["data", "list", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert {r["name"] for r in listed["datasets"]} >= {"demo_pairs", "openacc_astazero_pairs"}
    assert main(["data", "fetch", "demo_pairs", "--dest", str(tmp_path / "elsewhere")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["present"] == 1 and (tmp_path / "elsewhere" / "demo_pairs" / "a.csv").exists()
    assert main(["data", "fetch", "nope"]) == 2
    assert "unknown dataset 'nope'" in capsys.readouterr().err
