"""Every result figure quoted in the README, asserted at about 3x its measured value.

Errors, residuals and defects are bounded above by ~3x the README's figure (so a
regression of the kind "the error doubled" still passes, but an order of magnitude fails);
quantities fixed by the physics (torques, iteration counts, times of events) are checked
against the README's value with a tolerance of a few units of its last printed digit.

Not asserted here: CPU times (they are measured by ``benchmarks/``, never by timed tests),
the baselines table (``tests/test_baselines.py`` runs the comparison, slow-marked) and the
MuJoCo robustness cases (``sioc cosim``).

The default suite runs the serial-arm circle (one 20 s run, a few seconds of CPU), the delta
robot's statics and workspace limit, and the symplecticity table; the delta helix and MuJoCo
runs are slow-marked.
"""
import numpy as np
import pytest

from sioc import compile_model, consistent_initial_state, delta_robot, serial_arm
from sioc.controllers.references import Circle, Helix
from sioc.experiments.metrics import control_stats, tracking_stats
from sioc.reproduce.serial import circle_inverse_dynamics, run_ioc

T0, T1 = 4.0, 20.0


@pytest.fixture(scope="module")
def circle_run():
    return run_ioc(compile_model(serial_arm()), Circle(), t_final=T1, spectral_radius_every=100)


@pytest.fixture(scope="module")
def circle_run_absolute():
    return run_ioc(compile_model(serial_arm(actuation="absolute")), Circle(), t_final=T1)


def _window(res):
    return (res.t >= T0) & (res.t <= T1)


# ---------------------------------------------------------------- serial arm, Table I / II
def _check_errors(res, figs):
    ts = tracking_stats(res, T0, T1)
    got = (ts["X"]["rms_m"], ts["X"]["max_abs_m"], ts["Y"]["rms_m"], ts["Y"]["max_abs_m"])
    for g, f in zip(got, figs):
        assert g <= 3 * f, (got, figs)
    assert res.status == "completed"


def test_serial_circle_tracking_errors(circle_run):
    """README: IOC relative 1.44e-5 / 2.24e-5 (E_x RMS / max), 2.69e-5 / 4.33e-5 m (E_y)."""
    _check_errors(circle_run, (1.44e-5, 2.24e-5, 2.69e-5, 4.33e-5))


def test_serial_circle_torques(circle_run):
    """README Table II: M1 21.96 / 31.32 / -31.32, M2 6.98 / 9.85 / -9.85 N m (relative)."""
    cs = control_stats(circle_run, T0, T1, ["M1", "M2"])
    assert cs["M1"]["rms"] == pytest.approx(21.96, abs=0.02)
    assert cs["M1"]["max"] == pytest.approx(31.32, abs=0.02)
    assert cs["M1"]["min"] == pytest.approx(-31.32, abs=0.02)
    assert cs["M2"]["rms"] == pytest.approx(6.98, abs=0.02)
    assert cs["M2"]["max"] == pytest.approx(9.85, abs=0.02)


@pytest.mark.slow
def test_serial_circle_absolute_torques(circle_run_absolute):
    """README: absolute torques 1.23e-5 / 1.78e-5, 2.38e-5 / 3.79e-5 m; M1 RMS 20.01,
    max 28.42 N m (the paper's NMPC column: 20.59 / 28.44)."""
    _check_errors(circle_run_absolute, (1.23e-5, 1.78e-5, 2.38e-5, 3.79e-5))
    ca = control_stats(circle_run_absolute, T0, T1, ["M1", "M2"])
    assert ca["M1"]["rms"] == pytest.approx(20.01, abs=0.02)
    assert ca["M1"]["max"] == pytest.approx(28.42, abs=0.02)


def test_serial_circle_inverse_dynamics_and_solver(circle_run):
    """README: steady torques equal the closed-form inverse dynamics to 8e-4 N m; spectral
    radius (exact Jacobian) below 2.3e-5; Newton median 4; max |Phi| 4.4e-16; no bound violation; the
    start-up saturates until 2.24 s."""
    rel = circle_run
    w = _window(rel)
    inv = circle_inverse_dynamics(rel.t - 0.001)
    assert np.abs(rel.u[w] - inv[w]).max() <= 3 * 8e-4
    rho = rel.spectral_radius[w]
    rho = rho[np.isfinite(rho)]
    assert rho.size >= 80 and rho.max() <= 3 * 2.3e-5     # every 100th step of 4-20 s
    assert np.median(rel.iterations[1:]) <= 4
    assert np.nanmax(rel.phi_max) <= 3 * 4.4e-16
    assert int(rel.bound_violations.sum()) == 0
    sat = np.abs(rel.u[1:]).max(axis=1) >= 50.0 - 1e-9
    assert rel.t[1:][sat].max() == pytest.approx(2.24, abs=0.05)


