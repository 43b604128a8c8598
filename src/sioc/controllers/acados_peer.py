"""acados peers of the NMPC baselines: SQP real-time-iteration OCPs solved by acados.

Runs only inside ``.venv-peers`` (``bash scripts/setup_peers.sh``; ``make bench-peers``):
the PyPI package ``comma-deps-acados`` ships libacados, the ``t_renderer`` template binary
and a slim CasADi that conflicts with the regular ``casadi`` package.  sioc itself is used
from ``src/`` (PYTHONPATH), and its model code builds the dynamics with that slim CasADi.

OCP (the cost of eq (37) over the paper's horizon), for both peers::

    min  sum_{i=0}^{N-1} |y(x_i) - y~(t + i h)|^2_Q + |u_i|^2_R + |y(x_N) - y~(t + N h)|^2_Q
    s.t. x_{i+1} = Phi_h(x_i, u_i, p_i),  x_0 = measured,  u_min <= u_i <= u_max

with N = 5, h = eta = 0.002 s; NONLINEAR_LS cost on [y; u] with W = blockdiag(Q, R),
Gauss-Newton Hessian, SQP_RTI (one QP per sampling instant, linearized at the previous
iterate).  (The stage-0 tracking term of x_0 is a constant; the cost equals eq (37).)

:class:`AcadosNMPC1` (peer of NMPC1, serial arm)
    x = (theta, theta_dot) of the arm's joint-space ODE (the sioc model projected on its
    revolute joints, :func:`sioc.compiled.joint_space.joint_space_expressions`), explicit
    RK4 (one step per interval); the known disturbance sigma(t + i h + h/2) is the stage
    parameter.  QP: partial condensing HPIPM (condensed to one stage, ``qp_cond_N = 1``;
    mode SPEED_ABS, QP warm start).
:class:`AcadosNMPC2` (peer of NMPC2, any sioc model, e.g. the delta robot)
    The index-1 DAE of NMPC2 (:func:`sioc.compiled.index1.index1_residuals`, the same
    residuals NMPC2 discretizes): x = (q, v) (2n), algebraic z = lambda (s), the implicit
    model ``f_impl = [qdot - v; r_dyn(q, v, vdot, lambda, u, sigma, t); r_con(q, v, vdot, t)]``
    with Baumgarte alpha, integrated by acados' IRK with one Gauss-Radau IIA stage (= backward
    Euler, NMPC2's BDF1: v_{i+1} = (q_{i+1} - q_i)/h, (v_{i+1} - v_i)/h = a_{i+1}, the
    dynamics at t_{i+1}).  Stage parameters p_i = (sigma, fext, t) at t + (i + 1) h (set
    only when the model reads them).  QP: condensed onto the inputs (x0 eliminated) and
    solved by qpOASES (see ``qp_solver`` for why not HPIPM here).

Environment set-up (what is known to work with this package): ACADOS_SOURCE_DIR = the
package's ``install`` folder, TERA_PATH = its ``t_renderer``, the shared libraries blasfeo,
hpipm, qpOASES_e preloaded with ``ctypes.RTLD_GLOBAL`` (libacados has no RUNPATH), then
``from acados.acados_template import ...``.  Generated code goes to ``build/acados/<hash>``
(ignored by git; one folder per configuration, reused when its solver library exists).
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import re
import time
from pathlib import Path

import numpy as np

from ..errors import MeasurementError, OptionsError
from ..interfaces import StepStats, disturbance_value

__all__ = ["acados_environment", "AcadosNMPC1", "AcadosNMPC2", "acados_available", "index1_acados_model"]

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


#: QP solvers of acados that this package ships
_QP_SOLVERS = ("PARTIAL_CONDENSING_HPIPM", "FULL_CONDENSING_HPIPM", "FULL_CONDENSING_QPOASES")


class _AcadosRTI:
    """What both peers share: validation, the OCP (cost, bounds, solver options), the build,
    the once-bound C calls of ``set/solve/get`` and one real-time iteration from x0.

    A subclass calls :meth:`_common`, builds its AcadosModel and passes it with the output
    expressions and the integrator options to :meth:`_create_solver`, and implements
    :meth:`_stage_parameters`, ``reset`` and ``step`` (measured state -> x0 -> :meth:`_rti`).
    """

    name = "acados-RTI"

    def _common(self, model, reference, disturbance, disturbance_known, Q_hat, R_hat, u_min, u_max,
                eta, horizon_steps):
        from ..compiled.functions import CompiledModel
        from .base import as_bounds, as_weight_matrix
        from .references import make_reference
        acados_environment()
        if not isinstance(model, CompiledModel):
            raise OptionsError(f"{type(self).__name__} needs a CompiledModel, got {type(model).__name__}")
        sz = model.sizes
        if sz.m == 0 or sz.r == 0:
            raise OptionsError(f"model {model.model.name!r} needs inputs and outputs (m={sz.m}, r={sz.r})")
        if not (np.isfinite(eta) and eta > 0):
            raise OptionsError(f"eta must be a positive sampling period in seconds, got {eta!r}")
        if isinstance(horizon_steps, bool) or not isinstance(horizon_steps, (int, np.integer)) or horizon_steps < 1:
            raise OptionsError(f"horizon_steps must be an integer >= 1, got {horizon_steps!r}")
        self.model = model
        self.sizes = sz
        self.reference = make_reference(reference, sz.r)
        self.disturbance = disturbance
        self.disturbance_known = bool(disturbance_known)
        self.u_min = as_bounds(u_min, sz.m, "u_min")
        self.u_max = as_bounds(u_max, sz.m, "u_max")
        if np.any(self.u_min > self.u_max) or not (np.all(np.isfinite(self.u_min)) and np.all(np.isfinite(self.u_max))):
            raise OptionsError(f"need finite u_min <= u_max, got {self.u_min.tolist()}, {self.u_max.tolist()}")
        self.Q = as_weight_matrix(Q_hat, sz.r, "Q_hat")
        self.R = as_weight_matrix(R_hat, sz.m, "R_hat")
        if np.linalg.eigvalsh((self.R + self.R.T) / 2).min() <= 0:
            raise OptionsError("R_hat must be positive definite")
        self.eta, self.N = float(eta), int(horizon_steps)
        self.iterations = 0
        self.failures = 0
        self.last_status = 0
        self.solve_time_s = 0.0
        self.solve_cpu_s = 0.0
        self._u_prev = np.clip(np.zeros(sz.m), self.u_min, self.u_max)

    def _create_solver(self, am, y_expr, y_expr_e, nx: int, np_: int, integrator: dict, *, build_dir,
                       qp_iter_max: int, qp_cond_N: int, cost_scale: float, solver_options: dict | None,
                       key_extra=()):
        """Build (or reuse) the acados solver of the OCP in the module docstring."""
        from acados.acados_template import AcadosOcp, AcadosOcpSolver
        import casadi as cs
        sz = self.sizes
        r, m = sz.r, sz.m
        am.cost_y_expr = cs.vertcat(y_expr, am.u)
        am.cost_y_expr_e = y_expr_e
        ocp = AcadosOcp()
        ocp.model = am
        ocp.dims.N = self.N
        ocp.cost.cost_type = "NONLINEAR_LS"
        ocp.cost.cost_type_e = "NONLINEAR_LS"
        W = np.zeros((r + m, r + m)); W[:r, :r] = self.Q; W[r:, r:] = self.R
        ocp.cost.W = cost_scale * W
        ocp.cost.W_e = cost_scale * self.Q
        ocp.cost.yref = np.zeros(r + m)
        ocp.cost.yref_e = np.zeros(r)
        ocp.constraints.lbu = self.u_min.copy(); ocp.constraints.ubu = self.u_max.copy()
        ocp.constraints.idxbu = np.arange(m)
        ocp.constraints.x0 = np.zeros(nx)
        ocp.parameter_values = np.zeros(np_)
        so = ocp.solver_options
        so.tf = self.N * self.eta
        so.nlp_solver_type = "SQP_RTI"
        so.qp_solver = "PARTIAL_CONDENSING_HPIPM"
        so.hessian_approx = "GAUSS_NEWTON"
        so.qp_solver_iter_max = int(qp_iter_max)
        so.qp_solver_cond_N = int(qp_cond_N)
        so.hpipm_mode = "SPEED_ABS"
        so.qp_solver_warm_start = 1
        so.print_level = 0
        for key, value in integrator.items():
            setattr(so, key, value)
        for key, value in (solver_options or {}).items():
            setattr(so, key, value)
        fp = hashlib.sha256((str(am.f_impl_expr) + "|" + str(am.f_expl_expr)).encode()).hexdigest()
        key = hashlib.sha256(repr((am.name, fp, str(am.cost_y_expr), ocp.cost.W.tolist(), self.u_min.tolist(),
                                   self.u_max.tolist(), self.N, self.eta, int(qp_iter_max), int(qp_cond_N),
                                   sorted(integrator.items()), sorted((solver_options or {}).items()),
                                   tuple(key_extra))).encode()).hexdigest()[:12]
        # one folder per configuration: acados' make does not always notice changed options
        build = ((Path(build_dir) if build_dir is not None else Path.cwd() / "build" / "acados") / key).resolve()
        build.mkdir(parents=True, exist_ok=True)
        ocp.code_export_directory = str(build / "c_generated_code")
        json_file = build / "acados_ocp.json"
        lib = build / "c_generated_code" / f"libacados_ocp_solver_{am.name}.so"
        cwd = os.getcwd()
        t0 = time.perf_counter()
        import fcntl
        with open(build / ".lock", "w") as lock:     # one builder per folder (parallel test workers)
            fcntl.flock(lock, fcntl.LOCK_EX)
            reuse = json_file.exists() and lib.exists()
            try:                       # acados builds relative to the working directory
                os.chdir(build)
                self.solver = AcadosOcpSolver(ocp, json_file=str(json_file), verbose=False,
                                              generate=not reuse, build=not reuse)
            finally:
                os.chdir(cwd)
                fcntl.flock(lock, fcntl.LOCK_UN)
        self.build_s = time.perf_counter() - t0
        self.build_reused = bool(reuse)
        self.build_dir = build
        self._nx, self._np = nx, np_
        self._bind_fast_path()

    def _bind_fast_path(self):
        """Bind, once, the C calls that ``AcadosOcpSolver.set/solve/get`` make (the Python
        wrapper re-declares argtypes and re-encodes field names on every call, which costs more
        than the RTI iteration itself at the arm's size)."""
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
                   "cfg": s.nlp_config, "dims": s.nlp_dims, "in": s.nlp_in, "out": s.nlp_out, "cap": s.capsule}
        sz = self.sizes
        self._x0buf = np.zeros(self._nx)
        self._ubuf = np.zeros(sz.m)
        self._ybufs = [np.zeros(sz.r + sz.m) for _ in range(self.N)] + [np.zeros(sz.r)]
        self._pbufs = [np.zeros(self._np) for _ in range(self.N + 1)]
        ptr = POINTER(c_double)
        self._pptrs = [ctypes.cast(b.ctypes.data, ptr) for b in self._pbufs]

    @property
    def stats(self) -> StepStats:
        """Counters of the last step (RTI iterations)."""
        return StepStats(iterations=int(self.iterations))

    @property
    def c_time_s(self) -> float:
        """acados' own timer of the last solve (``time_tot``: the whole RTI iteration in C:
        integration and sensitivities, condensing, QP), s."""
        return float(np.ravel(self.solver.get_stats("time_tot"))[0])

    def _stage_parameters(self, t: float, i: int, buf: np.ndarray) -> bool:
        """Fill the parameters p_i of stage i for the RTI at t; False: none to set."""
        raise NotImplementedError

    def _rti(self, t: float, x0: np.ndarray) -> np.ndarray:
        """u (m,) from the state x0 (nx,): one real-time iteration (held input on a failure)."""
        sz, N, h, c = self.sizes, self.N, self.eta, self._c
        c0 = time.perf_counter()
        xb = self._x0buf
        xb[:] = x0
        cfg, dims, nin, nout = c["cfg"], c["dims"], c["in"], c["out"]
        c["cset"](cfg, dims, nin, 0, b"lbx", xb.ctypes.data)
        c["cset"](cfg, dims, nin, 0, b"ubx", xb.ctypes.data)
        for i in range(N + 1):
            yb = self._ybufs[i]
            yb[:sz.r] = self.reference(t + i * h)
            c["kset"](cfg, dims, nin, i, b"yref", yb.ctypes.data)
            pb = self._pbufs[i]
            if self._stage_parameters(t, i, pb):
                c["pset"](c["cap"], i, self._pptrs[i], pb.size)
        c1 = time.thread_time()
        status = c["solve"](c["cap"])
        self.solve_cpu_s = time.thread_time() - c1
        ub = self._ubuf
        c["oget"](cfg, dims, nout, 0, b"u", ub.ctypes.data)
        self.solve_time_s = time.perf_counter() - c0
        self.iterations = 1
        self.last_status = int(status)
        if status not in (0, 2) or not np.all(np.isfinite(ub)):    # 2: max iter (RTI: one SQP iteration)
            self.failures += 1
            return self._u_prev.copy()
        u = np.clip(ub, self.u_min, self.u_max)
        self._u_prev = u.copy()
        return u

    def _measured(self, state, n: int):
        q = np.asarray(state.q, dtype=float)
        qd = np.asarray(state.qdot, dtype=float)
        if q.shape != (n,) or qd.shape != (n,):
            raise MeasurementError(f"measured q and qdot must have shape ({n},), got {q.shape}, {qd.shape}")
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            raise MeasurementError("measured state has non-finite entries")
        return q, qd


