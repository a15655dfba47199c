import json
import subprocess
import sys

import pandas as pd
import pytest

from gsom_env.cli import main


def test_simulate_then_reconstruct(tmp_path, capsys):
    traj = tmp_path / "traj.parquet"
    assert (
        main(["simulate", "--scenario", "hv_av1", "--vehicles", "20", "--duration-s", "120", "--out", str(traj)]) == 0
    )
    status = json.loads(capsys.readouterr().out)
    assert status["collided"] is False and status["string_unstable"] is True
    cells = tmp_path / "cells.csv"
    assert main(["reconstruct", str(traj), "--dx-m", "30", "--dt-s", "30", "--out", str(cells)]) == 0
    df = pd.read_csv(cells)
    assert len(df) == 20 * 4  # 600 m / 30 m x 120 s / 30 s
    # every vehicle is always somewhere: total time in cells = N x duration
    area = (df.t1_s - df.t0_s) * (df.x1_m - df.x0_m)
    assert (df.density_vpm * area).sum() == pytest.approx(20 * 120.0, rel=1e-12)


def test_bad_file_is_a_clear_error_not_a_traceback(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("vehicle_id,time_s,position_ft,speed_mps\n1,0,0,0\n")
    assert main(["reconstruct", str(bad), "--dx-m", "30", "--dt-s", "30", "--out", str(tmp_path / "c.csv")]) == 2
    err = capsys.readouterr().err
    assert "position_ft" in err and "unknown units" in err and "Traceback" not in err


def test_console_script_help():
    out = subprocess.run([sys.executable, "-m", "gsom_env.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    for name in ("demo", "simulate", "reconstruct", "import-ngsim"):
        assert name in out.stdout


def test_attributes_command_writes_one_row_per_vehicle(tmp_path, capsys):
    import numpy as np

    from gsom_env.micro.synthetic import synthetic_pairs_table
    from gsom_env.micro.trajectory import write_trajectory

    traj = tmp_path / "pairs.csv"
    write_trajectory(synthetic_pairs_table(np.array([[1.0, 0.5, 3.0, 1.1, 20.0]]), duration_s=120.0), traj)
    out = tmp_path / "drivers.csv"
    assert main(["attributes", str(traj), "--out", str(out), "--generations", "40", "--seed", "1"]) == 0
    df = pd.read_csv(out)
    assert list(df.columns[:12]) == [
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
    ]
    assert set(df.vehicle_id) == {"f0", "l0"}
    row = df.set_index("vehicle_id").loc["f0"]
    assert row["status"] == "ok" and row["E_v_pct"] < 1.0
    assert df.set_index("vehicle_id").loc["l0", "status"] == "no_leader"


def test_fd_fit_and_eval(tmp_path, capsys):
    import numpy as np

    from gsom_env.recon.fd import GreenshieldsFD

    rng = np.random.default_rng(0)
    rho = rng.uniform(0.005, 0.1, 300)
    cells = tmp_path / "cells.csv"
    pd.DataFrame({"density_vpm": rho, "speed_mps": GreenshieldsFD(25.0, 0.14)(rho)}).to_csv(cells, index=False)
    out = tmp_path / "fd.pt"
    assert main(["fd", "fit", str(cells), "--inputs", "rho", "--out", str(out), "--epochs", "800"]) == 0
    fit = json.loads(capsys.readouterr().out)
    assert fit["ok"] is True and fit["test_error_pct"] < 10
    assert main(["fd", "eval", str(out), str(cells)]) == 0
    ev = json.loads(capsys.readouterr().out)
    assert ev["constraints_ok"] is True and ev["E_FD_pct"] < 10
    assert main(["fd", "fit", str(cells), "--inputs", "rho,omega", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no omega column" in err and "--drivers drivers.csv" in err and str(cells) in err


def test_fd_fit_flags_come_from_the_fd_config(tmp_path, capsys, monkeypatch):
    """Every NeuralFDConfig field is an ``--fd.<field>`` flag with its help; the values reach the
    fit (checked on the config handed to it) and bad values name the flag."""
    import dataclasses

    import numpy as np

    from gsom_env.recon import fd as fdm
    from gsom_env.recon.fd import GreenshieldsFD

    with pytest.raises(SystemExit):
        main(["fd", "fit", "--help"])
    text = capsys.readouterr().out
    for f in dataclasses.fields(fdm.NeuralFDConfig):
        if f.name != "inputs":
            assert f"--fd.{f.name}" in text
            assert f.metadata["help"].split()[0] in text
    rng = np.random.default_rng(0)
    rho = rng.uniform(0.005, 0.1, 200)
    cells = tmp_path / "cells.csv"
    pd.DataFrame({"density_vpm": rho, "speed_mps": GreenshieldsFD(25.0, 0.14)(rho)}).to_csv(cells, index=False)
    seen = {}
    real_fit = fdm.fit_neural_fd

    def spy(rho, v, omega, cfg):
        seen["cfg"] = cfg
        return real_fit(rho, v, omega, cfg)

    monkeypatch.setattr(fdm, "fit_neural_fd", spy)
    out = tmp_path / "fd.safetensors"
    args = ["fd", "fit", str(cells), "--inputs", "rho", "--out", str(out), "--epochs", "300"]
    assert main([*args, "--fd.learning_rate", "0.01", "--fd.width", "20", "--fd.rho_max_vpm", "0.12"]) == 0
    capsys.readouterr()
    cfg = seen["cfg"]
    assert (cfg.learning_rate, cfg.width, cfg.rho_max_vpm, cfg.epochs, cfg.inputs) == (0.01, 20, 0.12, 300, 1)
    assert main([*args, "--fd.epochs", "200"]) == 0 and seen["cfg"].epochs == 200  # the --fd. flag wins
    capsys.readouterr()
    for bad, name in (("--fd.width=-3", "--fd.width"), ("--fd.learning_rate=abc", "--fd.learning_rate")):
        assert main([*args, bad]) == 2
        assert name in capsys.readouterr().err
    assert main([*args, "--fd.train_fraction", "1.5"]) == 2
    assert "--fd.train_fraction" in capsys.readouterr().err
