import json

from gsom_env.experiments import fd_table
from gsom_env.experiments.fd_table import DatasetSpec
from gsom_env.experiments.sensitivity import SensitivityConfig, run_sensitivity
from gsom_env.recon.mapping import FEATURE_SETS


def test_sensitivity_runs_every_experiment_on_a_tiny_dataset(tmp_path, tiny_cells, monkeypatch):
    monkeypatch.setitem(fd_table.DATASETS, "tiny", DatasetSpec(lambda d, cfg: tiny_cells, 0.6, ("sum",), "sum", "tiny"))
    cfg = SensitivityConfig(dataset="tiny", fd_epochs=20, mapping_epochs=5, ratios=(0.3, 0.6), sizes=((2, 5),))
    res = run_sensitivity(tmp_path, cfg, progress=False)
    assert res["dataset"] == "tiny" and res["fallback_from"] is None
    assert set(res["ratio"]) == {"0.3", "0.6"} and set(res["features"]) == set(FEATURE_SETS)
    assert set(res["split"]) == {"density", "omega", "time"} and set(res["size"]) == {"2x5"}
    assert json.loads((tmp_path / "sensitivity.json").read_text())["cells"] == len(tiny_cells)
    for f in ("sensitivity.md", "sensitivity.png"):
        assert (tmp_path / f).stat().st_size > 0
