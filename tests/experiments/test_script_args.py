from gsom_env.experiments.script_args import default_data_dir


def test_scripts_read_the_folder_gsom_env_data_fetch_fills(tmp_path, monkeypatch):
    monkeypatch.delenv("GSOM_ENV_DATA", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    from gsom_env.datasets.base import default_data_dir as fetched

    got = default_data_dir(tmp_path / "repo" / "scripts" / "reproduce_x.py")
    assert got == fetched() and "shared" not in got.parts


def test_gsom_env_data_wins(tmp_path, monkeypatch):
    monkeypatch.setenv("GSOM_ENV_DATA", str(tmp_path / "mine"))
    assert default_data_dir(tmp_path / "repo" / "scripts" / "x.py") == (tmp_path / "mine").resolve()
