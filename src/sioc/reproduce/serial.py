"""Reproduction of paper section V.A: the planar serial arm (Tables I-II, Figs 2-4).

``sioc reproduce serial`` (and ``make demo``) call :func:`reproduce_serial`.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..compiled import compile_model
from ..controllers.ioc import IOCOptions, SymplecticIOC
from ..controllers.references import Circle, RandomPath
from ..integrators import StepOptions, simulate
from ..plants import InternalPlant
from ..results import atomic_write_text
from ..robots import paper_disturbance, serial_arm
from ..experiments import plots
from ..experiments.closed_loop import run_closed_loop
from ..experiments.metrics import (chatter_index, control_stats, iteration_histogram, paper_eq57_rms, rms,
                                   tracking_stats)
from .tables import markdown_table, write_csv

__all__ = ["reproduce_serial", "circle_inverse_dynamics", "PAPER_TABLE_I",
           "PAPER_TABLE_II", "run_ioc", "run_weight_sweep_study"]

#: Paper Table I (tracking errors, 1e-3 m) and Table II (inputs, N m), IOC column
PAPER_TABLE_I = {"IOC": {"X": {"rms": 0.005e-3, "max_abs": 0.011e-3}, "Y": {"rms": 0.010e-3, "max_abs": 0.016e-3}},
                 "NMPC1": {"X": {"rms": 2.0e-3, "max_abs": 2.8e-3}, "Y": {"rms": 2.0e-3, "max_abs": 2.8e-3}},
                 "NMPC2": {"X": {"rms": 8.1e-3, "max_abs": 8.8e-3}, "Y": {"rms": 4.7e-3, "max_abs": 7.1e-3}},
                 "PID": {"X": {"rms": 34.2e-3, "max_abs": 53.0e-3}, "Y": {"rms": 21.2e-3, "max_abs": 55.0e-3}}}
PAPER_TABLE_II = {"IOC": {"M1": {"rms": 10.31, "max": 14.24, "min": -15.24}, "M2": {"rms": 3.52, "max": 4.51, "min": -5.51}},
                  "NMPC1": {"M1": {"rms": 20.59, "max": 28.44, "min": -30.44}, "M2": {"rms": 6.98, "max": 9.86, "min": -9.86}},
                  "NMPC2": {"M1": {"rms": 20.47, "max": 28.39, "min": -30.40}, "M2": {"rms": 7.04, "max": 9.84, "min": -9.83}},
                  "PID": {"M1": {"rms": 20.94, "max": 30.49, "min": -20.18}, "M2": {"rms": 2.47, "max": 3.85, "min": -3.96}}}


def circle_inverse_dynamics(t, *, actuation="relative", mass=2.0, length=1.0, radius=0.01, g=9.8,
                            disturbance=True):
    """Closed-form inputs that make the arm follow the circle of eq (54) exactly.

    On the circle the elbow stays at 90 deg and theta1 = t, so theta1_dot = 1 rad/s,
    all accelerations vanish, and the joint-space dynamics reduce to
        tau1 = (m1 lc + m2 l1) g cos(theta1) + m2 lc g cos(theta1 + theta2)
        tau2 = m2 l1 lc sin(theta2) theta1_dot^2 + m2 lc g cos(theta1 + theta2)
    i.e. tau1 = 29.4 cos t - 9.8 sin t and tau2 = 1 - 9.8 sin t (N m) for the paper's
    data (the bar radius does not enter: the inertia terms multiply zero
    accelerations).  The motors supply tau - sigma (relative layout); the absolute
    layout gives M2 = tau2 - sigma2 and M1 = tau1 - sigma1 - M2.
    """
    t = np.asarray(t, float)
    lc = length / 2
    th1, th2 = t, np.pi / 2
    tau1 = (mass * lc + mass * length) * g * np.cos(th1) + mass * lc * g * np.cos(th1 + th2)
    tau2 = mass * length * lc * np.sin(th2) * 1.0 + mass * lc * g * np.cos(th1 + th2)
    s1, s2 = (np.sin(t), 1 - np.cos(t)) if disturbance else (0 * t, 0 * t)
    u1, u2 = tau1 - s1, tau2 - s2
    if actuation == "absolute":
        u1 = u1 - u2
    return np.stack([u1, u2], axis=-1)


#: weights meeting Table I's IOC accuracy without start-up chattering after 1 s (found by
#: the sweeps of ``reproduce_serial``): Q/R = 4e12 and the velocity-term extension Qv = 3e7
TUNED_WEIGHTS = {"Q_hat": 4e12, "R_hat": 1.0, "Qv_hat": 3e7}


def run_ioc(cm, reference, *, t_final=20.0, Q_hat=1e12, R_hat=1.0, bound=50.0, disturbance=paper_disturbance,
            disturbance_known=True, spectral_radius_every=0, progress=False, desc=None, eps=1e-7, Qv_hat=0.0):
    """IOC on the internal symplectic plant (the paper's numerical simulation), with the
    paper's method (:meth:`IOCOptions.paper`: the robustness extensions off) plus Qv_hat."""
    opts = IOCOptions.paper(Q_hat=Q_hat, R_hat=R_hat, u_min=-bound, u_max=bound, eta=0.002, eps=eps,
                      disturbance_known=disturbance_known, Qv_hat=Qv_hat)
    ctrl = SymplecticIOC(cm, reference, opts, disturbance=disturbance)
    plant = InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10), disturbance=disturbance)
    return run_closed_loop(ctrl, plant, t_final, disturbance=disturbance, progress=progress, desc=desc,
                           spectral_radius_every=spectral_radius_every,
                           metadata={"Q_hat": Q_hat, "R_hat": R_hat, "Qv_hat": Qv_hat, "bound": bound,
                                     "disturbance_known": disturbance_known})


