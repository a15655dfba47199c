import numpy as np
import pandas as pd
import pytest

from gsom_env.experiments.ring_data import ring_cell_width, steady_window, whole_rows_end


def test_cell_width_divides_the_ring():
    dx = ring_cell_width(260.095, 52.0)
    assert dx == pytest.approx(52.019)
    assert 260.095 / dx == pytest.approx(5.0, abs=1e-12)
    assert ring_cell_width(800.0, 40.0) == 40.0
    assert ring_cell_width(100.0, 1000.0) == 100.0  # at least one cell
    with pytest.raises(ValueError):
        ring_cell_width(0.0, 10.0)


def test_steady_window_drops_the_start_up_and_the_final_stop():
    t = np.arange(0, 420, 0.5)
    v = np.where(t < 20, 0.1 * t, 3.0) + 0.05 * np.sin(t)  # crawls up to 2 m/s in the first 20 s
    v = np.where(t >= 410, 0.5, v)  # and stops in the last 10 s
    df = pd.DataFrame({"time_s": np.tile(t, 2), "speed_mps": np.tile(v, 2)})
    assert steady_window(df) == (20.0, 410.0)
    assert whole_rows_end(20.0, 410.0, 30.0) == 410.0
    assert whole_rows_end(20.0, 400.0, 30.0) == 380.0
    with pytest.raises(ValueError, match="fewer than 2 rows"):
        whole_rows_end(0.0, 50.0, 30.0)


def test_pin_torch_threads_sets_and_reports():
    import torch

    from gsom_env.experiments.runtime import pin_torch_threads

    old = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        assert pin_torch_threads() == 2 and torch.get_num_threads() == 1
        assert pin_torch_threads() == 1
    finally:
        torch.set_num_threads(old)
