from pathlib import Path

from gsom_env.experiments.script_args import default_data_dir


def test_scripts_read_shared_data_next_to_the_repository_when_it_exists(tmp_path, monkeypatch):
    monkeypatch.delenv("GSOM_ENV_DATA", raising=False)
    script = tmp_path / "repo" / "scripts" / "reproduce_x.py"
    script.parent.mkdir(parents=True)
    (tmp_path / "shared" / "data").mkdir(parents=True)
    assert default_data_dir(script) == (tmp_path / "shared" / "data").resolve()


def test_a_clone_without_shared_data_uses_the_fetch_folder(tmp_path, monkeypatch):
    monkeypatch.delenv("GSOM_ENV_DATA", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    script = tmp_path / "repo" / "scripts" / "reproduce_x.py"
    script.parent.mkdir(parents=True)
    from gsom_env.datasets.base import default_data_dir as fetched

    got = default_data_dir(script)
    assert got == fetched() and "shared" not in Path(got).parts


def test_gsom_env_data_wins(tmp_path, monkeypatch):
    monkeypatch.setenv("GSOM_ENV_DATA", str(tmp_path / "mine"))
    assert default_data_dir(tmp_path / "repo" / "scripts" / "x.py") == (tmp_path / "mine").resolve()
