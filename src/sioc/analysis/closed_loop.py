"""Linearized closed loop of the one-step IOC law (issue 12): eigenvalues against the weights,
the mass error and a one-step delay, and the -1 mode.

Two models of the loop controller + plant over one sampling period eta:

1. :func:`scalar_loop` - one output of unit mass-normalized gain through the midpoint rule
   the controller's internal model uses.  With w = eta v (m) the plant step is

       y_{k+1} = y_k + w_k + c b u,   w_{k+1} = w_k + 2 c b u          (p_{k+1} = 2 M v_m - p_k)

   b = eta^2 / (2 m) (m per N m through zeta2, eq 40) and c = m_model / m_plant (c > 1: a
   lighter plant).  The controller minimizes eq (37) with its extensions on its own model
   (c = 1), with zero reference (the error dynamics of a linear loop):

       Q (y+w+bu)^2 + Qv' (w+bu)^2 + Qd' (w+2bu)^2 + Qa (y+2w+3bu)^2 + R u^2 + S (u - u_prev)^2,

   Qv' = Qv_hat / eta^2 (difference velocity), Qd' = Qd_hat / eta^2 (end-point velocity).
   A delay of d steps applies the input computed d steps earlier.  The state is
   (y, w, u_1, ..., u_max(1,d)), u_j the input issued j steps ago (u_1 = u_prev).

   **The -1 mode.**  At high gain (Q b^2 >> R) the law is deadbeat in position: it picks u
   so that y_{k+1} = y~_{k+1}, whatever the velocity.  The midpoint rule then sets the
   end-point velocity w_{k+1} = 2 (y_{k+1} - y_k) - w_k, so a velocity error flips sign
   every step: with the predicted free error  p_k = y_k + w_k - y~_{k+1}
   p_{k+1} = (2 - 3c) p_k - (1 - c) p_{k-1},  i.e. z^2 - (2 - 3c) z + (1 - c) = 0:
   z = {0, -1} for an exact model (marginal), and |z| > 1 for any lighter plant (c > 1),
   where the correction overshoots each step (c = 1/0.9: z = -1.41).  A finite Q/R scales
   c by kappa = Q b^2 / (Q b^2 + R); the loop is stable iff c kappa < 1.  The difference
   velocity weight Qv_hat acts on y_{k+1} - y_k, which the position target already fixes,
   so it only lowers kappa (slower, not damped).  The end-point weight Qd_hat acts on the
   free velocity and moves the -1 pole inside: Qd_hat = 0.5 eta^2 Q_hat gives rho <= 0.61
   for c in [1/1.2, 1/0.8] at every gain Q b^2 >= 1.  A look-ahead output (y at t_{k+2}
   extrapolated at the end-point velocity, weight Qa_hat) also weights that free velocity:
   Qa_hat = Q_hat gives rho <= 0.64 over the same range (0.59 at 2 Q_hat), Qa_hat = 0.2 Q_hat
   with Qd 0.56; it is an option, off by default.  The input-rate weight S low-passes u
   (it penalizes exactly the alternation of the -1 mode) but also slows the loop (a pole
   moves toward +1), so it is not needed with Qd.  A one-step delay the controller does not
   model makes every weight choice of this one-step family unstable at every useful gain
   (rho >= 1.002 for Q b^2 >= 0.5, any Qd_hat / (eta^2 Q_hat) in 0..8 and S; exact masses,
   high gain: rho = 1.87 paper, 1.37 with Qd = 0.5 eta^2 Q_hat): the law's damping is the
   eta v term, of the same order as the delay's phase lag.

   **Delay compensation** (``IOCOptions.input_delay_steps = d``, ``compensated=True``): the
   controller predicts (y, w) at t_{k+d} with its own model and the d pending inputs, and
   applies the law there.  With an exact model the loop's poles are the undelayed ones plus d
   at zero (rho = 0.33 at high gain with Qd, as without delay); with mass errors within +-20 %
   and Qd = 0.5 eta^2 Q_hat the worst rho over gains >= 1 is 0.85 for d = 1 (0.61 without
   delay) and 1.0 (marginal, at -20 % mass) for d = 2; the paper's weights stay unstable
   (1.68 at d = 1, the -1 mode).  The serial arm's linearized loop (Q/R = 1e13, t = 2 s,
   :func:`arm_sweep`) agrees: one-step delay uncompensated 1.87 (paper) / 1.37 (defaults),
   2.05 / 1.51 at -20 % mass; compensated 0.96 / 0.33, and 1.35 / 0.85 at -20 % mass.

2. :func:`arm_loop_jacobian` - the serial arm itself: the map (theta, p_theta, u_prev,
   pending inputs) at t_k -> at t_{k+1} through the real controller (:class:`SymplecticIOC`,
   nominal model, with or without its delay compensation) and the symplectic plant of a
   mass-scaled arm (the reduced coordinates of
   :mod:`sioc.analysis.symplecticity`: absolute joint angles and their conjugate momenta),
   differentiated by central differences about a state on the tracking trajectory (q from
   inverse kinematics of the reference, the path's velocity).  Its eigenvalues confirm the
   scalar model.

:func:`draw_figure` writes ``closed_loop_eigenvalues.png``.

The analysis knows no particular robot: :func:`arm_sweep` and :func:`draw_figure` take the arm
as a builder, e.g. ``lambda f: serial_arm(disturbances=False, mass=2.0 * f)`` for the paper's
serial arm (:mod:`sioc.robots` sits above :mod:`sioc.analysis` in the package's layers).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import OptionsError

__all__ = ["scalar_loop", "scalar_radius", "arm_loop_jacobian", "path_state", "draw_figure"]


def scalar_loop(gain: float, c: float = 1.0, *, Qv_ratio: float = 0.0, Qd_ratio: float = 0.0,
                S_ratio: float = 0.0, Qa_ratio: float = 0.0, delay: int = 0,
                compensated: bool = False) -> np.ndarray:
    """Closed-loop matrix (2 + max(1, delay) square) of the scalar model (module docstring).

    The state is (y, w, u_1, ..., u_D), D = max(1, delay), u_j the input issued j steps ago
    (u_1 is the u_prev of the input-rate term).  With ``delay`` = d the plant applies u_d over
    [t_k, t_{k+1}] (the input computed at t_{k-d}); without delay the new input itself.

    Parameters
    ----------
    gain : float
        Q b^2 / R (dimensionless loop gain of the output weight; R = 1).
    c : float
        m_model / m_plant (1 = exact model; 1/(1+delta) for a plant mass error delta).
    Qv_ratio, Qd_ratio, S_ratio : float
        Qv_hat / (eta^2 Q_hat) ... i.e. Qv' / Q, Qd' / Q, and S / (Q b^2) (all dimensionless).
    Qa_ratio : float
        Qa_hat / Q_hat of the look-ahead output term Qa (y + 2 w + 3 b u)^2 (the output at
        t_{k+2} extrapolated at the end-point velocity: y_{k+1} + w_{k+1}).
    delay : int
        Steps between computing an input and applying it (0 or more).
    compensated : bool
        The controller knows the delay (``IOCOptions.input_delay_steps = delay``): it predicts
        (y, w) at t_{k+d} with its own model (c = 1) and the pending inputs u_d, ..., u_1
        (oldest first) and applies the law to the predicted state.
    """
    if isinstance(delay, bool) or delay < 0 or int(delay) != delay:
        raise OptionsError(f"delay must be a whole number of steps >= 0, got {delay!r}")
    delay = int(delay)
    b = 1.0
    Q = gain
    Qv, Qd, S, Qa = Qv_ratio * Q, Qd_ratio * Q, S_ratio * gain, Qa_ratio * Q
    H = Q + Qv + 4.0 * Qd + 9.0 * Qa + 1.0 + S
    D = max(1, delay)
    nz = 2 + D
    E = np.eye(nz)
    # the state the law sees: measured, or predicted d steps ahead by the model (c = 1)
    py, pw = E[0].copy(), E[1].copy()
    if compensated:
        for j in range(delay, 0, -1):            # u_d first (applied next), u_1 last
            py, pw = py + pw + b * E[1 + j], pw + 2.0 * b * E[1 + j]
    unew = (-(Q + 3.0 * Qa) * b / H) * py - ((Q + Qv + 2.0 * Qd + 6.0 * Qa) * b / H) * pw + (S / H) * E[2]
    applied = unew if delay == 0 else E[1 + delay]
    A = np.zeros((nz, nz))
    A[0] = E[0] + E[1] + c * b * applied
    A[1] = E[1] + 2.0 * c * b * applied
    A[2] = unew
    for j in range(2, D + 1):                    # older inputs shift by one step
        A[1 + j] = E[j]
    return A


def scalar_radius(gain, c=1.0, **kw) -> float:
    """Spectral radius of :func:`scalar_loop`."""
    return float(np.abs(np.linalg.eigvals(scalar_loop(gain, c, **kw))).max())


# ----------------------------------------------------------------------------- full arm
def path_state(cm, reference, t: float, q_guess=None):
    """(q (n,), qdot (n,)) on the reference at t: inverse kinematics of y~(t) and the path's
    velocity (central difference of y~, h = 1e-5 s) mapped to qdot."""
    from ..compiled.inverse_kinematics import inverse_kinematics, output_rates_to_velocities
    if q_guess is None:
        from ..compiled import consistent_initial_state
        q_guess = consistent_initial_state(cm, t0=t).q
    q0 = q_guess
    q = inverse_kinematics(cm, reference(t), np.asarray(q0, float), t)
    h = 1e-5
    yd = (reference(t + h) - reference(t - h)) / (2 * h)
    return q, output_rates_to_velocities(cm, q, yd, t)


@dataclass
class ArmLoop:
    """Closed-loop Jacobian of the serial arm at one state (see :func:`arm_loop_jacobian`)."""

    J: np.ndarray            # (2 dof + m (1 + delay))^2
    eigenvalues: np.ndarray
    radius: float


def arm_loop_jacobian(cm_ctrl, cm_plant, options, reference, t: float, *, delay: int = 0,
                      compensated: bool = False, h: float = 1e-6) -> ArmLoop:
    """Linearize controller + plant over one step about the tracking trajectory at t.

    Parameters
    ----------
    cm_ctrl : CompiledModel
        The controller's (nominal) serial arm.
    cm_plant : CompiledModel
        The plant's arm (e.g. ``serial_arm(mass=2 (1 + delta))``), same chain.
    options : IOCOptions
        Controller options (``soft_start`` is ignored: the state is on the path).
    reference : Reference
    t : float
        Time (s) of the linearization point.
    delay : int
        Steps of input delay in the plant.
    compensated : bool
        The controller knows the delay (``input_delay_steps = delay``: it predicts the state
        at t + delay eta with its own model and the pending inputs); False: it does not.
    h : float
        Central-difference step (rad, N m s, N m).
    """
    from ..controllers.base import PlantState
    from ..controllers.ioc import SymplecticIOC
    from ..integrators import StepOptions, SymplecticStepper
    from .symplecticity import _joint_chart
    import dataclasses
    if isinstance(delay, bool) or delay < 0 or int(delay) != delay:
        raise OptionsError(f"delay must be a whole number of steps >= 0, got {delay!r}")
    delay = int(delay)
    opts = dataclasses.replace(options, soft_start=0.0, input_delay_steps=delay if compensated else 0)
    chart_c, chart_p = _joint_chart(cm_ctrl), _joint_chart(cm_plant)
    dof, m = chart_c.dof, cm_ctrl.sizes.m
    eta = opts.eta
    stepper = SymplecticStepper(cm_plant, StepOptions(eta=eta, eps=1e-10))
    ctrl = SymplecticIOC(cm_ctrl, reference, opts)
    q, qd = path_state(cm_ctrl, reference, t)
    th0 = chart_c.theta(q)
    T = chart_c.T(th0)
    pth0 = T.T @ (np.array(cm_plant.mass_matrix(q)) @ qd)

    def plant_state(th, pth):
        qq = chart_p.q(th)
        TT = chart_p.T(th)
        M = np.array(cm_plant.mass_matrix(qq))
        thd = np.linalg.solve(TT.T @ M @ TT, pth)
        qdot = TT @ thd
        return qq, qdot, M @ qdot

    def controller(th, pth, u_prev, pend, c=ctrl):
        """The controller's input at t from (theta, p_theta), with u_prev and the pending
        inputs pend (delay, m), newest first (used only when it compensates the delay)."""
        qq, qdot, _ = plant_state(th, pth)
        Mc = np.array(cm_ctrl.mass_matrix(qq))
        c.reset(PlantState(t, qq, qdot, Mc @ qdot))
        c._u_prev = None if u_prev is None else np.array(u_prev, float)
        if c._delay:                             # its ring holds them oldest first
            c._pend[:] = pend[::-1]
            c._head = 0
        return c.step(t, PlantState(t, qq, qdot, Mc @ qdot))

    # the steady input (u_prev and pending inputs of a steady loop) from the undelayed law: the
    # fixed-point iteration u = law(prediction with u pending) of the compensated law alternates
    # (d u / d u_pending ~ -1.7, the deadbeat law undoing the pending input) and runs into the bounds
    ctrl0 = ctrl if not ctrl._delay else SymplecticIOC(cm_ctrl, reference, dataclasses.replace(opts, input_delay_steps=0))
    u_eq = controller(th0, pth0, None, None, ctrl0)
    for _ in range(3):                           # u_prev of a steady loop: the law's own input
        u_eq = controller(th0, pth0, u_eq, None, ctrl0)
    z0 = np.concatenate([th0, pth0, u_eq, np.tile(u_eq, delay)])

    def F(z):
        th, pth, up = z[:dof], z[dof:2 * dof], z[2 * dof:2 * dof + m]
        pend = z[2 * dof + m:].reshape(delay, m)
        u_new = controller(th, pth, up, pend)
        applied = u_new if delay == 0 else pend[-1]
        qq, _, pp = plant_state(th, pth)
        lam = np.zeros(cm_plant.sizes.s)
        r = stepper.step(qq, pp, lam, t, applied)
        th1 = chart_p.theta(r.q)
        pth1 = chart_p.T(th1).T @ r.p
        newpend = np.vstack([u_new[None], pend[:-1]]) if delay else pend
        return np.concatenate([th1, pth1, u_new, newpend.ravel()])

    N = z0.size
    J = np.zeros((N, N))
    for i in range(N):
        s = h * max(1.0, abs(z0[i]))
        zp = z0.copy(); zp[i] += s
        zm = z0.copy(); zm[i] -= s
        J[:, i] = (F(zp) - F(zm)) / (2 * s)
    # the angles advance along the path between t and t + eta: the Jacobian is what matters
    ev = np.linalg.eigvals(J)
    return ArmLoop(J=J, eigenvalues=ev, radius=float(np.abs(ev).max()))


# ----------------------------------------------------------------------------- figure
def draw_figure(out, *, arm=None) -> dict:
    """Eigenvalues of the linearized loop against Q_hat/R_hat, Qd_hat, Qv_hat, mass error
    and delay; writes ``closed_loop_eigenvalues.png`` in ``out`` and returns the data.

    ``arm``: the arm builder of :func:`arm_sweep` (e.g. ``lambda f: serial_arm(disturbances=False,
    mass=2.0 * f)``); panel (f), the arm's spectral radius against the mass error, is drawn
    when it is given (else left empty)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from pathlib import Path
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    gains = np.logspace(-2, 4, 121)
    cs = {"-20 %": 1 / 0.8, "-10 %": 1 / 0.9, "0": 1.0, "+10 %": 1 / 1.1, "+20 %": 1 / 1.2}
    data = {"gains": gains.tolist()}
    fig, ax = plt.subplots(2, 3, figsize=(17, 9))
    a = ax[0, 0]
    for lab, c in cs.items():
        r0 = [scalar_radius(g, c) for g in gains]
        r1 = [scalar_radius(g, c, Qd_ratio=0.5) for g in gains]
        a.semilogx(gains, r0, "-", label=f"paper, mass {lab}")
        a.semilogx(gains, r1, "--", label=f"Qd = 0.5 eta^2 Q, mass {lab}")
        data[f"paper {lab}"] = r0; data[f"Qd {lab}"] = r1
    a.axhline(1.0, color="k", lw=0.8)
    a.set_xlabel("loop gain Q_hat b^2 / R_hat  [-]  (b ~ eta^2 / 2m; arm: 1e12 -> 0.5...10)")
    a.set_ylabel("spectral radius of the loop [-]")
    a.set_title("(a) one-step law vs gain and plant mass error")
    a.legend(fontsize=6, ncol=2)
    a = ax[0, 1]
    ratios = np.linspace(0, 2, 81)
    for i, (lab, c) in enumerate(cs.items()):
        a.plot(ratios, [scalar_radius(1e3, c, Qd_ratio=x) for x in ratios], color=f"C{i}", label=f"Qd, mass {lab}")
        a.plot(ratios, [scalar_radius(1e3, c, Qa_ratio=x) for x in ratios], ":", color=f"C{i}",
               label=f"look-ahead Qa, mass {lab}")
    a.axhline(1.0, color="k", lw=0.8)
    a.set_xlabel("Qd_hat / (eta^2 Q_hat)  or  Qa_hat / Q_hat  [-]")
    a.set_ylabel("spectral radius [-]")
    a.set_title("(b) end-point velocity / look-ahead weight (gain 1e3)")
    a.legend(fontsize=7)
    a = ax[0, 2]
    vr = np.logspace(-2, 2, 81)
    for lab, c in (("-20 %", 1 / 0.8), ("0", 1.0), ("+20 %", 1 / 1.2)):
        a.semilogx(vr, [scalar_radius(1e3, c, Qv_ratio=x) for x in vr], label=f"Qv, mass {lab}")
        a.semilogx(vr, [scalar_radius(1e3, c, S_ratio=x) for x in vr], ":", label=f"S, mass {lab}")
    a.axhline(1.0, color="k", lw=0.8)
    a.set_xlabel("Qv_hat / (eta^2 Q_hat)  or  S / (Q_hat b^2)  [-]")
    a.set_ylabel("spectral radius [-]")
    a.set_title("(c) weights Qv and S (input rate), gain 1e3")
    a.legend(fontsize=7)
    a = ax[1, 0]
    for d, comp, col in ((0, False, "C0"), (1, False, "C3"), (1, True, "C2")):
        for qd, ls in ((0.0, "-"), (0.5, "--"), (4.0, ":")):
            a.semilogx(gains, [scalar_radius(g, 1.0, Qd_ratio=qd, delay=d, compensated=comp) for g in gains], ls,
                       color=col, label=f"delay {d}{' compensated' if comp else ''}, Qd ratio {qd}")
    comp20 = [scalar_radius(g, 1 / 0.8, Qd_ratio=0.5, delay=1, compensated=True) for g in gains]
    a.semilogx(gains, comp20, "-.", color="C4", label="delay 1 compensated, Qd 0.5, mass -20 %")
    data["delay 1 compensated Qd, mass -20 %"] = comp20
    a.axhline(1.0, color="k", lw=0.8)
    a.set_xlabel("loop gain Q_hat b^2 / R_hat  [-]")
    a.set_ylabel("spectral radius [-]")
    a.set_title("(d) one-step input delay, without and with compensation")
    a.legend(fontsize=6)
    a = ax[1, 1]
    th = np.linspace(0, 2 * np.pi, 200)
    a.plot(np.cos(th), np.sin(th), "k", lw=0.6)
    for lab, c in cs.items():
        e0 = np.linalg.eigvals(scalar_loop(1e3, c))
        e1 = np.linalg.eigvals(scalar_loop(1e3, c, Qd_ratio=0.5))
        a.plot(e0.real, e0.imag, "o", label=f"paper, mass {lab}")
        a.plot(e1.real, e1.imag, "x", label=f"Qd, mass {lab}")
    a.set_aspect("equal"); a.set_xlabel("Re z [-]"); a.set_ylabel("Im z [-]")
    a.set_title("(e) poles at gain 1e3 (o paper, x Qd)")
    a.legend(fontsize=6, ncol=2)
    a = ax[1, 2]
    if arm is not None:
        arm = arm_sweep(arm)
        data["arm"] = arm
        for key, mk in (("paper", "o-"), ("robust", "s--")):
            pts = arm[key]
            a.plot([100 * p["mass_error"] for p in pts], [p["radius"] for p in pts], mk, label=f"arm, {key}")
        for key, mk in (("paper", "o"), ("robust", "s")):
            a.plot([100 * p["mass_error"] for p in arm["delay"][key]], [p["radius"] for p in arm["delay"][key]], mk,
                   mfc="none", label=f"arm, {key}, 1-step delay")
            a.plot([100 * p["mass_error"] for p in arm["delay_compensated"][key]],
                   [p["radius"] for p in arm["delay_compensated"][key]], mk, ms=9, mfc="none", mew=2,
                   label=f"arm, {key}, 1-step delay compensated")
        a.axhline(1.0, color="k", lw=0.8)
        a.set_xlabel("plant mass error [%]")
        a.set_ylabel("spectral radius of the linearized arm loop [-]")
        a.set_title("(f) the arm, Q/R = 1e13, t = 2 s")
        a.legend(fontsize=7)
    else:
        a.set_axis_off()
    fig.suptitle("Closed loop of the one-step IOC law: the -1 mode and its damping (issue 12)")
    fig.tight_layout()
    path = out / "closed_loop_eigenvalues.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    data["figure"] = str(path)
    return data


