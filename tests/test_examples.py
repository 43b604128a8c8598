"""Every script in examples/ runs in its --quick form, in a subprocess (as a user runs it), and
reaches what it claims."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import sioc

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _run(script, tmp_path):
    env = dict(os.environ)
    src = str(Path(sioc.__file__).resolve().parents[1])          # the sioc under test
    env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("MPLBACKEND", "Agg")
    out = tmp_path / script
    proc = subprocess.run([sys.executable, str(EXAMPLES / f"{script}.py"), "--quick", "--out", str(out)],
                          capture_output=True, text=True, env=env, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads((out / "summary.json").read_text()), out, proc.stdout


def _needs_robot_data():
    import importlib.metadata
    try:
        importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("example-robot-data is not installed")


@pytest.mark.slow      # ~30 s on the slow VM; CI runs it in make test-slow
def test_planar_3link(tmp_path):
    s, out, _ = _run("planar_3link", tmp_path)
    s = s["internal"]
    assert s["status"] == "completed" and s["position_error_m"] <= 1e-5
    assert s["output_rank"] == 2 and s["posture_joints"] == ["J1", "J2", "J3"]
    assert (out / "internal.png").stat().st_size > 0


@pytest.mark.slow      # ~20 s; CI runs it in make test-slow
def test_fourbar(tmp_path):
    s, out, _ = _run("fourbar", tmp_path)
    s = s["internal"]
    assert s["status"] == "completed" and s["joint_error"] < 1e-5 and s["bound_violations"] == 0


@pytest.mark.slow      # ~60 s (compiles the UR5 model); CI runs it in make test-slow
def test_ur5_pose(tmp_path):
    _needs_robot_data()
    s, _, _ = _run("ur5_pose", tmp_path)
    s = s["internal"]
    assert s["status"] == "completed" and s["bound_violations"] == 0
    assert s["position_error_m"] <= 1e-5 and s["orientation_error_rad"] <= 1e-4


@pytest.mark.slow      # ~80 s (the 7-joint Panda with posture rows); CI runs it in make test-slow
def test_panda_posture(tmp_path):
    _needs_robot_data()
    s, _, _ = _run("panda_posture", tmp_path)
    s = s["internal"]
    assert s["status"] == "completed" and s["position_error_m"] <= 1e-5 and s["orientation_error_rad"] <= 1e-4
    assert s["posture_deviation_rad"] <= 0.1 and len(s["posture_joints"]) == 7
