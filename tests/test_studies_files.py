"""Studies of model-file robots (issue 13): ``robot = "arm.urdf"`` / ``"arm.xml"`` in a spec,
loaded and set up by the code path of ``sioc track`` (track_problem), with the file's content
hash in the case key, and a typed error naming the key for a missing / unparseable file or an
unknown frame."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyarrow")

from sioc.errors import OptionsError  # noqa: E402
from sioc.studies import CaseParams, StudySpecError, load_spec, run_case  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

# A spatial 3-link arm (yaw, pitch, pitch; 2.3 kg), as a URDF and as the same MJCF.
ARM_URDF = """<?xml version="1.0"?>
<robot name="arm3">
  <link name="base"/>
  <joint name="J1" type="revolute">
    <parent link="base"/><child link="link1"/><origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>
    <limit effort="30" lower="-3" upper="3" velocity="5"/>
  </joint>
  <link name="link1">
    <inertial><origin xyz="0 0 0.1"/><mass value="1.0"/>
      <inertia ixx="0.004" iyy="0.004" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="J2" type="revolute">
    <parent link="link1"/><child link="link2"/><origin xyz="0 0 0.2"/><axis xyz="0 1 0"/>
    <limit effort="30" lower="-3" upper="3" velocity="5"/>
  </joint>
  <link name="link2">
    <inertial><origin xyz="0.2 0 0"/><mass value="0.8"/>
      <inertia ixx="0.0005" iyy="0.011" izz="0.011" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="J3" type="revolute">
    <parent link="link2"/><child link="link3"/><origin xyz="0.4 0 0"/><axis xyz="0 1 0"/>
    <limit effort="15" lower="-3" upper="3" velocity="5"/>
  </joint>
  <link name="link3">
    <inertial><origin xyz="0.15 0 0"/><mass value="0.5"/>
      <inertia ixx="0.0003" iyy="0.004" izz="0.004" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="tool_joint" type="fixed">
    <parent link="link3"/><child link="tool"/><origin xyz="0.3 0 0"/>
  </joint>
  <link name="tool"/>
</robot>
"""

ARM_MJCF = """<mujoco model="arm3">
  <option gravity="0 0 -9.81"><flag contact="disable"/></option>
  <worldbody>
    <body name="link1" pos="0 0 0.1">
      <joint name="J1" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0.1" mass="1.0" diaginertia="0.004 0.004 0.001"/>
      <body name="link2" pos="0 0 0.2">
        <joint name="J2" type="hinge" axis="0 1 0"/>
        <inertial pos="0.2 0 0" mass="0.8" diaginertia="0.0005 0.011 0.011"/>
        <body name="link3" pos="0.4 0 0">
          <joint name="J3" type="hinge" axis="0 1 0"/>
          <inertial pos="0.15 0 0" mass="0.5" diaginertia="0.0003 0.004 0.004"/>
          <site name="tool" pos="0.3 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="M1" joint="J1" ctrlrange="-30 30"/>
    <motor name="M2" joint="J2" ctrlrange="-30 30"/>
    <motor name="M3" joint="J3" ctrlrange="-15 15"/>
  </actuator>
