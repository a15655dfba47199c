import importlib.util
from pathlib import Path

import numpy as np


def _script():
    path = Path(__file__).resolve().parents[1] / "scripts" / "calibration_reliability.py"
    spec = importlib.util.spec_from_file_location("calibration_reliability", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_reliability_cache_round_trips_without_pickle(tmp_path):
    mod = _script()
    cache = {
        ("cats", "default", 3): {"obj": np.array([1.5, 2.5]), "params": np.ones((2, 5)), "seconds": 1.25},
        ("cats", "scipy_de_pop100_g1000", 0): {"obj": np.array([1.0, 2.0]), "evals": 100100.0},
    }
    p = tmp_path / "cache.npz"
    mod.save_cache(p, cache)
    with np.load(p, allow_pickle=False) as z:  # a plain .npz: nothing in it needs unpickling
        assert len(z.files) == 5
    back = mod.load_cache(p)
    assert set(back) == set(cache)
    for k, d in cache.items():
        for f, v in d.items():
            np.testing.assert_array_equal(back[k][f], v)
    assert isinstance(back[("cats", "default", 3)]["seconds"], float)
