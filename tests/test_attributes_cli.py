"""``gsom-env attributes``: the drivers table, its summary and figures, and its guards."""

import json

import numpy as np
import pandas as pd

from gsom_env.cli import main
from gsom_env.micro.synthetic import synthetic_pairs_table
from gsom_env.micro.trajectory import write_trajectory

FAST = ["--generations", "150", "--islands", "3", "--population", "20", "--min-agree", "2"]


def test_attributes_writes_the_table_summary_and_figures(tmp_path, capsys):
    traj = tmp_path / "pairs.csv"
    write_trajectory(
        synthetic_pairs_table(
            np.array([[1.0, 0.5, 3.0, 1.1, 20.0], [1.5, 0.3, 4.0, 1.3, 18.0]]),
            duration_s=120.0,
            position_noise_m=0.2,
            speed_noise_mps=0.1,
        ),
        traj,
    )
    out = tmp_path / "run" / "drivers.csv"
    assert main(["attributes", str(traj), "--out", str(out), *FAST]) == 0
    printed = capsys.readouterr().out
    assert "pair_status" in printed and "jerk window" in printed and "E_s_var_pct" in printed
    assert json.loads(printed.strip().splitlines()[-1])["status"] == {"ok": 2, "no_leader": 2}
    for f in ("summary.json", "summary.md", "fits.png", "params_hist.png", "errors_hist.png"):
        assert (out.parent / f).stat().st_size > 0, f
    s = json.loads((out.parent / "summary.json").read_text())
    assert s["status"] == {"ok": 2, "no_leader": 2} and set(s["examples"]) == {"best", "median", "worst"}
    assert s["report"]["leaders"]["source"] == "leader_id" and s["config"]["calibration"]["islands"] == 3
    d = pd.read_csv(out)
    assert list(d.columns[:13]) == [
        "vehicle_id",
        "vehicle_type",
        "tau_s",
        "beta_per_s",
        "s0_m",
        "T_s",
        "v_free_mps",
        "E_s_pct",
        "E_v_pct",
        "omega_L",
        "CE_pct",
        "fit_corr",
        "objective",
    ]
    assert {
        "pair_status",
        "calib_status",
        "jerk_status",
        "status",
        "at_bound",
        "sens_tau_s",
        "E_v_var_pct",
        "converged",
        "jerk_window_s",
    } <= set(d.columns)


def test_one_hz_data_reports_the_widened_jerk_window(tmp_path, capsys):
    df = synthetic_pairs_table(np.array([[2.0, 0.5, 6.0, 1.5, 20.0]]), duration_s=300.0, dt_s=1.0)
    traj = tmp_path / "slow.csv"
    write_trajectory(df, traj)
    assert main(["attributes", str(traj), "--out", str(tmp_path / "d.csv"), "--no-plots", *FAST]) == 0
    assert "jerk window  5 s (5 samples at dt = 1 s); WIDENED from 1 s" in capsys.readouterr().out
    assert not (tmp_path / "fits.png").exists()


def test_out_equal_to_the_input_is_refused_before_anything_is_written(tmp_path, capsys):
    traj = tmp_path / "drivers.csv"
    write_trajectory(synthetic_pairs_table(np.array([[1.0, 0.5, 3.0, 1.1, 20.0]]), duration_s=40.0), traj)
    before = traj.read_bytes()
    assert main(["attributes", str(traj), "--out", str(traj)]) == 2
    assert "refusing to overwrite an input" in capsys.readouterr().err
    assert traj.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["drivers.csv"]


def test_mislabelled_units_are_one_clear_line(tmp_path, capsys):
    df = synthetic_pairs_table(np.array([[1.0, 0.5, 3.0, 1.1, 20.0]]), duration_s=40.0)
    traj = tmp_path / "kmh.csv"
    write_trajectory(df.assign(speed_mps=df.speed_mps * 3.6), traj)
    assert main(["attributes", str(traj), "--out", str(tmp_path / "d.csv")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "km/h: divide it by 3.6" in err and "--no-check-units" in err
