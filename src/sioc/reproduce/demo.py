"""``sioc demo`` (``make demo``): the paper's headline results in about two minutes.

:func:`run_demo` runs, at the paper's full lengths but without sweeps, baselines on the
internal plant or animations (those are in ``sioc reproduce all``):

1. the uncontrolled serial arm for 20 s (energy and constraint drift of the symplectic step);
2. the IOC on the serial arm's circle (eq 54, disturbance eq 55 known), 20 s: Tables I-II
   (IOC row beside the paper's columns), Figs 2a, 3 and 4;
3. the IOC on the delta robot's helix (eq 58, ``translational`` variant, the one that
   tracks), 15 s: Figs 6, 7a, 7b and the mechanism at 0, 4.02 and 15 s;
4. the virtual experiment: IOC and PD on the delta robot simulated by MuJoCo
   (a Fig 7 analogue; NMPC2 joins them in ``sioc reproduce all``).

It writes ``index.md`` (every figure and table of the run, linked relative to it),
``summary.json`` and the figures into one folder, and returns the summary dict.

Every IOC run of the demo reproduces a paper result, so it runs the paper's method
(:meth:`sioc.controllers.ioc.IOCOptions.paper`, through :func:`sioc.reproduce.serial.run_ioc`,
:func:`sioc.reproduce.delta.run_delta_ioc` and :mod:`sioc.reproduce.comparison`), not the
IOCOptions defaults (which add the robust extensions of issue 12).
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ..results import atomic_write_text

__all__ = ["run_demo", "summary_lines"]

#: length (s) of the MuJoCo Fig 7 analogue in the demo (the full one is 15 s)
DEMO_MUJOCO_T = 6.0


def _fig_circle(out, res, unc):
    from ..experiments import plots
    p = plots.plt()
    fig, ax = p.subplots(figsize=(6.2, 6.2))
    ax.plot(res.y_ref[:, 0], res.y_ref[:, 1], "k--", lw=1.2, label="reference (eq 54)")
    ax.plot(res.y[:, 0], res.y[:, 1], color="C0", lw=1.0, label="IOC")
    ax.plot(unc.y[:, 0], unc.y[:, 1], color="0.75", lw=0.5, label="no control")
    ax.plot(*res.y[0], "ko", ms=4)
    ax.set_aspect("equal"); ax.set_xlabel("X [m]"); ax.set_ylabel("Y [m]")
    ax.set_title("Fig 2a: serial arm tip on the circle (eq 54)")
    ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.1), ncol=3, fontsize=8); ax.grid(alpha=0.3)
    return plots.save(fig, out / "fig2a_circle.png")


def run_demo(out, *, progress: bool = True, mujoco_t_final: float = DEMO_MUJOCO_T) -> dict:
    """Run the demo into ``out`` (a folder) and return its summary (also ``summary.json``).

    The summary holds, per part, the figures' paths and the headline numbers (SI units:
    errors in m, torques in N m, energy in J, times in s); ``summary["index"]`` is the path
    of ``index.md``.
    """
    from ..compiled import compile_model, consistent_initial_state
    from ..controllers.references import Circle
    from ..integrators import StepOptions, simulate
    from ..robots import delta_robot, serial_arm
    from . import cosim, delta, serial
    from ..experiments.metrics import control_stats, tracking_stats
    from .uncontrolled import prepare_output_dir, run_uncontrolled

    out = prepare_output_dir(out)
    clock = time.perf_counter()
    summary: dict = {"figures": {}, "tables": {}, "wall_time_s": {}}
    figs, tabs, wall = summary["figures"], summary["tables"], summary["wall_time_s"]

    t = time.perf_counter()
    unc = run_uncontrolled(out / "uncontrolled", t_final=20.0, progress=progress)
    summary["uncontrolled"] = {k: unc[k] for k in ("max_abs_phi", "max_abs_energy_error_J", "status")}
    figs["uncontrolled arm: energy and constraints (20 s, no input)"] = unc["files"]["figure"]
    wall["uncontrolled"] = time.perf_counter() - t

    t = time.perf_counter()
    s_out = out / "serial"
    s_out.mkdir(parents=True, exist_ok=True)
    cm = compile_model(serial_arm())
    circ = serial.run_ioc(cm, Circle(), t_final=20.0, spectral_radius_every=25, progress=progress,
                          desc="IOC serial arm, circle")
    circ.save(s_out / "runs" / "ioc_circle")
    t0, t1 = 4.0, 20.0
    serial._write_tables(s_out, {"IOC (relative torques)": circ}, t0, t1)
    tabs["Table I: tracking errors (serial arm, 4-20 s)"] = str(s_out / "table1_tracking_errors.md")
    tabs["Table II: control inputs (serial arm, 4-20 s)"] = str(s_out / "table2_control_inputs.md")
    unc_res = simulate(cm, 20.0, options=StepOptions(eta=0.002), raise_on_failure=True)
    inv = serial.circle_inverse_dynamics(circ.t - 0.001)
    figs["Fig 2a: circle"] = str(_fig_circle(s_out, circ, unc_res))
    figs["Fig 3: errors (linear and log) and inputs"] = str(serial._fig_errors_inputs(s_out, circ, 50.0, inv_dyn=inv))
    figs["Fig 4: spectral radius of psi (Remark 2)"] = str(serial._fig_spectral(s_out, circ, t0, t1))
    ts, cs_ = tracking_stats(circ, t0, t1), control_stats(circ, t0, t1, ["M1", "M2"])
    w = (circ.t >= t0) & (circ.t <= t1)
    rho = circ.spectral_radius[w]
    summary["serial"] = {"E_x_rms_m": ts["X"]["rms_m"], "E_y_rms_m": ts["Y"]["rms_m"],
                         "M1_rms_Nm": cs_["M1"]["rms"], "M2_rms_Nm": cs_["M2"]["rms"],
                         "inverse_dynamics_max_diff_Nm": float(np.abs(circ.u[w] - inv[w]).max()),
                         "spectral_radius_max": float(np.nanmax(rho)),
                         "newton_iterations_median": float(np.median(circ.iterations[1:])),
                         "controller_step_cpu_median_us": float(np.nanmedian(circ.cpu_s) * 1e6),
                         "status": str(circ.status)}
    wall["serial"] = time.perf_counter() - t

    t = time.perf_counter()
    d_out = out / "delta"
    d_out.mkdir(parents=True, exist_ok=True)
    cmd = compile_model(delta_robot(variant="translational"))
    dres = delta.run_delta_ioc(cmd, t_final=15.0, progress=progress, desc="IOC delta, helix")
    dres.save(d_out / "runs" / "ioc_translational")
    runs = {"translational": dres}
    figs["Fig 6: Newton iterations (delta)"] = str(delta._fig6(d_out, runs))
    figs["Fig 7a: platform centroid vs helix"] = str(delta._fig7a(d_out, runs, dres.t))
    figs["Fig 7b: control inputs (delta)"] = str(delta._fig7b(d_out, runs))
    figs["delta tracking error"] = str(delta._fig_errors(d_out, runs))
    figs["delta mechanism at 0, 4.02, 15 s"] = str(delta._fig_mechanism(d_out, cmd, dres, [0.0, 4.02, dres.t[-1]]))
    w1 = dres.t >= 1.0
    summary["delta"] = {"variant": "translational", "status": str(dres.status),
                        "max_error_after_1s_m": float(np.linalg.norm(dres.error[w1], axis=1).max()),
                        "newton_iterations_after_1s": sorted({int(i) for i in dres.iterations[w1]}),
                        "max_abs_u_Nm": float(np.abs(dres.u).max()),
                        "max_abs_phi": float(np.nanmax(dres.phi_max)),
                        "q0_projection_correction": consistent_initial_state(cmd).q_correction}
    wall["delta"] = time.perf_counter() - t

    t = time.perf_counter()
    m_out = out / "mujoco"
    fm = cosim.cosim_delta_controllers(m_out, t_final=mujoco_t_final, controllers=("IOC", "PD+gravity"),
                                       progress=progress)
    figs[f"Fig 7 analogue: IOC and PD, delta in MuJoCo ({mujoco_t_final:g} s)"] = fm["figure"]
    tabs["Fig 7 analogue table (MuJoCo)"] = str(m_out / "fig7_mujoco_controllers.md")
    summary["mujoco"] = fm["controllers"]
    wall["mujoco"] = time.perf_counter() - t
    wall["total"] = time.perf_counter() - clock

    summary["index"] = str(_write_index(out, summary))
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, default=str) + "\n")
    return summary


def _write_index(out: Path, summary: dict) -> Path:
    """``index.md``: the summary lines, every table inlined and every figure embedded."""
    lines = ["# sioc demo\n", "```", *summary_lines(summary, index=False), "```\n", "## Tables\n"]
    for title, path in summary["tables"].items():
        text = Path(path).read_text().strip().splitlines()
        body = [ln for ln in text if not ln.startswith("# ")]
        lines += [f"### {title}\n", f"([{Path(path).relative_to(out).as_posix()}]"
                  f"({Path(path).relative_to(out).as_posix()}))\n", *body, ""]
    lines.append("## Figures\n")
    for title, path in summary["figures"].items():
        rel = Path(path).relative_to(out).as_posix()
        lines += [f"### {title}\n", f"![{title}]({rel})\n"]
    lines.append("The full reproduction (sweeps, baselines, animations, robustness, NMPC2 in MuJoCo): "
                 "`sioc reproduce all`.\n")
    return atomic_write_text(out / "index.md", "\n".join(lines))


def summary_lines(summary: dict, *, index: bool = True) -> list[str]:
    """About 15 human-readable lines of the demo's headline numbers."""
    u, s, d, m, w = (summary["uncontrolled"], summary["serial"], summary["delta"], summary["mujoco"],
                     summary["wall_time_s"])
    lines = [
        "sioc demo: paper sec. V.A (serial arm) and V.B (delta robot), eta = 2 ms",
        f"uncontrolled arm, 20 s:     max |Phi| {u['max_abs_phi']:.1e}, max |E - E0| {u['max_abs_energy_error_J']:.1e} J",
        f"serial arm, IOC on circle:  E_x / E_y RMS {s['E_x_rms_m']:.2e} / {s['E_y_rms_m']:.2e} m (4-20 s)",
        "                            paper Table I IOC: 5e-06 / 1e-05 m",
        f"  inputs M1 / M2 RMS        {s['M1_rms_Nm']:.2f} / {s['M2_rms_Nm']:.2f} N m "
        f"(closed-form inverse dynamics within {s['inverse_dynamics_max_diff_Nm']:.0e} N m)",
        f"  spectral radius of psi    max {s['spectral_radius_max']:.1e} (< 1: Remark 2); "
        f"Newton iterations median {s['newton_iterations_median']:.0f}",
        f"  IOC step() CPU            median {s['controller_step_cpu_median_us']:.0f} us "
        "(paper's MATLAB: 448 us)",
        f"delta robot, IOC on helix:  max error after 1 s {d['max_error_after_1s_m']:.1e} m, "
        f"max |u| {d['max_abs_u_Nm']:.1f} N m (|u| <= 200)",
        f"  Newton iterations after 1 s {d['newton_iterations_after_1s']}; max |Phi| {d['max_abs_phi']:.1e}",
    ]
    for name, v in m.items():
        lines.append(f"MuJoCo delta, {name:<11} max error after 1 s {v['max_error_after_1s_m']:.1e} m, "
                     f"max |u| {v['max_abs_u_Nm']:.0f} N m, {v['status']}")
    lines.append(f"figures: {len(summary['figures'])}, tables: {len(summary['tables'])}; "
                 f"run time {w['total']:.0f} s")
    lines.append("full reproduction: sioc reproduce all (see docs/paper-vs-sioc.md for the differences)")
    if index:
        lines.append(f"index of every figure and table: {summary['index']}")
    return lines
