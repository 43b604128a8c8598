"""Reproduction of paper section V.B, numerical simulation: the delta robot on the helix.

``sioc reproduce delta`` calls :func:`reproduce_delta`: IOC tracking of the helix of
eq (58) (Q = 1e13 I3, R = I3, |u| <= 200 N m, eta = 2 ms, eps = 1e-7) on the
internal DAE plant for both joint variants, Figs 6 and 7, the mechanism at
t = 0, 4.02 and 15 s, an animation, the static holding torques checked by a
virtual-work argument, and the reachable-workspace limit of the helix.
"""
from __future__ import annotations

import json

import numpy as np

from ..compiled import compile_model, consistent_initial_state
from ..compiled.functions import CompiledModel
from ..controllers.ioc import IOCOptions, SymplecticIOC
from ..controllers.references import Helix
from ..errors import WorkspaceError
from ..integrators import StepOptions
from ..model import quaternion as quat
from ..plants import InternalPlant
from ..results import atomic_write_text
from ..robots import delta_robot
from ..experiments import plots
from ..experiments.closed_loop import run_closed_loop
from ..experiments.metrics import control_stats, iteration_histogram, tracking_stats

__all__ = ["reproduce_delta", "holding_torques", "holding_torques_virtual_work", "reachable_until",
           "run_delta_ioc", "platform_rotation_deg", "bar_spin_deg"]


# ----------------------------------------------------------------------------- statics
def holding_torques(cm: CompiledModel, q: np.ndarray, t: float = 0.0):
    """Static inputs at q: least squares of Q_g + A u - Phi_q^T lambda = 0 (eqs 1, 6 at rest).

    A thin wrapper of :func:`sioc.dynamics.holding_torques` (the least-norm, least-squares
    solution on the tangent space; unique for both delta variants).

    Returns (u (m,) in N m, residual) where residual is the norm of the unbalanced generalized
    force (zero when the actuators can hold the configuration).
    """
    from ..dynamics import holding_torques as _holding
    res = _holding(cm, q, t)
    return res.u, res.residual


def _solve_with_arm_angles(cm: CompiledModel, q_start, thetas, joints, q_ref):
    """Positions with the actuated hinge angles prescribed (Newton, least change)."""
    import casadi as cs
    model = cm.model
    key = "_arm_angle_fun"
    if not hasattr(cm, key):
        qs = cs.SX.sym("q", model.n)
        kin = model.kinematics(qs)
        rows = []
        for jn in joints:
            j = model.joint(jn)
            from ..model.joints import perpendicular_pair
            f, g = perpendicular_pair(j.axis_i)
            # the arm's reference direction f_j fixed in the arm at the reference pose
            rows.append((kin.vector(j.body_i, f), kin.vector(j.body_i, g), j))
        setattr(cm, key, (qs, kin, rows))
    qs, kin, rows = getattr(cm, key)
    # angle constraint: component of the arm's tip direction on (f, g) of the ground hinge frame
    exprs = []
    for (fi, gi, j), th in zip(rows, thetas):
        d = kin.vector(j.body_j, _arm_dir(cm, j, q_ref))
        exprs.append(cs.dot(d, gi) * np.cos(th) - cs.dot(d, fi) * np.sin(th))
    Phi = cs.vertcat(model.symbolic_constraints(qs, 0.0), *exprs)
    F = cs.Function("phi_theta", [qs], [Phi, cs.jacobian(Phi, qs)])
    q = q_start.copy()
    for _ in range(30):
        r, J = F(q)
        r = np.array(r).ravel(); J = np.array(J)
        if np.abs(r).max() < 1e-13:
            return q
        dq, *_ = np.linalg.lstsq(J, r, rcond=None)
        q = q - dq
    raise RuntimeError("position problem with prescribed arm angles did not converge")


def _arm_dir(cm, j, q_ref):
    """A body-frame vector of the arm perpendicular to the hinge axis, fixed at q_ref."""
    from ..model.joints import perpendicular_pair
    b = cm.model.body_index(j.body_j)
    A = quat.rotation_matrix(q_ref[7 * b + 3:7 * b + 7])
    f, _ = perpendicular_pair(j.axis_i)
    return A.T @ f