class AcadosNMPC1(_AcadosRTI):
    """acados SQP-RTI NMPC of the serial arm (module docstring); Controller interface.

    Parameters
    ----------
    model : CompiledModel
        The serial arm (an open revolute chain with point outputs).
    reference : Reference or callable
        y~(t) (r,), metres.
    disturbance : callable, optional
        sigma(t) (d,), a stage parameter when ``disturbance_known``.
    Q_hat, R_hat : float or array
        Weights of eq (37) (scalar times identity, a diagonal or a matrix).
    u_min, u_max : float or array (m,)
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
    solve_cpu_s : float
        CPU time of the calling thread in the last acados solve call (C; unlike the wall-clock
        ``time_tot`` it does not grow when the machine is loaded).
    build_s : float
        Time to generate and compile the solver (or to load it when ``build_reused``).
    """

    name = "acados-RTI"

    def __init__(self, model, reference, *, disturbance=None, Q_hat=1e12, R_hat=1.0,
                 u_min=-50.0, u_max=50.0, eta: float = 0.002, horizon_steps: int = 5,
                 disturbance_known: bool = True, build_dir=None, qp_iter_max: int = 50,
                 cost_scale: float = 1.0, qp_cond_N: int = 1, solver_options: dict | None = None):
        self._common(model, reference, disturbance, disturbance_known, Q_hat, R_hat, u_min, u_max,
                     eta, horizon_steps)
        from acados.acados_template import AcadosModel
        import casadi as cs
        from ..compiled.joint_coordinates import revolute_rates_function
        from ..compiled.joint_space import joint_space_expressions, joint_space_model
        sz = self.sizes
        js = joint_space_model(model)
        self.js = js
        self._rates = revolute_rates_function(model)
        k, m, d = js.k, sz.m, sz.d
        th = cs.SX.sym("theta", k); thd = cs.SX.sym("theta_dot", k)
        u = cs.SX.sym("u", m); sig = cs.SX.sym("sigma", max(d, 1))
        ex = joint_space_expressions(model.model, js.q_ref, th, thd, u, sig[:d] if d else cs.SX.zeros(0, 1))
        am = AcadosModel()
        am.name = "sioc_arm"
        am.x = cs.vertcat(th, thd)
        am.u = u
        am.p = sig
        am.xdot = cs.SX.sym("xdot", 2 * k)
        am.f_expl_expr = cs.vertcat(thd, ex["theta_ddot"])
        am.f_impl_expr = am.xdot - am.f_expl_expr
        y_tip = cs.substitute(ex["y"], thd, cs.DM.zeros(k))
        self._k = k
        self._create_solver(am, y_tip, y_tip, 2 * k, max(d, 1),
                            {"integrator_type": "ERK", "sim_method_num_stages": 4, "sim_method_num_steps": 1},
                            build_dir=build_dir, qp_iter_max=qp_iter_max, qp_cond_N=qp_cond_N,
                            cost_scale=cost_scale, solver_options=solver_options)
        self._theta_prev = None
        self._known = bool(self.disturbance_known and self.disturbance is not None and d)

    def reset(self, state) -> None:
        self._theta_prev = None
        self.solver.reset()
        self.failures = 0
        self._u_prev = np.clip(np.zeros(self.sizes.m), self.u_min, self.u_max)

    def _stage_parameters(self, t, i, buf):
        if not self._known:
            return False
        d, h = self.sizes.d, self.eta
        buf[:d] = disturbance_value(self.disturbance, t + i * h + h / 2, d, owner=f"{self.name} prediction")
        return True

    def step_joint(self, t: float, x0: np.ndarray) -> np.ndarray:
        """u (m,) from the joint state x0 = (theta, theta_dot): one real-time iteration."""
        return self._rti(t, x0)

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


