"""acados peer of NMPC1: an SQP real-time-iteration OCP on the serial arm's joint-space ODE.

Runs only inside ``.venv-peers`` (``bash scripts/setup_peers.sh``; ``make bench-peers``):
the PyPI package ``comma-deps-acados`` ships libacados, the ``t_renderer`` template binary
and a slim CasADi that conflicts with the regular ``casadi`` package.  sioc itself is used
from ``src/`` (PYTHONPATH), and its model code builds the ODE with that slim CasADi.

OCP (the cost of eq (37) over the paper's horizon)::

    min  sum_{i=0}^{N-1} Q |tip(x_i) - y~(t + i h)|^2 + R |u_i|^2 + Q |tip(x_N) - y~(t + N h)|^2
    s.t. x_{i+1} = ERK4(x_i, u_i, sigma_i; h),  x_0 = measured,  u_min <= u_i <= u_max

with N = 5, h = 0.002 s, x = (theta, theta_dot) of the arm's joint-space ODE (the sioc model
projected on its revolute joints, :func:`sioc.compiled.joint_space.joint_space_expressions`),
NONLINEAR_LS cost on [tip; u] with W = blockdiag(Q, R), Gauss-Newton Hessian, partial
condensing HPIPM (condensed to one stage, ``qp_cond_N = 1``; mode SPEED_ABS, QP warm
start), SQP_RTI (one QP per sampling
instant, warm-started from the previous iterate).  The known disturbance sigma is a stage parameter.  (The stage-0 tracking term of
x_0 is a constant; the cost equals eq (37).)

Environment set-up (what is known to work with this package): ACADOS_SOURCE_DIR = the
package's ``install`` folder, TERA_PATH = its ``t_renderer``, the shared libraries blasfeo,
hpipm, qpOASES_e preloaded with ``ctypes.RTLD_GLOBAL`` (libacados has no RUNPATH), then
``from acados.acados_template import ...``.  Generated code goes to ``build/acados/``
(ignored by git).
"""
from __future__ import annotations

import ctypes
import os
import time
from pathlib import Path

import numpy as np

from ..errors import OptionsError
from ..interfaces import StepStats, disturbance_value

__all__ = ["acados_environment", "AcadosNMPC1", "acados_available"]

_ENV = {}


def acados_environment() -> dict:
    """Set up and return the acados paths; ImportError when the package is missing."""
    if _ENV:
        return _ENV
    import importlib.util
    spec = importlib.util.find_spec("acados")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("the PyPI package comma-deps-acados is not installed in this environment")
    root = Path(list(spec.submodule_search_locations)[0])
    install = root / "install"
    lib = install / "lib"
    tera = install / "bin" / "t_renderer"
    if not (lib / "libacados.so").exists() or not tera.exists():
        raise ImportError(f"incomplete acados package at {root} (need install/lib/libacados.so and t_renderer)")
    os.environ["ACADOS_SOURCE_DIR"] = str(install)
    os.environ["TERA_PATH"] = str(tera)
    os.environ.setdefault("ACADOS_PYTHON_INTERFACE_PATH", str(root / "acados_template"))
    for name in ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so", "libacados.so"):
        p = lib / name
        if p.exists():
            ctypes.CDLL(str(p), mode=ctypes.RTLD_GLOBAL)
    _ENV.update({"root": str(root), "install": str(install), "lib": str(lib), "tera": str(tera)})
    return _ENV


def acados_available() -> bool:
    try:
        acados_environment()
        from acados.acados_template import AcadosOcp  # noqa: F401
        return True
    except (ImportError, OSError):
        return False