def holding_torques_virtual_work(cm: CompiledModel, q0: np.ndarray, h: float = 1e-5):
    """Independent check: tau_i = dU/dtheta_i with U the gravity potential as a function
    of the hinge angles theta (positions re-solved for each perturbed angle set)."""
    joints = [a.joint for a in cm.model.actuators]
    base = np.zeros(len(joints))
    out = np.zeros(len(joints))
    for i in range(len(joints)):
        vals = []
        for s in (+1, -1):
            th = base.copy(); th[i] = s * h
            q = _solve_with_arm_angles(cm, q0, th, joints, q0)
            vals.append(float(cm.potential(q)))
        out[i] = (vals[0] - vals[1]) / (2 * h)
    return out


# ----------------------------------------------------------------------------- workspace
def reachable_until(cm: CompiledModel, reference, q0, t_final: float, dt: float = 0.01,
                    cond_max: float = 1e9) -> float:
    """First time (s) at which the reference leaves the reachable workspace, by
    continuation of the inverse kinematics [Phi(q); y(q) - y~(t)] = 0 on the DAE model
    (least-change Newton).  Returns t_final if the whole path is reachable.
    Unreachable: Newton does not converge, or the mechanism reaches a singular
    configuration (condition number of [Phi_q; dy/dq] above cond_max; the constraint rows
    must be independent, as for both delta variants)."""
    q = q0.copy()
    for t in np.arange(0.0, t_final + 1e-12, dt):
        yt = reference(t)
        ok = False
        for _ in range(30):
            r = np.concatenate([np.array(cm.constraints(q, t)).ravel(), np.array(cm.output(q)).ravel() - yt])
            J = np.vstack([np.array(cm.constraint_jacobian(q, t)), np.array(cm.output_jacobian(q))])
            if np.abs(r).max() < 1e-12:
                ok = True
                break
            dq, *_ = np.linalg.lstsq(J, r, rcond=None)
            if not np.all(np.isfinite(dq)) or np.linalg.norm(dq) > 1.0:
                break
            q = q - dq
        if ok:
            # a singular configuration (a leg fully stretched) ends the workspace too
            sv = np.linalg.svd(J, compute_uv=False)
            ok = sv.min() > sv.max() / cond_max
        if not ok:
            return float(t)
    return float(t_final)


# ----------------------------------------------------------------------------- runs
def run_delta_ioc(cm, *, t_final=15.0, progress=False, desc=None, stop_at=None):
    """IOC on the internal plant for the helix; stops cleanly at ``stop_at`` (s) with a
    WorkspaceError message when the helix leaves the reachable workspace there.

    The paper's method (:meth:`IOCOptions.paper`: no extension beyond it), since this run
    reproduces the paper's Figs 6-7 (the robust defaults would change its numbers)."""
    opts = IOCOptions.paper(Q_hat=1e13, R_hat=1.0, u_min=-200.0, u_max=200.0, eta=0.002, eps=1e-7)
    ref = Helix()
    if stop_at is not None and stop_at < t_final:
        ref = _GuardedReference(ref, stop_at)
    ctrl = SymplecticIOC(cm, ref, opts)
    plant = InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10))
    return run_closed_loop(ctrl, plant, t_final, progress=progress, desc=desc)


class _GuardedReference(Helix):
    """The helix, refusing times beyond the reachable workspace (a clear condition)."""

    def __init__(self, helix, t_limit):
        object.__setattr__(self, "_t_limit", t_limit)
        for k in ("radius", "rise", "z0"):
            object.__setattr__(self, k, getattr(helix, k))

    def _eval(self, t):
        if t > self._t_limit:
            raise WorkspaceError(f"the helix of eq (58) leaves the reachable workspace of the delta "
                                 f"robot at t = {self._t_limit:.2f} s (reference point "
                                 f"{np.round(Helix._eval(self, self._t_limit), 4).tolist()} m)",
                                 time=self._t_limit)
        return Helix._eval(self, t)


def platform_rotation_deg(cm, res) -> np.ndarray:
    """Rotation angle (deg) of the platform from its initial orientation, per sample."""
    b = cm.model.body_index("platform")
    e = res.q[:, 7 * b + 3:7 * b + 7]
    c = np.clip(np.abs(e @ e[0]), 0.0, 1.0)
    return np.degrees(2 * np.arccos(c))


