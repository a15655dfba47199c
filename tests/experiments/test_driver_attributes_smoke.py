"""The driver-attributes study end to end on the smallest real dataset (the CATS 1 Hz runs)."""

import json

from gsom_env.experiments.driver_attributes import DriverStudyConfig, run_driver_attributes

from ..conftest import data_path


def test_driver_study_on_the_one_hz_runs_writes_every_output(tmp_path):
    root = data_path("cats_acc_tampa").parent
    cfg = DriverStudyConfig(generations=60, islands=2, datasets=("cats_1hz",))
    s = run_driver_attributes(tmp_path, cfg, data_dir=root, progress=False)
    st = s["datasets"]["cats_1hz"]
    assert st["vehicles"] == 18 and st["calibrated"] == 9
    assert 0 <= st["share_any_param_at_bound"] <= 1 and "E_s_var_median_pct" in st
    for f in ("drivers_cats_1hz.csv", "param_hist.png", "jerk_scatter.png", "ce_omega.png", "summary.md"):
        assert (tmp_path / f).stat().st_size > 0, f
    assert json.loads((tmp_path / "summary.json").read_text())["config"]["datasets"] == ["cats_1hz"]


def test_an_absent_dataset_is_skipped_with_the_reason(tmp_path):
    root = data_path("cats_acc_tampa").parent
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "cats_acc_tampa").symlink_to(root / "cats_acc_tampa")
    cfg = DriverStudyConfig(generations=20, islands=2, datasets=("cats_1hz", "arizona_ring"))
    s = run_driver_attributes(tmp_path / "out", cfg, data_dir=tmp_path / "data", progress=False)
    assert "gsom-env data fetch ring_stern2018_arizona_expA" in s["skipped"]["arizona_ring"]
