"""An independent, finer plant for open revolute chains (the serial arm): SciPy ``solve_ivp``
on the joint-space ODE.

The ODE is derived from the sioc model itself - the explicit embedding q(theta) of the
revolute tree and the Lagrangian projected onto joint coordinates
(:class:`sioc.compiled.joint_space.JointSpaceModel`) - so the plant shares no code path with
the symplectic DAE step (and needs no Pinocchio).  The input u is held constant over each
sampling period (zero-order hold); the disturbance sigma(t) is evaluated continuously inside
the period.  States are reported in DAE coordinates (q, qdot, p = M(q) qdot) so every
controller runs on it unchanged.
"""
from __future__ import annotations

from typing import Literal

import numpy as np

from ..compiled.functions import CompiledModel
from ..compiled.initial_state import InitialState, check_vector, consistent_initial_state
from ..compiled.joint_space import joint_space_model
from ..errors import ConvergenceError, OptionsError
from ..interfaces import PlantState, StepStats, disturbance_value

__all__ = ["JointSpacePlant"]


class JointSpacePlant:
    """Plant integrating the joint-space ODE with ``scipy.integrate.solve_ivp``
    (a :class:`sioc.interfaces.Plant`).

    Parameters
    ----------
    model : CompiledModel
        An open chain of revolute joints (ModelError otherwise).
    eta : float
        Sampling period (s); u is held over each period.
    disturbance : callable, optional
        True disturbance sigma(t) (d,) acting on the plant (N m).
    initial_state : InitialState, optional
        Default: the model's q0 at rest, projected.
    rtol, atol : float
        Tolerances of ``solve_ivp``.
    method : {"DOP853", "RK45", "Radau"}
        Integration method of ``solve_ivp``.

    Attributes
    ----------
    model, eta, initial
        As for :class:`sioc.plants.InternalPlant`.
    x : ndarray (2k,)
        Current joint state (theta, theta_dot), theta unwrapped (rad, rad/s).
    nfev : int
        Right-hand-side evaluations of the last period.
    phi_max : float
        max |Phi(q)| of the last reported q (round-off: the embedding satisfies Phi = 0).
    stats : StepStats
        ``iterations`` = right-hand-side evaluations of the last period.
    """

    name = "joint_space"

    def __init__(self, model: CompiledModel, *, eta: float = 0.002, disturbance=None,
                 initial_state: InitialState | None = None, rtol: float = 1e-10, atol: float = 1e-12,
                 method: Literal["DOP853", "RK45", "Radau"] = "DOP853"):
        if not (np.isfinite(eta) and eta > 0):
            raise OptionsError(f"eta must be a positive sampling period in seconds, got {eta!r}")
        if method not in ("DOP853", "RK45", "Radau"):
            raise OptionsError(f"method must be 'DOP853', 'RK45' or 'Radau', got {method!r}")
        if not (0 < rtol < 1e-3 and atol > 0):
            raise OptionsError(f"need 0 < rtol < 1e-3 and atol > 0, got rtol={rtol!r}, atol={atol!r}")
        self.model = model
        self.js = joint_space_model(model)
        self.eta = float(eta)
        self.disturbance = disturbance
        self.rtol, self.atol, self.method = float(rtol), float(atol), method
        self.initial = initial_state if initial_state is not None else consistent_initial_state(model)
        self._rhs = self.js.compiled("rhs")
        self._jac = self.js.compiled("rhs_jacobian")
        sz = model.sizes
        self._m, self._d = sz.m, sz.d
        self._zero_sigma = np.zeros(sz.d)
        self.phi_max = 0.0
        self.nfev = 0
        self.k = 0

    @property
    def stats(self) -> StepStats:
        """Counters of the last period (iterations = solve_ivp right-hand-side evaluations)."""
        return StepStats(iterations=self.nfev)

    def _state(self) -> PlantState:
        q, qd = self.js.dae_from_state(self.x)
        self.phi_max = float(np.abs(np.array(self.model.constraints(q, self.t))).max())
        p = np.array(self.model.mass_matrix(q)) @ qd
        return PlantState(self.t, q, qd, p)

    def reset(self) -> PlantState:
        st = self.initial
        self.t = float(st.t)
        self.x = self.js.state_from_dae(st.q, st.qdot)
        self.k = 0
        return self._state()

    def advance(self, u) -> PlantState:
        """Integrate over [t, t + eta] with u held; returns the state at t + eta.

        Raises
        ------
        ConvergenceError
            If ``solve_ivp`` fails.
        RunInputError
            If the disturbance returns a scalar, another shape or non-finite values.
        """
        from scipy.integrate import solve_ivp
        u = check_vector(u, self._m, "u")
        rhs, zero = self._rhs, self._zero_sigma
        if self.disturbance is not None and self._d:
            raw, d, k = self.disturbance, self._d, self.k
            dist = lambda t: disturbance_value(raw, t, d, owner="JointSpacePlant", step=k)
            fun = lambda t, x: rhs(x, u, dist(t))[0].copy()
            jac = lambda t, x: self._jac(x, u, dist(t))[0].copy()
        else:
            fun = lambda t, x: rhs(x, u, zero)[0].copy()
            jac = lambda t, x: self._jac(x, u, zero)[0].copy()
        kw = {"jac": jac} if self.method == "Radau" else {}
        t1 = self.t + self.eta
        sol = solve_ivp(fun, (self.t, t1), self.x, method=self.method, rtol=self.rtol, atol=self.atol, **kw)
        if not sol.success or not np.all(np.isfinite(sol.y[:, -1])):
            raise ConvergenceError(f"joint-space plant: solve_ivp failed on [{self.t:.6g}, {t1:.6g}] s: "
                                   f"{sol.message}", step=self.k, time=t1)
        self.nfev = int(sol.nfev)
        self.x = sol.y[:, -1].copy()
        self.t = t1
        self.k += 1
        return self._state()