def arm_sweep(arm, mass_errors=(-0.2, -0.1, 0.0, 0.1, 0.2), Q_hat: float = 1e13, t: float = 2.0, *,
              reference=None) -> dict:
    """Spectral radius of :func:`arm_loop_jacobian` for the paper's method and the defaults
    (IOCOptions.robust) over plant mass errors (and with a one-step delay at 0 and -20 %,
    without and with the controller's delay compensation).

    Parameters
    ----------
    arm : callable
        ``arm(f)`` builds the arm (without disturbance inputs) with its masses scaled by
        ``f = 1 + mass error``; ``arm(1.0)`` is the controller's model.  The paper's serial
        arm: ``lambda f: sioc.robots.serial_arm(disturbances=False, mass=2.0 * f)``.
    mass_errors : sequence of float
    Q_hat : float
    t : float
        Time (s) of the state on the tracking trajectory.
    reference : Reference, optional
        The tracked path (default :class:`~sioc.controllers.references.Circle`, eq 54).
    """
    from ..compiled import compile_model
    from ..controllers.ioc import IOCOptions
    from ..controllers.references import Circle
    if not callable(arm):
        raise OptionsError(f"arm_sweep: arm must be a builder f -> Model (masses scaled by f), got {arm!r}")
    cm = compile_model(arm(1.0))
    ref = Circle() if reference is None else reference
    out = {"paper": [], "robust": [], "delay": {"paper": [], "robust": []},
           "delay_compensated": {"paper": [], "robust": []}}
    opts = {"paper": IOCOptions.paper(Q_hat=Q_hat), "robust": IOCOptions.robust(Q_hat=Q_hat)}
    for dm in mass_errors:
        cmp = cm if dm == 0 else compile_model(arm(1.0 + dm))
        for key, o in opts.items():
            r = arm_loop_jacobian(cm, cmp, o, ref, t)
            out[key].append({"mass_error": dm, "radius": r.radius})
            if dm in (0.0, -0.2):
                rd = arm_loop_jacobian(cm, cmp, o, ref, t, delay=1)
                out["delay"][key].append({"mass_error": dm, "radius": rd.radius})
                rc = arm_loop_jacobian(cm, cmp, o, ref, t, delay=1, compensated=True)
                out["delay_compensated"][key].append({"mass_error": dm, "radius": rc.radius})
    return out