# ---------------------------------------------------------------- delta robot, cheap facts
def test_delta_holding_torques_and_workspace():
    """README: holding torques 9.3562, 7.3333, 5.7034 N m at q0 (translational); q0 from
    Table III projected with correction 1.4e-3; the helix leaves the workspace at 19.02 s;
    `paper` variant: unbalanced generalized force 1.25 N at q0."""
    from sioc.reproduce.delta import holding_torques, reachable_until
    cm = compile_model(delta_robot(variant="translational"))
    st = consistent_initial_state(cm)
    u, resid = holding_torques(cm, st.q)
    assert u == pytest.approx([9.3562, 7.3333, 5.7034], abs=2e-4)
    assert resid < 1e-9
    assert st.q_correction <= 3 * 1.4e-3
    assert reachable_until(cm, Helix(), st.q, 25.0, dt=0.05) == pytest.approx(19.02, abs=0.1)
    cp = compile_model(delta_robot(variant="paper"))
    _, resid_p = holding_torques(cp, consistent_initial_state(cp).q)
    assert resid_p == pytest.approx(1.25, abs=0.01)


def test_symplecticity_defects():
    """README: defect 1.0e-5 -> 2.1e-8 for eta = 16 -> 2 ms (slope 2.99); the `start`
    variant <= 1.1e-13; both slope 0.99 under damping."""
    from sioc.analysis.symplecticity import defect_table
    table = defect_table(arm=lambda c: serial_arm(joint_damping=c))
    d = {(v, c, e): x for v, c, e, x in table.rows}
    assert d[("midpoint", 0.0, 0.016)] <= 3 * 1.0e-5
    assert d[("midpoint", 0.0, 0.002)] <= 3 * 2.1e-8
    assert table.slopes[("midpoint", 0.0)] == pytest.approx(2.99, abs=0.1)
    assert max(x for (v, c, e), x in d.items() if v == "start" and c == 0.0) <= 3 * 1.1e-13
    for v in ("midpoint", "start"):
        assert table.slopes[(v, 0.5)] == pytest.approx(0.99, abs=0.1)


# ---------------------------------------------------------------- slow: the long runs
@pytest.mark.slow
def test_serial_weights_and_unknown_disturbance():
    """README: disturbance unknown 1.51e-5 / 2.70e-5 m; Q/R = 1e13 gives 1.44e-6 / 2.69e-6 m;
    tuned weights (Q = 4e12, Qv = 3e7) 3.60e-6 / 6.73e-6 m, last saturated step 0.74 s."""
    from sioc.reproduce.serial import TUNED_WEIGHTS
    cm = compile_model(serial_arm())
    for kw, (fx, fy) in ((dict(disturbance_known=False), (1.51e-5, 2.70e-5)), (dict(Q_hat=1e13), (1.44e-6, 2.69e-6)),
                         (TUNED_WEIGHTS, (3.60e-6, 6.73e-6))):
        res = run_ioc(cm, Circle(), t_final=T1, **kw)
        ts = tracking_stats(res, T0, T1)
        assert ts["X"]["rms_m"] <= 3 * fx and ts["Y"]["rms_m"] <= 3 * fy, (kw, ts)
        if kw is TUNED_WEIGHTS:
            sat = np.abs(res.u[1:]).max(axis=1) >= 50.0 - 1e-9
            assert res.t[1:][sat].max() == pytest.approx(0.74, abs=0.05)


@pytest.mark.slow
def test_delta_translational_helix():
    """README: max error after 1 s 8.9e-7 m, 3 Newton iterations at every step after 1 s,
    max |u| 195.4 N m (start-up), max |Phi| 4.4e-16."""
    from sioc.reproduce.delta import run_delta_ioc
    cm = compile_model(delta_robot(variant="translational"))
    res = run_delta_ioc(cm, t_final=15.0)
    w = res.t >= 1.0
    assert res.status == "completed"
    assert np.linalg.norm(res.error[w], axis=1).max() <= 3 * 8.9e-7
    assert set(res.iterations[w].tolist()) == {3}
    assert np.abs(res.u).max() == pytest.approx(195.4, abs=0.1)
    assert np.nanmax(res.phi_max) <= 3 * 4.4e-16


@pytest.mark.slow
def test_delta_paper_variant_fails_at_1_14_s():
    """README: the `paper` variant (gravity -Z) fails at 1.14 s: the platform tips over (the
    README says the moment moves with rounding: 1.31 s before the automatic sensitivity mode
    and the mirrored H of the IOC QP changed the arithmetic order)."""
    from sioc.reproduce.delta import run_delta_ioc
    res = run_delta_ioc(compile_model(delta_robot(variant="paper")), t_final=3.0)
    assert res.status != "completed"
    assert res.t[-1] == pytest.approx(1.14, abs=0.05)


@pytest.mark.slow
def test_mujoco_delta_ioc_and_pd(tmp_path):
    """README: MuJoCo plant, delta, IOC max error after 1 s 8.94e-7 m; PD with the paper's
    gains does not track (about 0.7 m on the internal plant; > 0.1 m here)."""
    from sioc.reproduce.cosim import cosim_delta_controllers
    s = cosim_delta_controllers(tmp_path, t_final=3.0, controllers=("IOC", "PD+gravity"), progress=False)
    assert s["controllers"]["IOC"]["max_error_after_1s_m"] <= 3 * 8.94e-7
    assert s["controllers"]["IOC"]["max_abs_u_Nm"] <= 200.0
    assert s["controllers"]["PD+gravity"]["max_error_after_1s_m"] > 0.1
