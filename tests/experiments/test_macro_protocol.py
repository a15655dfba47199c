"""The calibration protocol: no model sees a test row; what it fits, and from what."""

import numpy as np
import pytest

from gsom_env.experiments.macro_protocol import (
    MODELS,
    ProtocolConfig,
    calibrate_models,
    initial_fields,
    macro_data,
    one_row_ahead,
    predict_models,
    score_predictions,
    split_recording,
)
from gsom_env.experiments.ring_scenarios import RingScenario, simulate_scenario

CFG = ProtocolConfig(fd_epochs=20, generations=3, max_fit_cells=64, calibration_window_s=30.0)
SC = RingScenario(
    name="t",
    kind="population",
    humans="appendix_c:AV2",
    avs="appendix_c:AV1",
    av_share=0.3,
    n_vehicles=10,
    ring_length_m=300.0,
    duration_s=60.0,
    cell_dx_m=60.0,
    seed=4,
)


def _faster_after(table, t_split, factor=1.3):
    """The same recording with every vehicle 30 % faster after t_split (positions and speeds)."""
    out = table.copy()
    late = out["time_s"] > t_split
    for _, idx in out[late].groupby("vehicle_id").groups.items():
        vid = out.loc[idx[0], "vehicle_id"]
        at = out[(out["vehicle_id"] == vid) & (out["time_s"] <= t_split)]["position_m"].iloc[-1]
        out.loc[idx, "position_m"] = at + factor * (out.loc[idx, "position_m"] - at)
        out.loc[idx, "speed_mps"] *= factor
    out.attrs = dict(table.attrs)
    return out


@pytest.fixture(scope="module")
def recording():
    run = simulate_scenario(SC, "train")
    return run.table, dict(enumerate(run.classes))


def test_changing_the_test_rows_of_a_recording_changes_no_fitted_parameter(recording):
    table, classes = recording
    kw = dict(dx_m=60.0, dt_s=10.0, t0_s=0.0, t1_s=60.0, train_rows=3, classes=classes)
    train_a, test_a = split_recording(table, 300.0, **kw)
    train_b, test_b = split_recording(_faster_after(table, 30.0), 300.0, **kw)
    assert not np.allclose(test_a.fields.speed_mps[1:], test_b.fields.speed_mps[1:])  # the test rows did change
    np.testing.assert_array_equal(test_a.fields.speed_mps[0], test_b.fields.speed_mps[0])  # not the initial row
    cal_a, cal_b = calibrate_models(train_a, CFG), calibrate_models(train_b, CFG)
    pa, pb = cal_a.parameters(), cal_b.parameters()
    assert pa.keys() == pb.keys() and len(pa) > 10
    for k in pa:
        np.testing.assert_array_equal(pa[k], pb[k], err_msg=k)
    # ... and no prediction moves, while every model's test error does
    pred_a, pred_b = predict_models(cal_a, test_a, CFG), predict_models(cal_b, test_b, CFG)
    sa, sb = score_predictions(test_a, pred_a), score_predictions(test_b, pred_b)
    for m in MODELS:
        np.testing.assert_array_equal(pred_a[m].density_vpm, pred_b[m].density_vpm, err_msg=m)
        assert sa[m]["test_speed_pct"] != sb[m]["test_speed_pct"], m


def test_a_model_sees_only_the_first_test_row(recording):
    table, classes = recording
    test = macro_data(table, 300.0, dx_m=60.0, dt_s=10.0, t0_s=0.0, t1_s=60.0, classes=classes)
    init = initial_fields(test)
    assert np.all(np.isnan(init.speed_mps[1:])) and np.all(np.isnan(init.density_vpm[1:]))
    np.testing.assert_array_equal(init.density_vpm[0], test.fields.density_vpm[0])


def test_what_each_model_is_fitted_from(recording):
    table, classes = recording
    train, _ = split_recording(table, 300.0, dx_m=60.0, dt_s=10.0, t0_s=0.0, t1_s=60.0, train_rows=3, classes=classes)
    cal = calibrate_models(train, CFG)
    r = cal.reports
    assert r["drivers"]["drivers"] == 10 and r["drivers"]["source"].startswith("calibrated OVM")
    assert r["arz"]["vehicles"] == 10 and r["arz"]["method"].startswith("fixed effects")
    assert set(r["fd"]) == {"gsom", "arz_neural", "lwr"} and all(v["epochs"] == 20 for v in r["fd"].values())
    assert cal.class_names == ("AV:AV1", "HV:AV2")
    assert len(cal.w_by_vehicle) == 10
    assert r["arz_sim"]["evaluations"] > 10


def test_one_row_ahead_restarts_every_model_from_each_row(recording):
    table, classes = recording
    train, test = split_recording(
        table, 300.0, dx_m=60.0, dt_s=10.0, t0_s=0.0, t1_s=60.0, train_rows=3, classes=classes
    )
    cal = calibrate_models(train, CFG)
    one = one_row_ahead(cal, test, CFG)
    assert set(one) == set(MODELS)
    f = test.fields
    np.testing.assert_array_equal(one["persistence"].speed_mps[1:], f.speed_mps[:-1])  # row j held one row
    assert np.all(np.isnan(one["gsom"].density_vpm[0])) and np.all(np.isfinite(one["gsom"].density_vpm[1:]))
    # every model conserves the ring's vehicles over its one row
    for m in ("gsom", "arz", "arz_neural", "lwr_multiclass"):
        np.testing.assert_allclose(one[m].density_vpm[1:].mean(axis=1), f.density_vpm[:-1].mean(axis=1), rtol=0.02)