def bar_spin_deg(cm, res) -> np.ndarray:
    """Spin (deg) of each lower bar about its own long axis relative to t = 0, (N, 3)."""
    out = []
    for name in ("bar5", "bar6", "bar7"):
        b = cm.model.body_index(name)
        E = res.q[:, 7 * b + 3:7 * b + 7]
        A0 = quat.rotation_matrix(E[0])
        spins = []
        for e in E:
            A = quat.rotation_matrix(e)
            z = A[:, 2]
            # transport the initial x axis to the current frame by the minimal rotation z0 -> z
            z0, x0 = A0[:, 2], A0[:, 0]
            v = np.cross(z0, z); c = float(np.dot(z0, z))
            V = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
            Rm = np.eye(3) + V + V @ V / (1 + c) if c > -0.999 else np.eye(3)
            xr = Rm @ x0
            spins.append(np.degrees(np.arctan2(np.dot(np.cross(xr, A[:, 0]), z), np.dot(xr, A[:, 0]))))
        out.append(np.unwrap(np.radians(spins)) * 180 / np.pi)
    return np.array(out).T


# ----------------------------------------------------------------------------- figures
def _fig7a(out, runs, ref_t, name="fig7a_trajectory.png", title="Fig 7a"):
    """Fig 7a: the platform centroid against the helix, one 3-D panel per run, each on
    its own axes (a failing run cannot hide the one that tracks); returns the path."""
    p = plots.plt()
    n = len(runs)
    fig = p.figure(figsize=(5.2 * n, 5.4))
    for i, (label, r) in enumerate(runs.items()):
        ax = fig.add_subplot(1, n, i + 1, projection="3d")
        yr = Helix().sample(r.t if len(r.t) else ref_t)
        ax.plot(yr[:, 0], yr[:, 1], yr[:, 2], "k--", lw=1.2, label="reference (eq 58)")
        ax.plot(r.y[:, 0], r.y[:, 1], r.y[:, 2], lw=1.0, color=f"C{i}", label=label)
        ax.set_xlabel("X [m]"); ax.set_ylabel("Y [m]"); ax.set_zlabel("Z [m]")
        _few_ticks(ax)
        err = np.linalg.norm(r.error[r.t >= 1.0], axis=1) if np.any(r.t >= 1.0) else np.array([np.nan])
        ax.set_title(f"{label}\n{r.status}, to {r.t[-1]:.2f} s, max error after 1 s {np.nanmax(err):.1e} m",
                     fontsize=8)
        ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(f"{title}: platform centroid P_r against the helix (each run on its own axes)")
    return plots.save(fig, out / name)


def _few_ticks(ax, n=4):
    """At most ``n`` ticks per axis of a 3-D panel (the default ones overlap)."""
    from matplotlib.ticker import MaxNLocator
    for a in (ax.xaxis, ax.yaxis, ax.zaxis):
        a.set_major_locator(MaxNLocator(n))
        a.set_tick_params(labelsize=7)


def _fig7b(out, runs):
    p = plots.plt()
    fig, axes = p.subplots(len(runs), 1, figsize=(10, 3.2 * len(runs)), sharex=True, squeeze=False)
    for ax, (name, r) in zip(axes[:, 0], runs.items()):
        for i in range(3):
            ax.plot(r.t[1:], r.u[1:, i], lw=0.8, label=f"M{i+1}")
        ax.axhline(200, color="r", ls="--", lw=1, label="+-200 N m"); ax.axhline(-200, color="r", ls="--", lw=1)
        ax.set_ylabel("torque [N m]"); ax.set_title(f"Fig 7b: control inputs, {name}"); ax.grid(alpha=0.3)
        ax.set_ylim(-230, 230)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    axes[-1, 0].set_xlabel("t [s]")
    return plots.save(fig, out / "fig7b_inputs.png")