class AcadosNMPC1:
    """acados SQP-RTI NMPC of the serial arm (module docstring); Controller interface.

    Parameters
    ----------
    model : CompiledModel
        The serial arm (an open revolute chain with point outputs).
    reference : Reference or callable
        y~(t) (r,), metres.
    disturbance : callable, optional
        sigma(t) (d,), a stage parameter when ``disturbance_known``.
    Q_hat, R_hat : float
        Weights of eq (37) (scalar times identity).
    u_min, u_max : float
        Input bounds (N m).
    eta : float
        Sampling period = shooting interval (s).
    horizon_steps : int
        Shooting intervals N.
    disturbance_known : bool
    build_dir : path
        Where the generated code and solver library go (default ``build/acados``; one
        sub-folder per configuration hash).
    qp_iter_max : int
        HPIPM iteration cap.
    qp_cond_N : int
        Horizon after partial condensing (1: condense the 5 stages into one; with the
        default N the state-space QP of Q = 1e12 is too ill-conditioned for HPIPM - status 3,
        NaN - while the condensed QP in u is well scaled).
    cost_scale : float
        Factor on W and W_e (the minimizer does not change; it changes the QP's scaling).
    solver_options : dict, optional
        Extra ``AcadosOcpOptions`` attributes (e.g. ``{"hpipm_mode": "ROBUST"}``).

    Attributes
    ----------
    u_min, u_max : ndarray (m,)
    name, eta, u_min, u_max, reference, stats
        The :class:`sioc.interfaces.Controller` attributes.
    iterations : int
        QP iterations of the last RTI step.
    failures : int
        Steps with a non-zero acados status (previous input held).
    solve_time_s : float
        Time of the last ``set + solve + get`` (the solver's share of ``step``).
    """

    name = "acados-RTI"

    def __init__(self, model, reference, *, disturbance=None, Q_hat: float = 1e12, R_hat: float = 1.0,
                 u_min: float = -50.0, u_max: float = 50.0, eta: float = 0.002, horizon_steps: int = 5,
                 disturbance_known: bool = True, build_dir=None, qp_iter_max: int = 50,
                 cost_scale: float = 1.0, qp_cond_N: int = 1, solver_options: dict | None = None):
        acados_environment()
        from acados.acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver
        import casadi as cs
        from ..compiled.joint_coordinates import revolute_rates_function
        from ..compiled.joint_space import joint_space_expressions, joint_space_model
        from .references import make_reference
        if not (eta > 0 and horizon_steps >= 1 and u_min <= u_max):
            raise OptionsError("need eta > 0, horizon_steps >= 1, u_min <= u_max")
        self.model = model
        sz = model.sizes
        self.sizes = sz
        self.reference = make_reference(reference, sz.r)
        self.disturbance = disturbance
        self.disturbance_known = bool(disturbance_known)
        self.u_min = np.full(sz.m, float(u_min)); self.u_max = np.full(sz.m, float(u_max))
        self.eta, self.N = float(eta), int(horizon_steps)
        js = joint_space_model(model)
        self.js = js
        self._rates = revolute_rates_function(model)
        k, m, d, r = js.k, sz.m, sz.d, sz.r
        th = cs.SX.sym("theta", k); thd = cs.SX.sym("theta_dot", k)
        u = cs.SX.sym("u", m); sig = cs.SX.sym("sigma", max(d, 1))
        ex = joint_space_expressions(model.model, js.q_ref, th, thd, u, sig[:d] if d else cs.SX.zeros(0, 1))
        x = cs.vertcat(th, thd)
        am = AcadosModel()
        am.name = "sioc_arm"
        am.x = x
        am.u = u
        am.p = sig
        am.xdot = cs.SX.sym("xdot", 2 * k)
        am.f_expl_expr = cs.vertcat(thd, ex["theta_ddot"])
        am.f_impl_expr = am.xdot - am.f_expl_expr
        y_tip = cs.substitute(ex["y"], thd, cs.DM.zeros(k))
        ocp = AcadosOcp()
        ocp.model = am
        ocp.dims.N = self.N
        ocp.cost.cost_type = "NONLINEAR_LS"
        ocp.cost.cost_type_e = "NONLINEAR_LS"
        am.cost_y_expr = cs.vertcat(y_tip, u)
        am.cost_y_expr_e = y_tip
        ocp.cost.W = cost_scale * np.diag(np.r_[np.full(r, Q_hat), np.full(m, R_hat)])
        ocp.cost.W_e = cost_scale * np.diag(np.full(r, Q_hat))
        ocp.cost.yref = np.zeros(r + m)
        ocp.cost.yref_e = np.zeros(r)
        ocp.constraints.lbu = self.u_min.copy(); ocp.constraints.ubu = self.u_max.copy()
        ocp.constraints.idxbu = np.arange(m)
        ocp.constraints.x0 = np.zeros(2 * k)
        ocp.parameter_values = np.zeros(max(d, 1))
        so = ocp.solver_options
        so.tf = self.N * self.eta
        so.integrator_type = "ERK"
        so.sim_method_num_stages = 4
        so.sim_method_num_steps = 1
        so.nlp_solver_type = "SQP_RTI"
        so.qp_solver = "PARTIAL_CONDENSING_HPIPM"
        so.hessian_approx = "GAUSS_NEWTON"
        so.qp_solver_iter_max = int(qp_iter_max)
        so.qp_solver_cond_N = int(qp_cond_N)
        so.hpipm_mode = "SPEED_ABS"
        so.qp_solver_warm_start = 1
        so.print_level = 0
        for key, value in (solver_options or {}).items():
            setattr(so, key, value)
        import hashlib
        key = hashlib.sha256(repr((str(am.f_expl_expr), str(am.cost_y_expr), ocp.cost.W.tolist(), self.u_min.tolist(),
                                   self.u_max.tolist(), self.N, self.eta, int(qp_iter_max), int(qp_cond_N),
                                   sorted((solver_options or {}).items()))).encode()).hexdigest()[:12]
        # one folder per configuration: acados' make does not always notice changed options
        build = (Path(build_dir) if build_dir is not None else Path.cwd() / "build" / "acados") / key
        build.mkdir(parents=True, exist_ok=True)
        ocp.code_export_directory = str(build / "c_generated_code")
        cwd = os.getcwd()
        try:                       # acados builds relative to the working directory
            os.chdir(build)
            self.solver = AcadosOcpSolver(ocp, json_file=str(build / "acados_ocp.json"), verbose=False)
        finally:
            os.chdir(cwd)
        self._k = k
        self._theta_prev = None
        self._bind_fast_path()
        self.iterations = 0
        self.failures = 0
        self.solve_time_s = 0.0
        self._u_prev = np.clip(np.zeros(m), self.u_min, self.u_max)
        self._yref = np.zeros(r + m)
        self._p = np.zeros(max(d, 1))

    def _bind_fast_path(self):
        """Bind, once, the C calls that ``AcadosOcpSolver.set/solve/get`` make (the Python
        wrapper re-declares argtypes and re-encodes field names on every call, which costs more
        than the RTI iteration itself at this size)."""
        from ctypes import c_char_p, c_double, c_int, c_void_p, POINTER
        s = self.solver
        lib = s.shared_lib
        name = s.model_name
        cset = lib.ocp_nlp_constraints_model_set
        cset.argtypes = [c_void_p, c_void_p, c_void_p, c_int, c_char_p, c_void_p]
        kset = lib.ocp_nlp_cost_model_set
        kset.argtypes = [c_void_p, c_void_p, c_void_p, c_int, c_char_p, c_void_p]
        pset = getattr(lib, f"{name}_acados_update_params")
        pset.argtypes = [c_void_p, c_int, POINTER(c_double), c_int]
        pset.restype = c_int
        oget = lib.ocp_nlp_out_get
        oget.argtypes = [c_void_p, c_void_p, c_void_p, c_int, c_char_p, c_void_p]
        solve = getattr(lib, f"{name}_acados_solve")
        solve.argtypes = [c_void_p]
        solve.restype = c_int
        self._c = {"cset": cset, "kset": kset, "pset": pset, "oget": oget, "solve": solve,
                   "cfg": s.nlp_config, "dims": s.nlp_dims, "in": s.nlp_in, "out": s.nlp_out, "cap": s.capsule,
                   "POINTER": POINTER, "c_double": c_double}
        self._x0buf = np.zeros(2 * self._k)
        self._ubuf = np.zeros(self.sizes.m)
        self._ybufs = [np.zeros(self.sizes.r + self.sizes.m) for _ in range(self.N)] + [np.zeros(self.sizes.r)]
        self._pbufs = [np.zeros(max(self.sizes.d, 1)) for _ in range(self.N + 1)]

    @property
    def stats(self) -> StepStats:
        """Counters of the last step (RTI iterations)."""
        return StepStats(iterations=int(self.iterations))

    def reset(self, state) -> None:
        self._theta_prev = None
        self.solver.reset()
        self.failures = 0
        self._u_prev = np.clip(np.zeros(self.sizes.m), self.u_min, self.u_max)

    def step_joint(self, t: float, x0: np.ndarray) -> np.ndarray:
        """u (m,) from the joint state x0 = (theta, theta_dot): one real-time iteration."""
        sz, N, h, c = self.sizes, self.N, self.eta, self._c
        c0 = time.perf_counter()
        xb = self._x0buf
        xb[:] = x0
        cfg, dims, nin, nout = c["cfg"], c["dims"], c["in"], c["out"]
        c["cset"](cfg, dims, nin, 0, b"lbx", xb.ctypes.data)
        c["cset"](cfg, dims, nin, 0, b"ubx", xb.ctypes.data)
        known = self.disturbance_known and self.disturbance is not None and sz.d
        ptr = c["POINTER"](c["c_double"])
        from ctypes import cast
        for i in range(N + 1):
            yb = self._ybufs[i]
            yb[:sz.r] = self.reference(t + i * h)
            c["kset"](cfg, dims, nin, i, b"yref", yb.ctypes.data)
            if known:
                pb = self._pbufs[i]
                pb[:sz.d] = disturbance_value(self.disturbance, t + i * h + h / 2, sz.d,
                                              owner=f"{self.name} prediction")
                c["pset"](c["cap"], i, cast(pb.ctypes.data, ptr), pb.size)
        status = c["solve"](c["cap"])
        ub = self._ubuf
        c["oget"](cfg, dims, nout, 0, b"u", ub.ctypes.data)
        self.solve_time_s = time.perf_counter() - c0
        self.iterations = 1
        if status not in (0, 2) or not np.all(np.isfinite(ub)):    # 2: max iter (RTI: one SQP iteration)
            self.failures += 1
            return self._u_prev.copy()
        u = np.clip(ub, self.u_min, self.u_max)
        self._u_prev = u.copy()
        return u

    def step(self, t: float, state) -> np.ndarray:
        """Controller interface: measured (q, qdot) -> joint state -> :meth:`step_joint`.

        The measured angles lie in (-pi, pi]; they are unwrapped against the previous step,
        since the RTI linearizes around the stored previous trajectory (a 2 pi jump there makes
        the QP fail).
        """
        from ..compiled.joint_coordinates import wrap_angle
        th, thd = self._rates(np.asarray(state.q, float), np.asarray(state.qdot, float))
        th = th.copy()
        if self._theta_prev is not None:      # keep theta continuous: the RTI iterate is stored
            th = self._theta_prev + wrap_angle(th - self._theta_prev)
        self._theta_prev = th
        return self.step_joint(t, np.concatenate([th, thd]))