def _write_tables(out: Path, runs: dict, t0: float, t1: float):
    """Table I (errors) and Table II (inputs): Markdown + CSV beside the paper's IOC values."""
    rows1, rows2 = [], []
    for name, res in runs.items():
        ts = tracking_stats(res, t0, t1)
        cs_ = control_stats(res, t0, t1, ["M1", "M2"])
        rows1.append([name, f"{ts['X']['rms_m']:.3e}", f"{ts['X']['max_abs_m']:.3e}",
                      f"{ts['Y']['rms_m']:.3e}", f"{ts['Y']['max_abs_m']:.3e}"])
        rows2.append([name] + [f"{cs_[j][k]:.2f}" for j in ("M1", "M2") for k in ("rms", "max", "min")])
    for col, label in (("IOC", "paper IOC"), ("NMPC1", "paper NMPC1 (a)"), ("NMPC2", "paper NMPC2 (b)"),
                       ("PID", "paper PID")):
        p1, p2 = PAPER_TABLE_I[col], PAPER_TABLE_II[col]
        rows1.append([label, f"{p1['X']['rms']:.3e}", f"{p1['X']['max_abs']:.3e}", f"{p1['Y']['rms']:.3e}",
                      f"{p1['Y']['max_abs']:.3e}"])
        rows2.append([label] + [f"{p2[j][k]:.2f}" for j in ("M1", "M2") for k in ("rms", "max", "min")])
    h1 = ["run", "E_x RMS [m]", "E_x max abs [m]", "E_y RMS [m]", "E_y max abs [m]"]
    h2 = ["run", "M1 RMS", "M1 max", "M1 min", "M2 RMS", "M2 max", "M2 min"]
    note = (f"\nWindow {t0:g}-{t1:g} s, ordinary RMS (the printed eq (57) divides by N instead of "
            "sqrt(N): a misprint). Inputs in N m.\n")
    atomic_write_text(out / "table1_tracking_errors.md", "# Table I - tracking errors\n\n" + markdown_table(rows1, h1) + note)
    atomic_write_text(out / "table2_control_inputs.md", "# Table II - control inputs\n\n" + markdown_table(rows2, h2) + note)
    write_csv(out / "table1_tracking_errors.csv", h1, rows1)
    write_csv(out / "table2_control_inputs.csv", h2, rows2)


