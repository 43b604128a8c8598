"""The command line: every command runs end to end and writes what it promises."""
import json

import numpy as np
import pytest

from sioc.cli import main
from sioc.results import Result


def test_info(capsys):
    assert main(["info", "serial_arm"]) == 0
    out = capsys.readouterr().out
    assert "n=14" in out and "2 degrees of freedom" in out


def test_unknown_robot_lists_valid(capsys):
    assert main(["info", "hexapod"]) == 2
    err = capsys.readouterr().err
    assert "serial_arm" in err and "delta" in err


def test_simulate_writes_csv_and_figure(tmp_path, capsys):
    out = tmp_path / "unc"
    assert main(["simulate", "--t-final", "1", "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["max_abs_phi"] < 1e-9
    assert (out / "energy_constraints.png").stat().st_size > 10_000
    data = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    assert data.shape[0] == 501
    res = Result.load(out / "trajectory")
    assert res.q.shape == (501, 14) and res.metadata["eta"] == 0.002
    assert json.loads((out / "run.json").read_text())["status"] == "completed"


def test_reproduce_serial_quick(tmp_path):
    assert main(["reproduce", "serial", "--quick", "--quiet", "--no-baselines", "--out", str(tmp_path)]) == 0
    d = tmp_path / "serial"
    assert json.loads((d / "run.json").read_text())["status"] == "completed"
    summary = json.loads((d / "summary.json").read_text())
    for fig in summary["figures"].values():
        assert fig.endswith((".png", ".gif")), fig
    assert (d / "table1_tracking_errors.md").read_text().count("|") > 20
    assert summary["spectral_radius"]["all_below_one"]
    assert summary["circle"]["IOC (relative torques)"]["bound_violations"] == 0
    assert summary["inverse_dynamics_check"]["relative_max_abs_diff_Nm"] < 5e-3


@pytest.mark.slow       # 45-175 s; the CLI reproduce path keeps its fast instance (serial), the
def test_reproduce_delta_quick(tmp_path):   # delta figures theirs in test_delta.py
    assert main(["reproduce", "delta", "--quick", "--quiet", "--no-baselines", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "delta" / "summary.json").read_text())
    assert summary["translational"]["status"] == "completed"
    assert summary["translational"]["max_error_after_1s_m"] < 1e-4
    assert 18.5 < summary["helix_reachable_until_s"] < 19.5


def test_unknown_reproduce_target_rejected(capsys):
    with pytest.raises(SystemExit):
        main(["reproduce", "hexapod"])
    assert "invalid choice" in capsys.readouterr().err


def test_symplecticity_table(capsys):
    assert main(["symplecticity"]) == 0
    out = capsys.readouterr().out
    slopes = {line.split(":")[1].split()[0] + line.split("damping")[1].split(":")[0].strip(): float(line.rsplit(":", 1)[1])
              for line in out.splitlines() if line.startswith("slope")}
    assert abs(slopes["midpoint0"] - 3.0) < 0.4      # eta^3 defect of the paper's scheme
    assert abs(slopes["midpoint0.5"] - 1.0) < 0.2    # damping breaks symplecticity at first order
