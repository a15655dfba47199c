import json
from dataclasses import replace

import numpy as np
import pytest

from gsom_env.experiments.gsom_vs_arz import MODELS, GsomArzConfig, evaluate_recording, run_gsom_vs_arz
from gsom_env.experiments.macro_protocol import ProtocolConfig

from ..conftest import data_path

TINY_PROTOCOL = ProtocolConfig(fd_epochs=20, generations=3, max_fit_cells=64, calibration_window_s=30.0)


def tiny_scenario_file(tmp_path):
    """21 tiny scenarios (the loader wants 20+), a small platoon ring among them."""
    base = dict(kind="population", humans="appendix_c:AV2", n_vehicles=10, ring_length_m=300.0, duration_s=40.0)
    scen = [
        dict(
            name="hetero_platoon_ring",
            kind="hetero_platoon",
            platoon_size=8,
            ring_length_m=500.0,
            duration_s=40.0,
            cell_dx_m=50.0,
            perturbation=0.1,
        ),
        dict(base, name="mixed_av1", avs="appendix_c:AV1", av_share=0.3, cell_dx_m=60.0, seed=1),
    ]
    scen += [dict(base, name=f"s{i}", cell_dx_m=60.0, seed=10 + i) for i in range(19)]
    p = tmp_path / "scenarios.json"
    p.write_text(json.dumps({"version": 1, "scenarios": scen, "quick": [d["name"] for d in scen[:5]]}))
    return p


def test_json_contract_win_rates_and_calibration_on_tiny_scenarios(tmp_path):
    cfg = GsomArzConfig(
        protocol=TINY_PROTOCOL,
        scenarios=("hetero_platoon_ring", "mixed_av1", "s0"),
        scenario_file=str(tiny_scenario_file(tmp_path)),
        arizona=False,
    )
    res = run_gsom_vs_arz(tmp_path, cfg, json_out=tmp_path / "e.json", progress=False)
    saved = json.loads((tmp_path / "e.json").read_text())
    assert [it["name"] for it in saved["scenarios"]] == ["hetero_platoon_ring", "mixed_av1", "s0"]
    for it in saved["scenarios"]:
        assert it["status"] == "ok"
        for m in ("gsom", "arz", "lwr", "constant", "persistence", "arz_neural", "lwr_multiclass", "arz_sim"):
            for f in ("speed", "density", "flow"):
                rms, mab = it[m][f"test_{f}_pct"], it[m][f"test_{f}_mean_abs_pct"]
                assert np.isfinite(rms) and 0 <= mab <= rms + 1e-9  # the paper's RMS is never below the mean
            assert np.isfinite(it[m]["test_speed_1row_pct"])
        assert it["fits"]["arz"]["method"].startswith("fixed effects")
        assert it["fits"]["drivers"]["source"].startswith("calibrated OVM")
    pair = saved["win_rate"]["gsom_vs_arz"]
    assert pair["n"] == 3 and 0 <= pair["ci95"][0] <= pair["rate"] <= pair["ci95"][1] <= 1
    assert len(saved["win_rate"]) == len(MODELS) * (len(MODELS) - 1) // 2
    assert set(saved["paired_difference"]["gsom_vs_lwr"]) >= {"mean", "ci95", "bootstrap_ci95", "n"}
    cal = saved["calibration"]
    assert set(cal["models"]) == set(MODELS) and "never the simulation's" in cal["gsom_attributes"]
    # the per-dataset entries of DESIGN 4, here for the platoon ring
    by = saved["hetero_platoon_ring"]
    assert set(by) == set(MODELS) and all(set(by[m]) >= {"density", "speed", "flow"} for m in MODELS)
    assert by["gsom"]["speed"] == saved["scenarios"][0]["gsom"]["test_speed_pct"]
    assert 0 < saved["scenarios"][0]["heterogeneity"]["explained_share"] <= 1
    assert saved["scenario_file"]["subset"] == list(cfg.scenarios)
    for f in ("table.md", "errors.png", "win_rate.png", "space_time_hetero_platoon_ring_gsom.png"):
        assert (tmp_path / f).stat().st_size > 0
    assert "Win rates" in (tmp_path / "table.md").read_text()
    assert res["scenarios"][1]["name"] == "mixed_av1"
    with pytest.raises(ValueError, match="unknown scenario"):
        run_gsom_vs_arz(tmp_path, replace(cfg, scenarios=("nope",)), progress=False)


def test_the_arizona_recording_is_split_by_time():
    root = data_path("ring_stern2018_arizona_expA").parent
    cfg = GsomArzConfig(protocol=replace(TINY_PROTOCOL, calibration_window_s=180.0), plots=False)
    rec = evaluate_recording(cfg, root)
    assert rec["split"] == "time_blocked" and rec["window_s"] == [30.0, 390.0]
    assert rec["train_rows"] == 6 and rec["test_rows_scored"] == 6
    assert rec["grid_train"] == [6, 5] and rec["grid_test"] == [7, 5]
    assert rec["scored_cells"] <= 30 and np.isfinite(rec["gsom"]["test_speed_pct"])