</mujoco>
"""

Q0 = (0.3, -0.5, 1.2)          # rad: away from the stretched elbow (J3 = 0)
BASE = ("frame = 'tool'\nframe_parts = 'position'\nq0 = [0.3, -0.5, 1.2]\npath_radius = 0.05\n"
        "path_period = 2.0\nQ_hat = 1e12\nt_final = 0.3\n")


@pytest.fixture
def arm_dir(tmp_path):
    d = tmp_path / "robots"
    d.mkdir()
    (d / "arm3.urdf").write_text(ARM_URDF)
    (d / "arm3.xml").write_text(ARM_MJCF)
    return tmp_path


def _spec(folder, text, name="s.toml"):
    p = Path(folder) / name
    p.write_text(text)
    return p


@pytest.mark.slow      # ~17 s; CI runs it in make test-slow
def test_urdf_and_mjcf_cases_run_the_track_code_path(arm_dir):
    """The row of a file-robot case equals the closed loop built by hand from
    track_problem (the code of ``sioc track``), and the URDF and the MJCF of one arm give
    the same error (two importers, one robot)."""
    from sioc.controllers.ioc import IOCOptions, SymplecticIOC
    from sioc.experiments.closed_loop import run_closed_loop
    from sioc.experiments.track import track_problem
    from sioc.integrators import StepOptions
    from sioc.plants import InternalPlant
    spec = load_spec(_spec(arm_dir, "[base]\n" + BASE + "[grid]\nrobot = ['robots/arm3.urdf', 'robots/arm3.xml']\n"))
    cases = spec.cases()
    assert [c.robot for c in cases] == ["robots/arm3.urdf", "robots/arm3.xml"]
    assert cases[0].robot_path == str((arm_dir / "robots" / "arm3.urdf").resolve())
    assert cases[0].bound == np.inf                        # the file's effort limits alone
    rows = [run_case(c) for c in cases]
    assert all(r["status"] == "completed" for r in rows), [r["message"] for r in rows]
    assert all(np.isnan(r["orientation_error_rms_rad"]) for r in rows)          # position only
    pb = track_problem(cases[0].robot_path, "tool", parts="position", radius=0.05, period=2.0, q0=list(Q0),
                       t_final=0.3)
    lo, hi = pb.model.input_bounds
    np.testing.assert_array_equal(hi, [30.0, 30.0, 15.0])
    ctrl = SymplecticIOC(pb.cm, pb.reference, IOCOptions(Q_hat=1e12, R_hat=1.0, u_min=lo, u_max=hi, eta=0.002))
    plant = InternalPlant(pb.cm, StepOptions(eta=0.002, eps=1e-10), initial_state=pb.initial)
    res = run_closed_loop(ctrl, plant, 0.3)
    e = np.linalg.norm(res.error, axis=1)
    assert rows[0]["steps"] == 150
    assert rows[0]["error_rms_m"] == pytest.approx(float(np.sqrt(np.mean(e ** 2))), rel=1e-12)
    assert rows[0]["error_max_m"] == pytest.approx(float(e.max()), rel=1e-12)
    assert 0 < rows[0]["error_max_m"] < 1e-3
    assert rows[1]["error_rms_m"] == pytest.approx(rows[0]["error_rms_m"], rel=1e-9)


@pytest.mark.slow      # ~32 s on the slow VM; CI runs it in make test-slow
def test_perturbed_file_robot_plant_and_pose_rows(arm_dir):
    """A heavier plant (another load of the file, its mass matrix 1.3 times the nominal one)
    tracks worse than the nominal one; pose rows (6) report the orientation error in rad next
    to the position's."""
    spec = load_spec(_spec(arm_dir, "[base]\nrobot = 'robots/arm3.urdf'\n" + BASE +
                           "[grid]\nmass_scale = [1.0, 1.3]\n"))
    nominal, heavy = (run_case(c) for c in spec.cases())
    assert nominal["status"] == heavy["status"] == "completed"
    assert heavy["error_rms_m"] > nominal["error_rms_m"]
    from sioc.studies.case import _file_compiled, _file_problem, _file_problem_key
    key = _file_problem_key(spec.cases()[1])
    q = _file_problem(key).initial.q
    M0 = np.array(_file_compiled(key, 1.0, 1.0, 0.0).mass_matrix(q))
    M1 = np.array(_file_compiled(key, 1.3, 1.0, 0.0).mass_matrix(q))
    np.testing.assert_allclose(M1, 1.3 * M0, rtol=1e-12, atol=1e-15)
    # 3 motors cannot move the point on a circle at a fixed orientation, but can hold the pose
    pose = run_case(CaseParams(**{**spec.cases()[0].as_dict(), "frame_parts": "pose", "reference": "hold"}))
    assert pose["status"] == "completed", pose["message"]
    assert 0 <= pose["orientation_error_max_rad"] < 1e-3 and pose["error_max_m"] < 1e-3


