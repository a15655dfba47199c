import json

import numpy as np
import pytest

from gsom_env.experiments.omega_fd import OmegaFDConfig, run_omega_fd

from ..conftest import data_path


def test_arizona_cells_divide_the_ring_after_the_start_up_with_all_cell_errors(tmp_path):
    root = data_path("ring_stern2018_arizona_expA").parent
    cfg = OmegaFDConfig(epochs=20, generations=2, split_seeds=(0, 1), datasets=("arizona_ring",))
    res = run_omega_fd(tmp_path, cfg, data_dir=root, progress=False)["arizona_ring"]
    lo, hi = res["cell_width_range_m"]
    assert lo == pytest.approx(hi, rel=1e-9) and res["grid"] == [12, 5]  # no sliver column
    assert res["window_s"] == [30.0, 390.0] and res["cells"] == 60
    cal = res["calibrated"]
    for fd in ("V(rho)", "V(rho,omega)"):
        r = cal[fd]
        assert np.isfinite(r["E_FD_all_cells_pct"]) and r["all_cells"] > r["test_cells"]
    spread = cal["split_seeds"]["V(rho) E_FD_test_pct"]
    assert len(spread["per_seed"]) == 2 and spread["min"] <= spread["max"]
    saved = json.loads((tmp_path / "omega_fd.json").read_text())
    assert saved["results"]["arizona_ring"]["grid"] == [12, 5]
    assert "all cells" in (tmp_path / "table.md").read_text()
    assert (tmp_path / "fd_scatter_omega.png").stat().st_size > 0
