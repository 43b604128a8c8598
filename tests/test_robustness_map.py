"""Issue 12's robustness map and issue 13's studies that replace hand loops: the spec's
[[grids]] union, ``ioc_method`` / ``start`` / the spatial 3-joint test arm in a case, the
in-process executor, the heatmap figure and ``sioc study-figure``, and the co-simulation
robustness cases run from their shipped specs."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyarrow")

from sioc.errors import OptionsError  # noqa: E402
from sioc.studies import CaseParams, StudySpecError, StudyStore, load_spec, run_case, run_study  # noqa: E402
from sioc.studies.spec import shipped_spec  # noqa: E402
from sioc.studies.summary import plane_rows, robustness_map_figures  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _spec(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


# ------------------------------------------------------------------------------------ spec
@pytest.mark.parametrize("text, key", [
    ("[base]\nioc_method = 'fancy'\n", "base.ioc_method"),
    ("[base]\ncontroller = 'pd'\nioc_method = 'robust'\n", "base.ioc_method"),
    ("[grid]\ncontroller = ['ioc', 'pd']\n[base]\nioc_method = 'robust'\n", "base.ioc_method"),
    ("[base]\nstart = 'moon'\n", "base.start"),
    ("[base]\nrobot = 'spatial4'\n", "base.robot"),
    ("grids = 3\n", "grids"),
    ("[[grids]]\nmass_scale = []\n", "grids[0].mass_scale"),
    ("[[grids]]\nmass_scale = [1.0]\n[[grids]]\nnoise = [1e-5]\n", "grids[1].noise"),
    ("[[grids]]\nmass_scale = [1.0]\n[[grids]]\nnoise_std = [-1.0]\n", "grids[1].noise_std"),
])
def test_malformed_spec_names_the_key(tmp_path, text, key):
    with pytest.raises(StudySpecError) as ei:
        load_spec(_spec(tmp_path, text))
    assert ei.value.key == key and key in str(ei.value)


def test_grids_are_a_union_in_order_without_duplicates(tmp_path):
    spec = load_spec(_spec(tmp_path, "[base]\nt_final = 0.1\nioc_method = 'paper'\n[grid]\nmass_scale = [0.9, 1.0]\n"
                                     "ioc_method = ['paper', 'robust']\n[[grids]]\nmass_scale = [1.0]\n"
                                     "delay_steps = [0, 1]\n[[grids]]\nfriction = [0.5]\nplant = ['mujoco']\n"))
    got = [(c.mass_scale, c.ioc_method, c.delay_steps, c.friction) for c in spec.cases()]
    assert got == [(0.9, "paper", 0, 0.0), (0.9, "robust", 0, 0.0), (1.0, "paper", 0, 0.0), (1.0, "robust", 0, 0.0),
                   (1.0, "paper", 1, 0.0), (1.0, "paper", 0, 0.5)]     # (1.0, paper, delay 0) once
    only = load_spec(_spec(tmp_path, "[[grids]]\nQ_hat = [1e11]\n[[grids]]\nQ_hat = [1e12]\n", "only.toml"))
    assert [c.Q_hat for c in only.cases()] == [1e11, 1e12]          # no implicit base-only case


def test_with_base_replaces_base_parameters_only(tmp_path):
    spec = load_spec(_spec(tmp_path, "[base]\nt_final = 2.0\n[grid]\nQ_hat = [1e11, 1e12]\n"))
    short = spec.with_base(t_final=0.5, window_s=0.25)
    assert [(c.t_final, c.window_s) for c in short.cases()] == [(0.5, 0.25)] * 2
    assert [c.t_final for c in spec.cases()] == [2.0, 2.0]          # the original is unchanged
    with pytest.raises(StudySpecError, match="varied by a grid") as ei:
        spec.with_base(Q_hat=1e10)
    assert ei.value.key == "base.Q_hat"
    with pytest.raises(StudySpecError) as ei:
        spec.with_base(t_final=-1.0)
    assert ei.value.key == "base.t_final"


def test_restrict_keeps_the_named_values_of_every_grid(tmp_path):
    spec = load_spec(_spec(tmp_path, "[grid]\nQ_hat = [1e8, 1e10, 1e12]\nQv_hat = [0.0]\n"
                                     "[[grids]]\nQ_hat = [4e12]\nQv_hat = [0.0, 1e7, 3e7]\n"))
    got = [(c.Q_hat, c.Qv_hat) for c in spec.restrict(Q_hat=[1e8, 1e12, 4e12], Qv_hat=[0.0, 3e7]).cases()]
    assert got == [(1e8, 0.0), (1e12, 0.0), (4e12, 0.0), (4e12, 3e7)]
    assert [c.Q_hat for c in spec.restrict(Q_hat=[4e12]).cases()] == [4e12] * 3      # main grid dropped
    with pytest.raises(StudySpecError) as ei:
        spec.restrict(mass_scale=[1.0])
    assert ei.value.key == "grid.mass_scale"
    with pytest.raises(StudySpecError, match="no case left"):
        spec.restrict(Q_hat=[5.0])


def test_shipped_specs_of_issue_12_and_13():
    n = {p.name: len(load_spec(p).cases()) for p in (ROOT / "studies").glob("*.toml")}
    for robot in ("serial", "delta", "spatial3"):
        assert n[f"robustness_map_{robot}.toml"] == (168 if robot == "serial" else 126)
        cases = load_spec(ROOT / "studies" / f"robustness_map_{robot}.toml").cases()
        assert {c.ioc_method for c in cases} == {"paper", "robust"} and {c.plant for c in cases} == {"mujoco"}
        assert min(c.mass_scale for c in cases) == 0.7 and max(c.mass_scale for c in cases) == 1.3
    assert n["cosim_robustness_serial.toml"] == 5 and n["cosim_robustness_delta.toml"] == 5
    assert n["serial_weight_sweep.toml"] == 14
    for name in ("cosim_robustness_serial", "cosim_robustness_delta", "serial_weight_sweep"):
        assert (ROOT / "studies" / f"{name}.toml").read_text() == shipped_spec(name).read_text()
    with pytest.raises(StudySpecError, match="shipped"):
        shipped_spec("nope")


# ------------------------------------------------------------------------------------ case
def test_ioc_method_selects_the_preset_explicitly():
    """A case's controller is IOCOptions.paper(...) or IOCOptions.robust(...), whatever the
    IOCOptions default is: the rows equal hand-built closed loops with each preset."""
    from sioc.controllers.ioc import IOCOptions, SymplecticIOC
    from sioc.controllers.references import Circle
    from sioc.experiments.closed_loop import run_closed_loop
    from sioc.robots import paper_disturbance
    from sioc.integrators import StepOptions
    from sioc.plants import InternalPlant
    from sioc.studies.case import compiled_model
    cm = compiled_model("serial_arm")
    rows = {}
    for method, preset in (("paper", IOCOptions.paper), ("robust", IOCOptions.robust)):
        row = run_case(CaseParams(t_final=0.2, ioc_method=method))
        opts = preset(Q_hat=1e12, R_hat=1.0, u_min=-50.0, u_max=50.0, eta=0.002)
        ctrl = SymplecticIOC(cm, Circle(), opts, disturbance=paper_disturbance)
        plant = InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10), disturbance=paper_disturbance)
        res = run_closed_loop(ctrl, plant, 0.2, disturbance=paper_disturbance)
        e = np.linalg.norm(res.error, axis=1)
        assert row["status"] == "completed"
        assert row["error_rms_m"] == pytest.approx(float(np.sqrt(np.mean(e ** 2))), rel=1e-12)
        rows[method] = row
    assert rows["paper"]["error_rms_m"] != rows["robust"]["error_rms_m"]


@pytest.mark.slow      # ~20 s on the slow VM; CI runs it in make test-slow
def test_spatial3_case_starts_on_its_path_and_counts_window_saturation(tmp_path):
    from sioc.compiled import compile_model
    from sioc.integrators.simulate import outputs
    from sioc.results import Result
    from sioc.robots import spatial_arm3
    from sioc.studies.case import spatial3_reference
    p = CaseParams(robot="spatial3", start="path", Q_hat=1e13, t_final=0.1, window_s=0.05)
    row = run_case(p, result_path=tmp_path / "r")
    res = Result.load(tmp_path / "r")
    cm = compile_model(spatial_arm3())
    y0 = outputs(cm, res.q[:1])[0]
    np.testing.assert_allclose(y0, spatial3_reference()(0.0), atol=1e-8)       # inverse kinematics start
    np.testing.assert_allclose(res.y_true[0], y0, rtol=0, atol=1e-12)
    assert row["status"] == "completed" and row["steps"] == 50
    u, bound = res.u[1:], 50.0
    sat = np.any(np.abs(u) >= bound * (1 - 1e-9), axis=1)
    w = res.t[1:] >= 0.05 - 1e-12
    assert row["saturated_fraction"] == pytest.approx(float(np.mean(sat)), abs=0)
    assert row["saturated_fraction_window"] == pytest.approx(float(np.mean(sat[w])), abs=0)
    np.testing.assert_array_equal(res.u_applied[1:], u)                       # nothing between u and the plant
    assert np.all(np.isnan(res.u_applied[0]))


# ------------------------------------------------------------------------------------ executor
def test_inprocess_executor_writes_the_same_rows_and_resumes(tmp_path):
    spec = load_spec(_spec(tmp_path, "[study]\nname = 'ip'\n[base]\nt_final = 0.1\n[grid]\nQ_hat = [1e11, 1e12]\n"))
    rep = run_study(spec, tmp_path / "out", executor="inprocess", progress=False)
    assert rep.written == 2 and rep.workers == 1 and not rep.errors
    rows = {r["key"]: r for r in StudyStore(tmp_path / "out").rows()}
    direct = run_case(spec.cases()[0])
    assert rows[direct["key"]]["error_rms_m"] == direct["error_rms_m"]
    again = run_study(spec, tmp_path / "out", executor="inprocess", resume=True, progress=False)
    assert again.written == 0 and again.skipped_done == 2
    with pytest.raises(OptionsError, match="executor"):
        run_study(spec, tmp_path / "x", executor="threads")
    with pytest.raises(OptionsError, match="inprocess"):
        run_study(spec, tmp_path / "x", executor="inprocess", workers=2)


def test_inprocess_executor_retries_then_records_the_error(tmp_path, monkeypatch):
    import sioc.studies.runner as runner
    calls = []

    def flaky(params, result_path):
        calls.append(params["Q_hat"])
        raise RuntimeError("worker bug")
    monkeypatch.setattr(runner, "_task", flaky)
    spec = load_spec(_spec(tmp_path, "[study]\nretries = 2\n[base]\nt_final = 0.1\n[grid]\nQ_hat = [1e11]\n"))
    rep = run_study(spec, tmp_path / "out", executor="inprocess", progress=False)
    assert calls == [1e11] * 3 and rep.errors == [spec.cases()[0].key()] and rep.written == 0
    assert (tmp_path / "out" / "errors" / f"{spec.cases()[0].key()}.json").is_file()


# ------------------------------------------------------------------------------------ figure
def _rows():
    """Synthetic rows of a map study: error = (1 + |mass error| 10) 1e-6 m (x 3 without fixes),
    one failed case."""
    rows = []
    for robot in ("serial_arm", "delta"):
        for method in ("paper", "robust"):
            for ms in (0.8, 1.0, 1.2):
                for noise in (0.0, 1e-5):
                    for extra in ({}, {"delay_steps": 1}) if noise == 0 else ({},):
                        p = CaseParams(robot=robot, ioc_method=method, mass_scale=ms, noise_std=noise,
                                       plant="mujoco", t_final=2.0, window_s=1.0, **extra)
                        err = (1 + 10 * abs(ms - 1)) * 1e-6 * (3 if method == "paper" else 1) * (1 + noise * 1e5)
                        failed = robot == "delta" and method == "paper" and extra and ms == 0.8
                        rows.append({"key": p.key(), **p.as_dict(), "status": "failed" if failed else "completed",
                                     "error_rms_m": err, "error_max_m": 2 * err,
                                     "saturated_fraction_window": 0.5 if method == "paper" and ms == 0.8 else 0.0})
    return rows


def test_plane_rows_fix_the_other_model_errors_at_nominal():
    rows = _rows()
    mn = plane_rows(rows, "mass_scale", "noise_std")
    assert len(mn) == 2 * 2 * 3 * 2 and all(r["delay_steps"] == 0 for r in mn)
    md = plane_rows(rows, "mass_scale", "delay_steps")
    assert len(md) == 2 * 2 * 3 * 2 and all(r["noise_std"] == 0 for r in md)


def test_robustness_map_figure_and_cli(tmp_path):
    import matplotlib.image as mpimg
    from sioc.cli import main
    rows = _rows()
    paths = robustness_map_figures(rows, tmp_path)       # the planes the rows span, nothing else
    assert [Path(p).name for p in paths] == ["robustness_map__mass_scale__noise_std.png",
                                             "robustness_map__mass_scale__delay_steps.png"]
    img = mpimg.imread(paths[0])       # 2 robots x (3 metrics x 2 methods) panels
    assert img.shape[0] > 500 and img.shape[1] > 1800
    for robot in ("serial_arm", "delta"):               # one study directory per robot, as shipped
        store = StudyStore(tmp_path / robot)
        store.prepare(resume=False, overwrite=False)
        for r in rows:
            if r["robot"] == robot:
                store.write_row(r)
    out = tmp_path / "combined.png"
    assert main(["study-figure", str(tmp_path / "serial_arm"), str(tmp_path / "delta"), "--out", str(out),
                 "--y", "delay_steps", "--metrics", "error_max_m"]) == 0
    assert 0 < mpimg.imread(out).shape[1] < img.shape[1]
    assert main(["study-figure", str(tmp_path / "serial_arm"), "--out", str(out), "--metrics", "bogus"]) != 0
    assert main(["study-figure", str(tmp_path / "empty"), "--out", str(out)]) != 0


# ------------------------------------------------------------------------------------ cosim
def test_cosim_robustness_cases_from_the_spec_equal_the_hand_loop(tmp_path):
    """The study cases of cosim_serial (short runs) equal the former hand loop: the IOC against
    MujocoPlant with the same perturbation passed as MujocoPlant options."""
    pytest.importorskip("mujoco")
    from sioc.compiled import compile_model
    from sioc.controllers.ioc import IOCOptions
    from sioc.controllers.references import Circle
    from sioc.reproduce.cosim import run_mujoco, run_robustness_study
    from sioc.robots import paper_disturbance
    from sioc.robots import serial_arm
    spec, cases, rep = run_robustness_study("serial_arm", tmp_path / "study", t_final=0.1, window_s=0.0)
    assert list(cases) == ["masses +10%", "masses -10%", "noise 1e-5 m", "actuator 80%", "friction"]
    assert rep.total == 5 and rep.by_status == {"completed": 5}
    cm = compile_model(serial_arm())
    opts = IOCOptions.paper(Q_hat=1e12, R_hat=1.0, u_min=-50.0, u_max=50.0, eta=0.002)
    hand = {"masses +10%": {"mass_scale": 1.1}, "masses -10%": {"mass_scale": 0.9}, "noise 1e-5 m": {"noise_std": 1e-5},
            "actuator 80%": {"actuator_scale": 0.8}, "friction": {"friction": 0.5}}
    for name, kw in hand.items():
        ref, _ = run_mujoco(cm, Circle(), opts, 0.1, disturbance=paper_disturbance, **kw)
        got = cases[name][2]
        np.testing.assert_allclose(got.error_true, ref.error_true, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got.u, ref.u, rtol=0, atol=1e-6)


def test_weight_sweep_cases_equal_the_reproductions_run_ioc(tmp_path):
    """Each case of the shipped serial_weight_sweep spec is the reproduction's former hand-loop
    run (:func:`sioc.reproduce.serial.run_ioc`, paper's method plus Qv_hat): same error."""
    from sioc.controllers.references import Circle
    from sioc.reproduce.serial import run_ioc
    from sioc.studies.case import compiled_model
    spec = load_spec(shipped_spec("serial_weight_sweep")).with_base(t_final=0.2, window_s=0.0)
    cm = compiled_model("serial_arm")
    for c in [x for x in spec.cases() if (x.Q_hat, x.Qv_hat) in ((1e10, 0.0), (4e12, 3e7))]:
        row = run_case(c)
        res = run_ioc(cm, Circle(), t_final=0.2, Q_hat=c.Q_hat, Qv_hat=c.Qv_hat)
        e = np.linalg.norm(res.error, axis=1)
        assert row["error_rms_m"] == pytest.approx(float(np.sqrt(np.mean(e ** 2))), rel=1e-12)
        assert row["newton_iterations_max"] == int(res.iterations[1:].max())