def test_file_content_is_in_the_key_and_the_location_is_not(arm_dir, tmp_path):
    text = "[base]\nrobot = 'robots/arm3.urdf'\n" + BASE
    keys = [c.key() for c in load_spec(_spec(arm_dir, text)).cases()]
    moved = tmp_path / "moved"
    shutil.copytree(arm_dir / "robots", moved / "robots")
    assert [c.key() for c in load_spec(_spec(moved, text)).cases()] == keys          # moved: same keys
    case = load_spec(_spec(arm_dir, text)).cases()[0]
    (arm_dir / "robots" / "arm3.urdf").write_text(ARM_URDF.replace('value="0.5"', 'value="0.6"'))
    assert [c.key() for c in load_spec(_spec(arm_dir, text)).cases()] != keys        # edited: new keys
    with pytest.raises(StudySpecError, match="changed since") as ei:
        CaseParams(**case.as_dict())                     # a worker refuses the old case
    assert ei.value.key == "robot"


@pytest.mark.parametrize("text, key, match", [
    ("robot = 'robots/none.urdf'\nframe = 'tool'\n", "base.robot", "not found"),
    ("robot = 'robots/bad.urdf'\nframe = 'tool'\n", "base.robot", "not well-formed"),
    ("robot = 'robots/bad.xml'\nframe = 'tool'\n", "base.robot", "MuJoCo could not compile"),
    ("robot = 'robots/arm3.urdf'\nframe = 'tool9'\n", "base.frame", "no frame or body 'tool9'"),
    ("robot = 'robots/arm3.urdf'\n", "base.frame", "needs the tracked frame"),
    ("robot = 'robots/arm3.urdf'\nframe = 'base'\n", "base.frame", "fixed to the ground"),
    ("robot = 'robots/arm3.urdf'\nframe = 'tool'\nq0 = [0.1, 0.2]\n", "base.q0", "expected 3 angles"),
    ("robot = 'robots/arm3.urdf'\nframe = 'tool'\nq0 = ['a']\n", "base.q0", "list of numbers"),
    ("robot = 'robots/arm3.urdf'\nframe = 'tool'\nframe_parts = 'orientation'\n", "base.frame_parts", "pose"),
    ("robot = 'robots/arm3.urdf'\nframe = 'tool'\nreference = 'helix'\n", "base.reference", "hold"),
    ("robot = 'robots/arm3.urdf'\nframe = 'tool'\nrobot_sha256 = 'abc'\n", "base.robot_sha256", "unknown"),
    ("robot = 'serial_arm'\nframe = 'tool'\n", "base.frame", "model-file robot only"),
    ("robot = 'serial_arm'\nreference = 'hold'\n", "base.reference", "not one of"),
])
def test_bad_model_file_entries_name_the_key(arm_dir, text, key, match):
    (arm_dir / "robots" / "bad.urdf").write_text("<robot name='x'><link name='a'>")
    (arm_dir / "robots" / "bad.xml").write_text("<mujoco><worldbody><body name='b'><joint type='hinge'/>"
                                                "</body></worldbody><actuator><motor joint='nope'/></actuator>"
                                                "</mujoco>")
    with pytest.raises(StudySpecError, match=match) as ei:
        load_spec(_spec(arm_dir, "[base]\n" + text))
    assert isinstance(ei.value, OptionsError) and ei.value.key == key and key in str(ei.value)


def test_grid_over_files_names_the_grid_key(arm_dir):
    with pytest.raises(StudySpecError) as ei:
        load_spec(_spec(arm_dir, "[base]\nframe = 'tool'\n[grid]\nrobot = ['robots/arm3.urdf', 'robots/no.xml']\n"))
    assert ei.value.key == "grid.robot"


def test_shipped_ur5_spec_parses():
    pytest.importorskip("yourdfpy")
    try:
        from sioc.model.urdf import example_robot_file
        example_robot_file("ur_description/urdf/ur5_robot.urdf")
    except Exception as exc:  # noqa: BLE001 - the optional data package
        pytest.skip(f"example-robot-data: {exc}")
    cases = load_spec(ROOT / "studies" / "ur5_track.toml").cases()
    assert len(cases) == 4 and all(c.frame == "tool0" and len(c.q0) == 6 for c in cases)
    assert len({c.robot_sha256 for c in cases}) == 1 and len(cases[0].robot_sha256) == 64