def _fig_paths(out, circle, random, uncontrolled):
    p = plots.plt()
    fig, ax = p.subplots(1, 2, figsize=(12, 5.5))
    for a, res, title in ((ax[0], circle, "Fig 2a: circular path (eq 54)"),
                          (ax[1], random, "Fig 2b: random path")):
        a.plot(res.y_ref[:, 0], res.y_ref[:, 1], "k--", lw=1.2, label="reference")
        a.plot(res.y[:, 0], res.y[:, 1], color="C0", lw=1.0, label="IOC")
        if uncontrolled is not None and a is ax[0]:
            a.plot(uncontrolled.y[:, 0], uncontrolled.y[:, 1], color="0.75", lw=0.5, label="no control")
        a.plot(*res.y[0], "ko", ms=4)
        a.set_aspect("equal"); a.set_xlabel("X [m]"); a.set_ylabel("Y [m]"); a.set_title(title)
        a.legend(loc="upper left", bbox_to_anchor=(0.0, -0.12), ncol=3, fontsize=8); a.grid(alpha=0.3)
    return plots.save(fig, out / "fig2_paths.png")


def _fig_errors_inputs(out, res, bound, name="fig3_errors_inputs.png", title="Fig 3", inv_dyn=None):
    """Fig 3: errors on a linear axis (zoomed to t >= 1 s), |E| on a log axis (the 1e-5 m
    steady error is visible there), and the inputs with their bounds; legends sit outside
    the axes so they never cover data."""
    p = plots.plt()
    fig, ax = p.subplots(3, 1, figsize=(10, 9), sharex=True, height_ratios=(1, 1, 1.2))
    ax[0].plot(res.t, res.error[:, 0], lw=0.8, label="E_x")
    ax[0].plot(res.t, res.error[:, 1], lw=0.8, label="E_y")
    w = res.t >= 1.0
    lim = 1.2 * np.abs(res.error[w]).max() if np.any(w) else None
    if lim:
        ax[0].set_ylim(-lim, lim)
    ax[0].set_ylabel("tracking error [m]"); ax[0].grid(alpha=0.3)
    ax[0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax[0].set_title(f"{title}a: tracking errors (linear, y-axis zoomed to t >= 1 s)")
    for i, lab in enumerate(("|E_x|", "|E_y|")):
        ax[1].semilogy(res.t, np.maximum(np.abs(res.error[:, i]), 1e-12), lw=0.6, label=lab)
    ax[1].set_ylabel("|error| [m] (log)"); ax[1].grid(alpha=0.3, which="both")
    ax[1].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax[1].set_title(f"{title}a (log scale): start-up transient and steady error")
    for i in range(res.u.shape[1]):
        ax[2].plot(res.t[1:], res.u[1:, i], lw=0.8, label=f"M{i+1}")
    if inv_dyn is not None:
        for i in range(inv_dyn.shape[1]):
            ax[2].plot(res.t, inv_dyn[:, i], "k:", lw=0.8, label="closed-form inverse dynamics" if i == 0 else None)
    ax[2].axhline(bound, color="r", ls="--", lw=1, label=f"bounds +-{bound:g} N m")
    ax[2].axhline(-bound, color="r", ls="--", lw=1)
    ax[2].set_ylim(-1.15 * bound, 1.15 * bound)
    ax[2].set_ylabel("input [N m]"); ax[2].set_xlabel("t [s]")
    ax[2].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax[2].grid(alpha=0.3); ax[2].set_title(f"{title}b: control inputs")
    return plots.save(fig, out / name)


def _fig_spectral(out, res, t0, t1):
    p = plots.plt()
    fig, ax = p.subplots(figsize=(9, 3.8))
    m = np.isfinite(res.spectral_radius) & (res.t >= t0) & (res.t <= t1)
    ax.plot(res.t[m], res.spectral_radius[m], ".", ms=2)
    ax.axhline(1.0, color="r", ls="--", lw=1, label="unit circle")
    ax.set_yscale("log"); ax.set_xlabel("t [s]"); ax.set_ylabel("max |eig(d psi / dx)| [-]")
    # exact Jacobian (implicit function theorem + CasADi AD, sioc.controllers.psi), not finite
    # differences, whose noise (~1e-5 .. 1e-3) exceeds the true radius of ~2e-5
    ax.set_title("Fig 4: spectral radius of the closed-loop map psi at each step (Remark 2, exact Jacobian)")
    ax.legend(); ax.grid(alpha=0.3)
    return plots.save(fig, out / "fig4_spectral_radius.png")


def _fig_iterations(out, res):
    p = plots.plt()
    fig, ax = p.subplots(figsize=(9, 3.5))
    ax.plot(res.t[1:], res.iterations[1:], lw=0.6)
    ax.set_xlabel("t [s]"); ax.set_ylabel("Newton iterations")
    ax.set_title("Newton iterations per step, IOC on the circle"); ax.grid(alpha=0.3)
    return plots.save(fig, out / "newton_iterations.png")


def _fig_sweep(out, sweep):
    p = plots.plt()
    fig, ax = p.subplots(1, 2, figsize=(11, 4))
    ratio = [s["Q_over_R"] for s in sweep]
    ax[0].loglog(ratio, [s["rms_x_m"] for s in sweep], "o-", label="E_x RMS")
    ax[0].loglog(ratio, [s["rms_y_m"] for s in sweep], "s-", label="E_y RMS")
    ax[0].axhline(5e-6, color="C0", ls=":", lw=1, label="paper IOC E_x 5e-6 m")
    ax[0].axhline(1e-5, color="C1", ls=":", lw=1, label="paper IOC E_y 1e-5 m")
    ax[0].set_xlabel("Q_hat / R_hat"); ax[0].set_ylabel("RMS error 4-20 s [m]"); ax[0].legend(fontsize=8)
    ax[0].grid(alpha=0.3, which="both"); ax[0].set_title("tracking vs weight ratio")
    ax[1].loglog(ratio, [s["chatter_after_1s_Nm"] for s in sweep], "o-", label="after 1 s")
    ax[1].loglog(ratio, [s["chatter_first_1s_Nm"] for s in sweep], "s--", label="first 1 s (start-up)")
    ax[1].loglog(ratio, [max(s["chatter_after_3s_Nm"], 1e-6) for s in sweep], "^:", label="after 3 s")
    ax[1].set_xlabel("Q_hat / R_hat"); ax[1].set_ylabel("RMS second difference of u [N m]")
    ax[1].set_title("input smoothness (chattering index)"); ax[1].legend(fontsize=8); ax[1].grid(alpha=0.3, which="both")
    return plots.save(fig, out / "weight_sweep.png")


def reproduce_serial(out, *, quick: bool = False, progress: bool = True) -> dict:
    """Run every serial-arm experiment of paper V.A and write tables, figures, summary.json.

    Parameters
    ----------
    out : path
        Output folder.
    quick : bool
        Short runs (6 s, statistics over 4-6 s, coarse sweep) for tests.
    """
    from .uncontrolled import prepare_output_dir
    out = prepare_output_dir(out)
    T = 6.0 if quick else 20.0
    t0, t1 = 4.0, T
    cm = compile_model(serial_arm())
    cm_abs = compile_model(serial_arm(actuation="absolute"))
    circle = Circle()
    summary = {"window_s": [t0, t1], "quick": quick, "figures": {}, "tables": {}}
    every = 1 if not quick else 25
    runs = {}
    runs["IOC (relative torques)"] = circ = run_ioc(cm, circle, t_final=T, spectral_radius_every=every,
                                                    progress=progress, desc="IOC circle")
    runs["IOC (absolute torques)"] = circ_abs = run_ioc(cm_abs, circle, t_final=T, progress=progress,
                                                        desc="IOC circle, absolute torques")
    runs["IOC (disturbance unknown)"] = run_ioc(cm, circle, t_final=T, disturbance_known=False,
                                                           progress=progress, desc="IOC circle, sigma unknown")
    runs["IOC tuned (Q=4e12, Qv=3e7)"] = tuned = run_ioc(cm, circle, t_final=T, progress=progress,
                                                         desc="IOC circle, tuned weights", **TUNED_WEIGHTS)
    rnd = run_ioc(cm, RandomPath(seed=0, duration=T), t_final=T, progress=progress, desc="IOC random path")
    unc = simulate(cm, T, options=StepOptions(eta=0.002), raise_on_failure=True)
    tight = run_ioc(cm, circle, t_final=T, bound=15.0, progress=progress, desc="IOC circle, |u| <= 15")
    for name, res in list(runs.items()) + [("random", rnd), ("tight", tight)]:
        res.save(out / "runs" / name.replace(" ", "_").replace("(", "").replace(")", "").replace("|", ""))
    _write_tables(out, runs, t0, t1)
    summary["tables"] = {"I": str(out / "table1_tracking_errors.md"), "II": str(out / "table2_control_inputs.md")}

    # closed-form inverse dynamics along the circle as an independent check of the torques
    w = (circ.t >= t0) & (circ.t <= t1)
    inv = circle_inverse_dynamics(circ.t - 0.001)   # u_{k} acts over (t_{k-1}, t_k]: compare at midpoints
    inv_abs = circle_inverse_dynamics(circ.t - 0.001, actuation="absolute")
    summary["inverse_dynamics_check"] = {
        "relative_max_abs_diff_Nm": float(np.abs(circ.u[w] - inv[w]).max()),
        "absolute_max_abs_diff_Nm": float(np.abs(circ_abs.u[w] - inv_abs[w]).max()),
        "closed_form_relative_rms_Nm": rms(inv[w]).tolist(),
        "closed_form_absolute_rms_Nm": rms(inv_abs[w]).tolist()}
    summary["circle"] = {name: {"tracking": tracking_stats(r, t0, t1),
                                "control": control_stats(r, t0, t1, ["M1", "M2"]),
                                "eq57_printed_rms_error_m": paper_eq57_rms(r.error[(r.t >= t0) & (r.t <= t1)]).tolist(),
                                "newton_iterations_median": float(np.median(r.iterations[1:])),
                                "newton_iterations_max": int(r.iterations.max()),
                                "newton_iterations_histogram_after_1s": iteration_histogram(r, 1.0),
                                "lcp_pivots_total": int(r.pivots.sum()),
                                "bound_violations": int(r.bound_violations.sum()),
                                "max_abs_phi": float(np.nanmax(r.phi_max)),
                                "controller_step_cpu_median_us": float(np.nanmedian(r.cpu_s) * 1e6),
                                "chatter_after_1s_Nm": chatter_index(r, 1.0),
                                "chatter_after_3s_Nm": chatter_index(r, 3.0),
                                "last_saturated_step_s": _last_saturated(r, 50.0),
                                "relaxed_steps": int((r.relaxations > 0).sum()),
                                "status": r.status, "message": r.message}
                         for name, r in runs.items()}
    rho = circ.spectral_radius[(circ.t >= t0) & (circ.t <= t1)]
    rho = rho[np.isfinite(rho)]
    summary["spectral_radius"] = {"max": float(rho.max()), "median": float(np.median(rho)),
                                  "all_below_one": bool(np.all(rho < 1)), "samples": int(rho.size)}
    summary["random_path"] = {"tracking": tracking_stats(rnd, t0, t1), "control": control_stats(rnd, t0, t1, ["M1", "M2"]),
                              "bound_violations": int(rnd.bound_violations.sum()), "status": rnd.status}
    sat = np.abs(tight.u[1:]) >= 15.0 - 1e-12
    summary["tight_bound_15Nm"] = {"fraction_of_steps_saturated": float(sat.any(axis=1).mean()),
                                   "longest_saturated_stretch_s": float(_longest_run(sat.any(axis=1)) * 0.002),
                                   "max_abs_u": float(np.abs(tight.u).max()),
                                   "bound_violations": int(tight.bound_violations.sum()),
                                   "tracking": tracking_stats(tight, t0, t1), "status": tight.status}

    # Q/R sweep (trade-off between tracking error and input smoothness) and the velocity-weight
    # sweep: the study spec serial_weight_sweep, run in this process into <out>/weight_sweep_study
    wspec, sweep_runs, wrep = run_weight_sweep_study(out / "weight_sweep_study", quick=quick, progress=progress)
    sweep, vsweep = [], []
    main_grid = dict(wspec.grid)       # [grid]: the Q_hat / R_hat sweep; [[grids]]: Qv_hat at Q_hat = 4e12
    for c, r in sweep_runs:
        ts = tracking_stats(r, t0, t1)
        entry = {"rms_x_m": ts["X"]["rms_m"], "rms_y_m": ts["Y"]["rms_m"],
                 "last_saturated_step_s": _last_saturated(r, c.bound),
                 "chatter_after_1s_Nm": chatter_index(r, 1.0), "chatter_after_3s_Nm": chatter_index(r, 3.0),
                 "bound_violations": int(r.bound_violations.sum()), "status": r.status}
        if c.Q_hat in main_grid["Q_hat"] and c.Qv_hat in main_grid["Qv_hat"]:
            sweep.append({"Q_over_R": c.Q_hat / c.R_hat, **entry, "max_abs_x_m": ts["X"]["max_abs_m"],
                          "max_abs_y_m": ts["Y"]["max_abs_m"], "chatter_first_1s_Nm": chatter_index(r, 0.0, 1.0),
                          "newton_iterations_median": float(np.median(r.iterations[1:]))})
        else:
            vsweep.append({"Q_hat": c.Q_hat, "Qv_hat": c.Qv_hat, **entry})
    summary["weight_sweep"] = sweep
    summary["velocity_weight_sweep"] = vsweep
    summary["weight_sweep_study"] = {"spec": str(wspec.source), "study_dir": str(out / "weight_sweep_study"),
                                     "cases": wrep.total, "wall_s": wrep.wall_s, "by_status": wrep.by_status,
                                     "command": "sioc study studies/serial_weight_sweep.toml"}
    ok = [s for s in sweep if s["rms_x_m"] <= 5e-6 and s["rms_y_m"] <= 1e-5 and s["status"] == "completed"]
    summary["paper_table_I_accuracy_reached_at_Q_over_R"] = ok[0]["Q_over_R"] if ok else None

    figs = summary["figures"]
    figs["fig2_paths"] = str(_fig_paths(out, circ, rnd, unc))
    figs["fig3_errors_inputs"] = str(_fig_errors_inputs(out, circ, 50.0, inv_dyn=inv))
    figs["fig3_absolute_torques"] = str(_fig_errors_inputs(out, circ_abs, 50.0, "fig3_absolute_torques.png",
                                                           "Fig 3 (absolute torques)", inv_dyn=inv_abs))
    figs["fig3_tuned"] = str(_fig_errors_inputs(out, tuned, 50.0, "fig3_tuned_weights.png",
                                                "Fig 3 (Q=4e12, Qv=3e7)", inv_dyn=inv))
    figs["tight_bound"] = str(_fig_errors_inputs(out, tight, 15.0, "tight_bound_15Nm.png", "|u| <= 15 N m"))
    figs["fig4_spectral_radius"] = str(_fig_spectral(out, circ, t0, t1))
    figs["newton_iterations"] = str(_fig_iterations(out, circ))
    figs["weight_sweep"] = str(_fig_sweep(out, sweep))
    try:
        figs["animation"] = str(plots.animate_mechanism(
            cm, circ.window(0, 6.4 if not quick else 1.0), out / "arm_circle.gif", fps=15, trail=circ.y,
            reference=circ.y_ref, title="IOC, circle", limits=((-2.1, 2.1), (-2.1, 2.1))))
    except (ImportError, RuntimeError, ValueError) as exc:  # Pillow missing
        figs["animation"] = f"not written: {exc}"
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, default=str) + "\n")
    return summary