def _fig6(out, runs):
    p = plots.plt()
    fig, ax = p.subplots(figsize=(9, 3.5))
    for i, (name, r) in enumerate(runs.items()):
        ax.plot(r.t[1:], r.iterations[1:], lw=0.8, color=f"C{i}", label=name, drawstyle="steps-post")
    ax.set_xlabel("t [s]"); ax.set_ylabel("iterations"); ax.set_ylim(0, None)
    ax.set_title("Fig 6: Newton iterations per step (delta robot, IOC)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0)); ax.grid(alpha=0.3)
    return plots.save(fig, out / "fig6_iterations.png")


def _fig_errors(out, runs):
    p = plots.plt()
    fig, ax = p.subplots(figsize=(10, 4))
    for i, (name, r) in enumerate(runs.items()):
        ax.semilogy(r.t, np.maximum(np.linalg.norm(r.error, axis=1), 1e-12), lw=0.7, color=f"C{i}", label=name)
    ax.axhline(1e-4, color="k", ls=":", lw=1, label="1e-4 m target")
    ax.set_xlabel("t [s]"); ax.set_ylabel("|y - y~| [m]"); ax.set_title("Tracking error of P_r (delta robot)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0)); ax.grid(alpha=0.3, which="both")
    return plots.save(fig, out / "tracking_error.png")


def _fig_mechanism(out, cm, res, times):
    p = plots.plt()
    fig = p.figure(figsize=(5 * len(times), 5))
    yr = Helix().sample(res.t)
    for i, t in enumerate(times):
        k = int(np.argmin(np.abs(res.t - t)))
        ax = fig.add_subplot(1, len(times), i + 1, projection="3d")
        plots.plot_mechanism(ax, cm, res.q[k], planar=False)
        ax.plot(yr[:, 0], yr[:, 1], yr[:, 2], "--", color="0.6", lw=0.8)
        ax.plot(res.y[:k + 1, 0], res.y[:k + 1, 1], res.y[:k + 1, 2], color="C1", lw=1)
        ax.set_xlim(-0.8, 0.8); ax.set_ylim(-0.8, 0.8); ax.set_zlim(-0.3, 1.0)
        ax.set_xlabel("X [m]"); ax.set_ylabel("Y [m]"); ax.set_zlabel("Z [m]")
        _few_ticks(ax)
        ax.set_title(f"t = {res.t[k]:.2f} s")
    fig.suptitle("Delta robot following the helix (cf. Fig 7a configurations)")
    return plots.save(fig, out / "mechanism_0_4.02_15s.png")


def _fig_wander(out, cm, res, name):
    p = plots.plt()
    fig, ax = p.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    ax[0].plot(res.t, platform_rotation_deg(cm, res), lw=0.8)
    ax[0].set_ylabel("platform rotation [deg]"); ax[0].grid(alpha=0.3)
    ax[0].set_title(f"Unactuated coordinates, {name}")
    spins = bar_spin_deg(cm, res)
    for i in range(3):
        ax[1].plot(res.t, spins[:, i], lw=0.8, label=f"bar {i+5}")
    ax[1].set_ylabel("bar spin [deg]"); ax[1].set_xlabel("t [s]"); ax[1].legend(fontsize=7); ax[1].grid(alpha=0.3)
    return plots.save(fig, out / f"unactuated_{name.replace(' ', '_').replace(',', '')}.png")


# ----------------------------------------------------------------------------- main
def reproduce_delta(out, *, quick: bool = False, progress: bool = True, t_final: float = 15.0,
                    beyond: float = 25.0) -> dict:
    """Run the delta-robot experiments and write figures, tables and summary.json.

    Parameters
    ----------
    out : path
    quick : bool
        Short runs (3 s) for tests.
    t_final : float
        Length of the helix runs (s), the paper's 15 s.
    beyond : float
        A longer translational run asked to go to this time, to show the workspace limit.
    """
    from .uncontrolled import prepare_output_dir
    out = prepare_output_dir(out)
    T = 3.0 if quick else t_final
    summary = {"quick": quick, "t_final_s": T, "figures": {}}
    variants = {"translational": dict(variant="translational"),
                "paper": dict(variant="paper"),
                "paper, hanging (+Z gravity)": dict(variant="paper", gravity=+9.8)}
    cms, runs = {}, {}
    for name, kw in variants.items():
        cm = compile_model(delta_robot(**kw))
        cms[name] = cm
        st = consistent_initial_state(cm)
        u_static, resid = holding_torques(cm, st.q)
        entry = {"sizes": vars(cm.sizes) if hasattr(cm.sizes, "__dict__") else str(cm.sizes),
                 "n": cm.sizes.n, "s": cm.sizes.s, "dof": cm.sizes.dof,
                 "q0_projection_correction": st.q_correction,
                 "holding_torques_Nm": u_static.tolist(), "unbalanced_generalized_force": resid}
        if name == "translational":
            entry["holding_torques_virtual_work_Nm"] = holding_torques_virtual_work(cm, st.q).tolist()
        r = run_delta_ioc(cm, t_final=T, progress=progress, desc=f"IOC delta, {name}")
        runs[name] = r
        r.save(out / "runs" / name.replace(" ", "_").replace(",", "").replace("(", "").replace(")", ""))
        w1 = r.t >= 1.0
        entry.update({
            "status": r.status, "message": r.message, "reached_s": float(r.t[-1]),
            "tracking_after_1s": tracking_stats(r, 1.0, T),
            "max_error_after_1s_m": float(np.linalg.norm(r.error[w1], axis=1).max()) if w1.any() else None,
            "control": control_stats(r, 0.0, T, ["M1", "M2", "M3"]),
            "max_abs_u_Nm": float(np.abs(r.u).max()), "bound_violations": int(r.bound_violations.sum()),
            "newton_iterations_histogram_after_1s": iteration_histogram(r, 1.0),
            "newton_iterations_histogram_first_1s": iteration_histogram(r, 0.0, 1.0),
            "max_abs_phi": float(np.nanmax(r.phi_max)),
            "controller_step_cpu_median_us": float(np.nanmedian(r.cpu_s) * 1e6),
            "relaxed_steps": int((r.relaxations > 0).sum())})
        if cm.sizes.dof > 3:
            entry["failure_expected"] = ("under-actuated variant: the IOC does not control the platform "
                                         "rotation, which may tip over (a finding, not a failed reproduction)")
            rot = platform_rotation_deg(cm, r); spin = bar_spin_deg(cm, r)
            entry["platform_rotation_max_deg"] = float(rot.max())
            entry["platform_rotation_at_end_deg"] = float(rot[-1])
            entry["bar_spin_max_abs_deg"] = np.abs(spin).max(axis=0).tolist()
            summary["figures"][f"unactuated_{name}"] = str(_fig_wander(out, cm, r, name))
        summary[name] = entry
    # workspace limit of the helix (translational variant)
    cm = cms["translational"]
    st = consistent_initial_state(cm)
    limit = reachable_until(cm, Helix(), st.q, beyond, dt=0.05 if quick else 0.01)
    summary["helix_reachable_until_s"] = limit
    if not quick:
        longer = run_delta_ioc(cm, t_final=beyond, stop_at=limit, progress=progress,
                               desc=f"IOC delta to {beyond:g} s")
        summary["run_beyond_workspace"] = {"asked_s": beyond, "reached_s": float(longer.t[-1]),
                                           "status": longer.status, "message": longer.message,
                                           "max_error_before_stop_m": float(np.linalg.norm(longer.error, axis=1)[longer.t >= 1].max())}
    figs = summary["figures"]
    main_runs = {k: v for k, v in runs.items()}
    figs["fig6_iterations"] = str(_fig6(out, main_runs))
    figs["fig7a_trajectory"] = str(_fig7a(out, main_runs, runs["translational"].t))
    figs["fig7b_inputs"] = str(_fig7b(out, main_runs))
    figs["tracking_error"] = str(_fig_errors(out, main_runs))
    tr = runs["translational"]
    figs["mechanism"] = str(_fig_mechanism(out, cms["translational"], tr, [0.0, 4.02, tr.t[-1]]))
    try:
        figs["animation"] = str(plots.animate_mechanism(
            cms["translational"], tr, out / "delta_helix.gif", fps=10, planar=False, trail=tr.y,
            reference=Helix().sample(tr.t), title="IOC, delta (translational)",
            limits=((-0.8, 0.8), (-0.8, 0.8), (-0.3, 1.0)), every=int(0.25 / 0.002) if not quick else 50))
    except (ImportError, RuntimeError, ValueError) as exc:
        figs["animation"] = f"not written: {exc}"
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, default=str) + "\n")
    return summary