def index1_acados_model(cm, baumgarte: float):
    """The index-1 DAE of ``cm`` as an implicit acados model (module docstring, AcadosNMPC2).

    x = (q, v) (2n,), xdot = (qdot, vdot), z = lambda (s,), u (m,), p = (sigma (d,), fext
    (3 nf,), t) and ``f_impl = [qdot - v; r_dyn; r_con]`` of
    :func:`sioc.compiled.index1.index1_residuals` with Baumgarte alpha = ``baumgarte`` (1/s).
    Its Jacobian in (xdot, z) is [[I, 0, 0], [0, M, Phi_q^T], [0, Phi_q, 0]]: regular where
    Phi_q has full row rank, so the DAE has index 1 as acados' IRK requires.
    """
    acados_environment()
    from acados.acados_template import AcadosModel
    import casadi as cs
    from ..compiled.index1 import index1_residuals
    sz = cm.sizes
    n, s, m, d, nf = sz.n, sz.s, sz.m, sz.d, sz.nf
    q = cs.SX.sym("q", n); v = cs.SX.sym("v", n)
    qd = cs.SX.sym("q_dot", n); a = cs.SX.sym("v_dot", n)
    lam = cs.SX.sym("lam", s); u = cs.SX.sym("u", m)
    p = cs.SX.sym("p", d + 3 * nf + 1)
    r_dyn, r_con = index1_residuals(cm, q, v, a, lam, u, p[:d], p[d + 3 * nf], p[d:d + 3 * nf], float(baumgarte))
    am = AcadosModel()
    am.name = "sioc_dae_" + re.sub(r"[^0-9A-Za-z_]", "_", cm.model.name)
    am.x = cs.vertcat(q, v)
    am.xdot = cs.vertcat(qd, a)
    am.z = lam
    am.u = u
    am.p = p
    am.f_impl_expr = cs.vertcat(qd - v, r_dyn, r_con)
    return am


