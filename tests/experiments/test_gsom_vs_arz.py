import json
from dataclasses import replace

import numpy as np
import pytest

from gsom_env.experiments.gsom_vs_arz import MODELS, GsomArzConfig, prepare_case, run_gsom_vs_arz

from ..conftest import data_path
from .test_hetero_platoon import SMALL

TINY = GsomArzConfig(
    fd_epochs=30,
    platoon_fd_epochs=30,
    generations=3,
    platoon=SMALL,
    platoon_cell_dx_m=50.0,
    horizons=(1,),
    datasets=("hetero_platoon_ring",),
)


def test_contract_keys_files_and_baselines_on_a_small_platoon_ring(tmp_path):
    res = run_gsom_vs_arz(tmp_path, TINY, json_out=tmp_path / "e.json", progress=False)
    saved = json.loads((tmp_path / "e.json").read_text())
    assert saved == json.loads(json.dumps(res))
    by = saved["hetero_platoon_ring"]
    assert set(by) == set(MODELS) >= {"gsom", "arz", "lwr", "constant", "persistence"}
    for e in by.values():
        for k in ("density", "speed", "flow", "density_rel_l2", "speed_rel_l2", "flow_rel_l2"):
            assert np.isfinite(e[k]) and e[k] >= 0
    det = json.loads((tmp_path / "details.json").read_text())["hetero_platoon_ring"]
    assert det["grid"] == [4, 10] and det["cell_dx_m"] == 50.0
    assert det["arz_pressure"]["gamma"] >= 0.5 and det["arz_pressure"]["v_ref_mps"] <= 40.0
    assert set(det["rolling"]["H1"]) == set(MODELS) - {"constant"}
    assert 0 < det["heterogeneity"]["explained_share"] <= 1
    for f in ("table.md", "errors.png", "space_time_hetero_platoon_ring_gsom.png"):
        assert (tmp_path / f).stat().st_size > 0


def test_arizona_case_starts_after_the_start_up_on_cells_that_divide_the_ring():
    root = data_path("ring_stern2018_arizona_expA").parent
    cfg = replace(TINY, generations=2, datasets=("arizona_ring",))
    case = prepare_case("arizona_ring", cfg, root)
    f = case.facts
    assert f["window_s"] == [30.0, 390.0]
    assert f["grid"] == [12, 5]
    assert f["cell_dx_m"] * 5 == pytest.approx(f["ring_length_m"], rel=1e-12)
    # the first kept row moves at the steady speed, not the start-up's crawl
    assert np.nanmean(case.obs.speed_mps[0]) > 2.5