#: the quick mode's thinning of the weight sweep study (``StudySpec.restrict``): 4 + 2 cases of 6 s
QUICK_SWEEP = {"Q_hat": (1e8, 1e10, 1e12, 1e14, 4e12), "Qv_hat": (0.0, 3e7)}


def run_weight_sweep_study(out, *, quick: bool = False, progress: bool = False):
    """Run the shipped study spec ``serial_weight_sweep`` (the Q_hat / R_hat sweep and the
    Qv_hat sweep at Q_hat = 4e12, paper's method, internal plant) in this process into ``out``
    (a study directory, rewritten); ``quick``: 6 s runs of the :data:`QUICK_SWEEP` cases.
    Returns (spec as run, [(CaseParams, Result), ...] in the spec's case order, StudyReport)."""
    from ..results import Result
    from ..studies import StudyStore, load_spec, run_study
    from ..studies.spec import shipped_spec
    spec = load_spec(shipped_spec("serial_weight_sweep"))
    if quick:
        spec = spec.with_base(t_final=6.0).restrict(**QUICK_SWEEP)
    rep = run_study(spec, out, executor="inprocess", overwrite=True, progress=progress)
    store = StudyStore(out)
    return spec, [(c, Result.load(store.results_dir / c.key())) for c in spec.cases()], rep


def _last_saturated(res, bound: float) -> float:
    """Time (s) of the last step with an input at its bound (end of the start-up transient)."""
    sat = np.abs(res.u[1:]).max(axis=1) >= bound - 1e-9
    return float(res.t[1:][sat].max()) if sat.any() else 0.0


def _longest_run(mask) -> int:
    best = cur = 0
    for v in mask:
        cur = cur + 1 if v else 0
        best = max(best, cur)
    return best