class AcadosNMPC2(_AcadosRTI):
    """acados SQP-RTI NMPC on the index-1 DAE of any sioc model (module docstring).

    The peer of :class:`sioc.controllers.nmpc.NMPC2` (same residuals, same backward-Euler
    discretization, same cost and bounds), solved by one SQP real-time iteration per sampling
    instant instead of IPOPT to convergence.  Controller interface.

    Parameters
    ----------
    model : CompiledModel
        Any sioc model (serial arm, delta robot...).
    reference : Reference or callable
        y~(t) (r,), metres.
    disturbance : callable, optional
        sigma(t) (d,), a stage parameter when ``disturbance_known``.
    Q_hat, R_hat : float or array
        Weights of eq (37).
    u_min, u_max : float or array (m,)
        Input bounds (N m).
    eta : float
        Sampling period = shooting interval h (s).
    horizon_steps : int
        Shooting intervals N.
    baumgarte : float
        Baumgarte parameter alpha (1/s) of the acceleration-level constraints (NMPC2's default).
    newton_iterations : int
        Newton iterations of the implicit (backward-Euler) step inside acados' IRK.
    disturbance_known : bool
    qp_solver : str
        acados QP solver.  Default ``"FULL_CONDENSING_QPOASES"``: the QP condensed onto the
        N m inputs (x0 eliminated; 15 variables on the delta) solved by an active-set method.
        On the delta with Q = 1e13, partial condensing HPIPM (the arm peer's choice) returns
        inaccurate QP solutions now and then (mode SPEED_ABS: input spikes of ~40 N m and
        tracking errors up to 1.2e-4 m, against 3e-8 m otherwise; mode ROBUST: NaN, status 3).
    build_dir, qp_iter_max, qp_cond_N, cost_scale, solver_options
        As for :class:`AcadosNMPC1` (``qp_cond_N`` matters only for partial condensing).

    Attributes
    ----------
    As :class:`AcadosNMPC1`; the state is x = (q, qdot) (2n,) as measured.
    """

    name = "acados-RTI-DAE"

    def __init__(self, model, reference, *, disturbance=None, Q_hat=1e12, R_hat=1.0,
                 u_min=-50.0, u_max=50.0, eta: float = 0.002, horizon_steps: int = 5,
                 baumgarte: float = 100.0, newton_iterations: int = 3, disturbance_known: bool = True,
                 build_dir=None, qp_solver: str = "FULL_CONDENSING_QPOASES", qp_iter_max: int = 50,
                 cost_scale: float = 1.0, qp_cond_N: int = 1, solver_options: dict | None = None):
        self._common(model, reference, disturbance, disturbance_known, Q_hat, R_hat, u_min, u_max,
                     eta, horizon_steps)
        if qp_solver not in _QP_SOLVERS:
            raise OptionsError(f"unknown qp_solver {qp_solver!r}; valid: {sorted(_QP_SOLVERS)}")
        solver_options = {"qp_solver": qp_solver, **(solver_options or {})}
        if not (np.isfinite(baumgarte) and baumgarte >= 0):
            raise OptionsError(f"baumgarte must be finite and >= 0, got {baumgarte!r}")
        if isinstance(newton_iterations, bool) or not isinstance(newton_iterations, (int, np.integer)) \
                or newton_iterations < 1:
            raise OptionsError(f"newton_iterations must be an integer >= 1, got {newton_iterations!r}")
        am = index1_acados_model(model, float(baumgarte))
        sz = self.sizes
        n, d, nf = sz.n, sz.d, sz.nf
        q = am.x[:n]
        y = model.output(q)
        self.baumgarte = float(baumgarte)
        self._create_solver(am, y, y, 2 * n, d + 3 * nf + 1,
                            {"integrator_type": "IRK", "collocation_type": "GAUSS_RADAU_IIA",
                             "sim_method_num_stages": 1, "sim_method_num_steps": 1,
                             "sim_method_newton_iter": int(newton_iterations)},
                            build_dir=build_dir, qp_iter_max=qp_iter_max, qp_cond_N=qp_cond_N,
                            cost_scale=cost_scale, solver_options=solver_options, key_extra=(n, sz.s, sz.m, d, nf))
        self._known = bool(self.disturbance_known and self.disturbance is not None and d)
        import casadi as cs
        # set p_i only when the model reads it (the delta's DAE has no sigma, fext or t)
        self._uses_p = bool(cs.depends_on(am.f_impl_expr, am.p))
        self._fresh = True
        self._xm = np.zeros(2 * n)

    def reset(self, state) -> None:
        self.solver.reset()
        self.failures = 0
        self._u_prev = np.clip(np.zeros(self.sizes.m), self.u_min, self.u_max)
        self._fresh = True

    def _stage_parameters(self, t, i, buf):
        if not self._uses_p:
            return False
        sz = self.sizes
        d, nf = sz.d, sz.nf
        ti = t + (i + 1) * self.eta              # the Radau node of interval i (backward Euler)
        if d:
            buf[:d] = (disturbance_value(self.disturbance, ti, d, owner=f"{self.name} prediction")
                       if self._known else 0.0)
        if nf:
            buf[d:d + 3 * nf] = self.model.point_force_values(ti)
        buf[d + 3 * nf] = ti
        return True

    def _initialize(self, t, q, qd):
        """First iterate after ``reset``: the measured state on every node, lambda of the
        index-1 system at it, the input at rest (clipped zero)."""
        _, lam = self.model.accelerations(q, qd, t)
        x0 = np.concatenate([q, qd])
        for i in range(self.N + 1):
            self.solver.set(i, "x", x0)
        for i in range(self.N):
            self.solver.set(i, "u", np.clip(np.zeros(self.sizes.m), self.u_min, self.u_max))
            self.solver.set(i, "z", lam)
        self._fresh = False

    def step(self, t: float, state) -> np.ndarray:
        """Controller interface: u (m,) for [t, t + eta] from the measured (q, qdot)."""
        n = self.sizes.n
        q, qd = self._measured(state, n)
        if self._fresh:
            self._initialize(t, q, qd)
        x0 = self._xm
        x0[:n] = q; x0[n:] = qd
        return self._rti(t, x0)
