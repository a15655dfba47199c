import numpy as np
import pandas as pd
import pytest

from gsom_env.micro.synthetic import leader_profile, synthetic_pairs_table
from gsom_env.recon.calibrate import CalibrationConfig, calibrate_pairs, objectives, param_bounds
from gsom_env.recon.drivers import DRIVER_COLUMNS, driver_attributes
from gsom_env.recon.pairing import extract_pairs

# identifiable parameters: V_f below the leader's 26 m/s cruise, so every follower reaches free flow
TRUE = np.array([(1.2, 0.4, 3.0, 1.2, 20.0), (0.8, 0.8, 5.0, 0.9, 24.0), (2.0, 0.2, 2.0, 1.5, 15.0),
                 (0.6, 0.5, 4.0, 1.0, 22.0)])


def _sorted_params(result):
    order = np.argsort([int(f[1:]) for f in result.pairs.follower_id])
    return result.params[order], result.E_v_pct[order]


def test_true_parameters_have_zero_objective():
    pairs = extract_pairs(synthetic_pairs_table(TRUE))
    order = np.argsort([int(f[1:]) for f in pairs.follower_id])
    j = objectives(pairs, TRUE[np.argsort(order)][:, None, :])
    assert np.all(j < 1e-12)
    assert np.all(objectives(pairs, (TRUE * 1.1)[np.argsort(order)][:, None, :]) > 1.0)


def test_parameter_recovery_without_noise():
    pairs = extract_pairs(synthetic_pairs_table(TRUE))
    res = calibrate_pairs(pairs, CalibrationConfig(seed=1), progress=False)
    params, e_v = _sorted_params(res)
    rel = np.abs(params - TRUE) / TRUE
    assert np.all(rel[:, 2:] < 0.05), rel  # s0, T, V_f within 5 %
    assert np.all(rel[:, :2] < 0.20), rel  # tau, beta within 20 %
    assert np.all(e_v < 1.0)


def test_parameter_recovery_with_measurement_noise():
    df = synthetic_pairs_table(TRUE, position_noise_m=0.2, speed_noise_mps=0.1, seed=3)
    res = calibrate_pairs(extract_pairs(df), CalibrationConfig(seed=1), progress=False)
    params, e_v = _sorted_params(res)
    rel = np.abs(params - TRUE) / TRUE
    assert np.all(rel[:, 2:] < 0.10), rel
    assert np.all(rel[:, :2] < 0.30), rel
    assert np.all(e_v < 1.0)


def test_batched_de_no_worse_than_paper_ga_and_seeded():
    pairs = extract_pairs(synthetic_pairs_table(TRUE[:2]))
    de = calibrate_pairs(pairs, CalibrationConfig(method="de", generations=150, seed=4), progress=False)
    ga = calibrate_pairs(pairs, CalibrationConfig(method="ga", generations=150, seed=4), progress=False)
    assert de.objective.mean() <= ga.objective.mean()
    again = calibrate_pairs(pairs, CalibrationConfig(method="de", generations=150, seed=4), progress=False)
    np.testing.assert_array_equal(de.params, again.params)
    # the objective history never gets worse (elitist survival in both methods)
    assert np.all(np.diff(de.history, axis=0) <= 1e-12) and np.all(np.diff(ga.history, axis=0) <= 1e-12)


def test_bounds_follow_the_design_and_keep_the_integration_stable():
    b = param_bounds(0.1)
    assert b.tolist() == [[0.1, 20.0], [0.0, 5.0], [1.0, 20.0], [0.05, 5.0], [0.0, 50.0]]


def test_per_vehicle_statuses_never_crash_the_run():
    df = synthetic_pairs_table(TRUE[:2])
    t, v = leader_profile(60.0)
    short = pd.DataFrame({"vehicle_id": "short", "time_s": t[:50], "position_m": 1e4 + np.arange(50.0),
                          "speed_mps": 10.0, "leader_id": "l0", "length_m": 5.0, "vehicle_type": "AV"})
    cruise = pd.DataFrame({"vehicle_id": "cruise", "time_s": t, "position_m": 5e4 + 20.0 * t, "speed_mps": 20.0,
                           "leader_id": None, "length_m": 5.0, "vehicle_type": "AV"})
    df = pd.concat([df, short, cruise], ignore_index=True)
    df.loc[df.index[df.vehicle_id == "f1"][10], "position_m"] = np.nan
    out = driver_attributes(df, calibration=CalibrationConfig(generations=30), progress=False)
    assert list(out.columns[:len(DRIVER_COLUMNS)]) == DRIVER_COLUMNS
    st = dict(zip(out.vehicle_id, out.status))
    assert st["f0"] == "ok"
    assert st["f1"] == "nan_samples"
    assert st["short"] == "too_short"
    assert st["cruise"] == "no_leader"
    assert dict(zip(out.vehicle_id, out.jerk_status))["cruise"] == "constant_speed"
    row = out.set_index("vehicle_id").loc["f0"]
    assert np.isfinite(row[["tau_s", "E_s_pct", "omega_L", "CE_pct"]].astype(float)).all()
