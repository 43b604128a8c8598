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


@pytest.mark.slow      # ~40 s on the slow VM; CI runs it in make test-slow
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
    # the weight sweeps come from the study spec serial_weight_sweep (in-process; quick: 4 + 2 cases of 6 s)
    assert [s["Q_over_R"] for s in summary["weight_sweep"]] == [1e8, 1e10, 1e12, 1e14]
    assert [s["Qv_hat"] for s in summary["velocity_weight_sweep"]] == [0.0, 3e7]
    assert summary["weight_sweep_study"]["by_status"] == {"completed": 6}
    assert summary["figures"]["weight_sweep"].endswith("weight_sweep.png") and (d / "weight_sweep.png").is_file()
    assert len(list((d / "weight_sweep_study" / "rows").glob("*.parquet"))) == 6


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


# ------------------------------------------------------------------ help, names, demo, reproduce all
def test_help_shows_defaults_and_quiet():
    from sioc.cli import build_parser
    p = build_parser()
    sub = {a.dest: a for a in p._actions}["command"].choices
    assert "(default: results)" in sub["reproduce"].format_help()
    assert "(default: results/demo)" in sub["demo"].format_help()
    for name in ("simulate", "demo", "reproduce", "cosim"):
        text = sub[name].format_help()
        assert "--quiet" in text and "no progress bars" in text, name


def test_serial_alias_and_one_robot_name(capsys):
    assert main(["info", "serial"]) == 0
    assert "model 'serial_arm'" in capsys.readouterr().out
    from sioc.cli import build_parser
    sub = {a.dest: a for a in build_parser()._actions}["command"].choices
    for name in ("reproduce", "cosim"):
        usage = sub[name].format_usage()
        assert "serial_arm" in usage and "{serial," not in usage, usage


def test_info_delta_defaults_to_the_variant_that_tracks(capsys):
    assert main(["info", "delta"]) == 0
    out = capsys.readouterr().out
    assert "delta_translational" in out and "3 degrees of freedom" in out
    assert main(["info", "delta", "--variant", "paper"]) == 0
    assert "9 degrees of freedom" in capsys.readouterr().out


def test_reproduce_all_runs_every_part(tmp_path, monkeypatch, capsys):
    """`reproduce all` runs uncontrolled, both reproductions (with baselines), both
    co-simulations and the MuJoCo Fig 7 analogue, each in its own folder of <out>/all."""
    import sioc.cli as cli
    import sioc.reproduce.comparison as cmp
    import sioc.reproduce.cosim as co
    import sioc.reproduce.delta as dl
    import sioc.reproduce.serial as ser
    import sioc.reproduce.uncontrolled as unc
    calls = []

    def fake(tag):
        def f(out, **kw):
            out = tmp_path / "x" if out is None else out
            out.mkdir(parents=True, exist_ok=True)
            (out / "summary.json").write_text("{}")
            calls.append((tag, out.relative_to(tmp_path / "all").as_posix()))
            return {}
        return f
    for mod, name in ((ser, "reproduce_serial"), (dl, "reproduce_delta"), (cmp, "compare_serial"),
                      (cmp, "compare_delta"), (co, "cosim_serial"), (co, "cosim_delta"),
                      (co, "cosim_delta_controllers"), (unc, "run_uncontrolled")):
        monkeypatch.setattr(mod, name, fake(name))
    assert main(["reproduce", "all", "--quiet", "--out", str(tmp_path)]) == 0
    assert sorted(calls) == sorted([
        ("run_uncontrolled", "uncontrolled"), ("reproduce_serial", "serial"),
        ("compare_serial", "serial/baselines"), ("reproduce_delta", "delta"),
        ("compare_delta", "delta/baselines"), ("cosim_serial", "cosim/serial"),
        ("cosim_delta", "cosim/delta"), ("cosim_delta_controllers", "cosim/fig7")])
    assert cli.run_status(tmp_path / "all") == "completed"


@pytest.mark.slow
def test_demo_prints_summary_and_index(tmp_path, capsys):
    """`sioc demo`: about 15 lines ending with the index page, which embeds every figure
    and table the demo wrote."""
    out = tmp_path / "demo"
    assert main(["demo", "--quiet", "--out", str(out)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert 10 <= len(lines) <= 20 and lines[0].startswith("sioc demo:")
    assert lines[-1].endswith(str(out / "index.md"))
    index = (out / "index.md").read_text()
    pngs = sorted(p.relative_to(out).as_posix() for p in out.rglob("*.png"))
    assert len(pngs) >= 10
    for png in pngs:
        assert f"]({png})" in index, png
    for md in out.rglob("*.md"):
        if md.name != "index.md":
            assert md.relative_to(out).as_posix() in index, md
    summary = json.loads((out / "summary.json").read_text())
    assert summary["serial"]["E_x_rms_m"] <= 3 * 1.44e-5
    assert summary["delta"]["max_error_after_1s_m"] <= 3 * 8.9e-7
    assert summary["mujoco"]["IOC"]["max_error_after_1s_m"] <= 3 * 8.94e-7
