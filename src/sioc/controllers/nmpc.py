"""The paper's two NMPC baselines (section V.A, refs [18] and [19]).

Both minimize the cost of eq (37) summed over the prediction horizon - 5 points of
h = eta = 0.002 s, i.e. 0.01 s - with the IOC's weights::

    J = sum_{i=1..N} (y_i - y~(t_k + i h))^T Q (y_i - y~(t_k + i h)) + u_{i-1}^T R u_{i-1}

subject to the predicted dynamics from the measured state, u_i within the bounds; the first
input u_0 is applied over [t_k, t_k + eta] (zero-order hold).  On a solver failure the
previous input is held (never an exception), and ``failures`` counts the events.

:class:`NMPC1` (ref [18])
    The joint-space ODE of an open revolute chain (the serial arm), derived from the sioc
    model by the explicit embedding q(theta) (:class:`sioc.compiled.joint_space.JointSpaceModel`),
    discretized by backward Euler: x_{i+1} = x_i + h f(x_{i+1}, u_i, sigma(t_{i+1})).  Each
    implicit step is solved inside the CasADi graph by a ``fast_newton`` rootfinder from the
    explicit-Euler predictor (at most ``newton_iterations``, abstol 1e-12); the cost and its
    gradient (reverse AD, the implicit function theorem through each step) come from one
    generated and compiled C function.  J is minimized by RPROP
    (resilient backpropagation, the iRprop- variant: per-component step sizes grown by 1.2
    while the gradient sign persists, halved and the step skipped when it flips, projected
    onto the input box) with a fixed budget of ``rprop_iterations`` gradient evaluations per
    sampling instant (default 30, initial step 0.05 N m), warm-started from the shifted previous
    solution; the RPROP loop itself is a few lines of C around the generated function, so one
    step is one ctypes call.
:class:`NMPC2` (ref [19])
    The index-1 DAE of the sioc model (acceleration-level constraints, from the compiled
    model's functions, :func:`sioc.compiled.index1.index1_residuals`, shared with the acados
    peer; works for closed chains such as the delta robot), discretized by
    backward Euler (BDF1) in the coordinates: v_i = (q_i - q_{i-1})/h, a_i = (v_i - v_{i-1})/h,
    with q_0, v_0 measured, and per stage

        M(q_i) a_i + Phi_q(q_i)^T lambda_i = Q(q_i, v_i, t_i) + A(q_i) u_{i-1} + W(q_i) sigma(t_i)
        Phi_q(q_i) a_i = gamma(q_i, v_i, t_i) - 2 alpha Phi_q(q_i) v_i - alpha^2 Phi(q_i, t_i)

    (Baumgarte stabilization of the index-1 drift with ``baumgarte`` = alpha, in 1/s).  The
    NLP in (q_1..q_N, lambda_1..lambda_N, u_0..u_{N-1}) is solved by CasADi + IPOPT with
    exact Hessians, hard bounds on u, warm start from the shifted previous primal-dual
    solution.  The paper used ACADO (BDF + real-time iterations); ACADO has no Python
    interface, so IPOPT (``casadi.nlpsol('nmpc2', 'ipopt', ...)``) is the stand-in here.

Both accept ``disturbance_known``: the prediction then includes the known sigma(t).
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from ..compiled.functions import CompiledModel
from ..compiled.cfunction import CFunction
from ..compiled.index1 import index1_residuals
from ..compiled.joint_coordinates import revolute_rates_function
from ..compiled.joint_space import joint_space_model
from ..errors import MeasurementError, OptionsError
from ..interfaces import StepStats, disturbance_value
from .base import PlantState, as_bounds, as_weight_matrix, check_bounds
from .references import Reference, make_reference

__all__ = ["NMPC1Options", "NMPC2Options", "NMPC1", "NMPC2"]

_SOLVERS: "weakref.WeakKeyDictionary[CompiledModel, dict]" = weakref.WeakKeyDictionary()


def _check_int(value, name: str, low: int, high: int = 2 ** 31 - 1) -> None:
    """OptionsError unless ``value`` is an integer (not bool, not float) in [low, high]
    (counts reach CasADi / IPOPT as C ints, hence the default upper limit)."""
    if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)):
        raise OptionsError(f"{name} must be an integer, got {value!r} ({type(value).__name__})")
    if not low <= value <= high:
        raise OptionsError(f"{name} must lie in [{low}, {high}], got {value!r}")


def _validate_common(o):
    if not (np.isfinite(o.eta) and o.eta > 0):
        raise OptionsError(f"eta must be a positive sampling period in seconds, got {o.eta!r}")
    _check_int(o.horizon_steps, "horizon_steps", 1)
    for name in ("Q_hat", "R_hat"):
        if not np.all(np.isfinite(np.asarray(getattr(o, name), float))):
            raise OptionsError(f"{name} must be finite")
    check_bounds(o.u_min, o.u_max)


def _resolve_weights(o, m, r):
    Q = as_weight_matrix(o.Q_hat, r, "Q_hat")
    R = as_weight_matrix(o.R_hat, m, "R_hat")
    if np.linalg.eigvalsh((Q + Q.T) / 2).min() < -1e-12 * max(1.0, np.abs(Q).max()):
        raise OptionsError("Q_hat must be positive semidefinite")
    if np.linalg.eigvalsh((R + R.T) / 2).min() <= 0:
        raise OptionsError("R_hat must be positive definite")
    lo = as_bounds(o.u_min, m, "u_min")
    hi = as_bounds(o.u_max, m, "u_max")
    if np.any(lo > hi):
        raise OptionsError(f"infeasible bounds: u_min > u_max at inputs {np.flatnonzero(lo > hi).tolist()}")
    return Q, R, lo, hi


@dataclass(frozen=True)
class NMPC1Options:
    """Options of :class:`NMPC1` (validated, frozen).

    Parameters
    ----------
    Q_hat, R_hat : float or array
        Output (r x r) and input (m x m) weights of eq (37).
    u_min, u_max : float or array (m,)
        Input bounds (N m).
    eta : float
        Sampling period = prediction step h (s).
    horizon_steps : int
        Prediction points N (horizon N eta).
    rprop_iterations : int
        Gradient evaluations (RPROP iterations) per sampling instant - the fixed budget.
    rprop_step_init, rprop_step_min, rprop_step_max : float
        Initial, smallest and largest RPROP step (N m).
    rprop_increase, rprop_decrease : float
        Step factors when the gradient sign persists / flips.
    newton_iterations : int
        Newton iteration cap of each backward-Euler step (CasADi ``fast_newton``, abstol 1e-12;
        from the explicit-Euler predictor it converges in 1-2).
    disturbance_known : bool
        Include the known sigma(t) in the prediction.
    """

    Q_hat: object = 1e12
    R_hat: object = 1.0
    u_min: object = -50.0
    u_max: object = 50.0
    eta: float = 0.002
    horizon_steps: int = 5
    rprop_iterations: int = 30
    rprop_step_init: float = 0.05
    rprop_step_min: float = 1e-9
    rprop_step_max: float = 20.0
    rprop_increase: float = 1.2
    rprop_decrease: float = 0.5
    newton_iterations: int = 3
    disturbance_known: bool = True

    def __post_init__(self):
        _validate_common(self)
        _check_int(self.rprop_iterations, "rprop_iterations", 0)
        _check_int(self.newton_iterations, "newton_iterations", 1)
        if not (0 < self.rprop_step_min <= self.rprop_step_init <= self.rprop_step_max):
            raise OptionsError("need 0 < rprop_step_min <= rprop_step_init <= rprop_step_max")
        if not (self.rprop_increase > 1 and 0 < self.rprop_decrease < 1):
            raise OptionsError("need rprop_increase > 1 and 0 < rprop_decrease < 1")


@dataclass(frozen=True)
class NMPC2Options:
    """Options of :class:`NMPC2` (validated, frozen).

    Parameters
    ----------
    Q_hat, R_hat, u_min, u_max, eta, horizon_steps, disturbance_known
        As for :class:`NMPC1Options`.
    baumgarte : float
        Baumgarte parameter alpha (1/s) of the acceleration-level constraints (0: none).
    max_iter : int
        IPOPT iteration cap per sampling instant (0 forces the failure path: tests).
    tol : float
        IPOPT ``tol``.
    jit : bool
        Compile the NLP functions (CasADi JIT through the system C compiler, ~20 s once per
        process and model) - about halves the step time.
    ipopt : dict or tuple of (name, value)
        Extra IPOPT options (stored as sorted pairs; ``print_level`` 0 unless overridden).
    """

    Q_hat: object = 1e12
    R_hat: object = 1.0
    u_min: object = -50.0
    u_max: object = 50.0
    eta: float = 0.002
    horizon_steps: int = 5
    baumgarte: float = 100.0
    max_iter: int = 50
    tol: float = 1e-8
    disturbance_known: bool = True
    jit: bool = False
    ipopt: tuple = ()

    def __post_init__(self):
        _validate_common(self)
        _check_int(self.max_iter, "max_iter", 0)
        if not (np.isfinite(self.baumgarte) and self.baumgarte >= 0):
            raise OptionsError(f"baumgarte must be finite and >= 0, got {self.baumgarte!r}")
        if not (0 < self.tol < 1):
            raise OptionsError(f"tol must lie in (0, 1), got {self.tol!r}")
        ip = self.ipopt
        if isinstance(ip, dict):
            ip = tuple(sorted(ip.items()))
        try:
            ip = tuple((str(k), v) for k, v in ip)
        except (TypeError, ValueError):
            raise OptionsError("ipopt must be a dict or (name, value) pairs of IPOPT options") from None
        object.__setattr__(self, "ipopt", ip)


class _NMPCBase:
    """Shared bookkeeping: reference, disturbance, bounds, failures, held input."""

    name = "NMPC"

    @property
    def eta(self) -> float:
        """Sampling period (s) = the prediction step h."""
        return float(self.options.eta)

    @property
    def stats(self) -> StepStats:
        """Counters of the last step (solver iterations)."""
        return StepStats(iterations=int(self.iterations))

    def _setup(self, model, reference, options, disturbance):
        if not isinstance(model, CompiledModel):
            raise OptionsError(f"{type(self).__name__} needs a CompiledModel")
        sz = model.sizes
        if sz.m == 0 or sz.r == 0:
            raise OptionsError(f"model {model.model.name!r} needs inputs and outputs (m={sz.m}, r={sz.r})")
        self.model = model
        self.options = options
        self.sizes = sz
        self.Q, self.R, self.u_min, self.u_max = _resolve_weights(options, sz.m, sz.r)
        self.reference: Reference = make_reference(reference, sz.r)
        self.disturbance = disturbance
        self.N = int(options.horizon_steps)
        self.h = float(options.eta)
        self.iterations = 0
        self.failures = 0
        self.failure_log: list[tuple[float, str]] = []
        self.last_status = ""
        self._u_prev = np.clip(np.zeros(sz.m), self.u_min, self.u_max)
        self.k = 0

    def _sigma(self, t):
        sz, o = self.sizes, self.options
        if sz.d == 0:
            return np.zeros(0)
        if o.disturbance_known and self.disturbance is not None:
            return disturbance_value(self.disturbance, t, sz.d, owner=f"{self.name} prediction", step=self.k)
        return np.zeros(sz.d)

    def _fail(self, t, why: str) -> np.ndarray:
        self.failures += 1
        self.last_status = why
        if len(self.failure_log) < 1000:
            self.failure_log.append((float(t), why))
        return self._u_prev.copy()

    def _check_state(self, t, state):
        n = self.sizes.n
        q = np.asarray(state.q, dtype=float)
        qd = np.asarray(state.qdot, dtype=float)
        if q.shape != (n,) or qd.shape != (n,):
            raise MeasurementError(f"measured q and qdot must have shape ({n},), got {q.shape}, {qd.shape}")
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            raise MeasurementError(f"measured state at t = {t} has non-finite entries")
        return q, qd


_RPROP_C = r"""
/* iRprop- on the box [lo, hi] around the generated cost+gradient function. */
#include <math.h>
int sioc_nmpc1_rprop(const double* x0, double* U, const double* Yr, const double* S,
                     const double* lo, const double* hi, int iters, double step0, double smin,
                     double smax, double inc, double dec, double* J_out, int* its_out,
                     long long int* iw, double* w) {
  const double* arg[SIOC_SZ_ARG]; double* res[SIOC_SZ_RES];
  double g[SIOC_NU], gp[SIOC_NU], st[SIOC_NU], xN[SIOC_NX], J = 0.0;
  int i, it;
  for (i = 0; i < SIOC_NU; ++i) { gp[i] = 0.0; st[i] = step0; }
  arg[0] = x0; arg[1] = U; arg[2] = Yr; arg[3] = S;
  res[0] = &J; res[1] = g; res[2] = xN;
  *its_out = 0;
  for (it = 1; it <= iters; ++it) {
    if (sioc_nmpc1_cost(arg, res, iw, w, 0)) return 2;
    if (!isfinite(J)) { *its_out = it; return 1; }
    for (i = 0; i < SIOC_NU; ++i) {
      double gi = g[i], prod;
      if (!isfinite(gi)) { *its_out = it; return 1; }
      prod = gi * gp[i];
      if (prod > 0) { st[i] = fmin(st[i] * inc, smax); }
      else if (prod < 0) { st[i] = fmax(st[i] * dec, smin); gi = 0.0; }
      if (gi > 0) U[i] -= st[i]; else if (gi < 0) U[i] += st[i];
      if (U[i] < lo[i]) U[i] = lo[i];
      if (U[i] > hi[i]) U[i] = hi[i];
      gp[i] = gi;
    }
    *its_out = it;
  }
  if (sioc_nmpc1_cost(arg, res, iw, w, 0)) return 2;
  *J_out = J;
  return isfinite(J) ? 0 : 1;
}
"""


class _RpropLibrary:
    """The RPROP loop in C around the generated cost+gradient function (one ctypes call per step)."""

    def __init__(self, F, nu: int):
        import casadi as cs
        from ..compiled import cbuild
        from ..compiled.binder import RpropLibrary
        cg = cs.CodeGenerator("sioc_nmpc1.c", {"with_header": False, "casadi_int": "long long int"})
        cg.add(F)
        nx = F.nnz_out(2)
        defs = (f"#define SIOC_SZ_ARG {max(1, F.sz_arg())}\n#define SIOC_SZ_RES {max(1, F.sz_res())}\n"
                f"#define SIOC_NU {nu}\n#define SIOC_NX {nx}\n")
        lib = cbuild.build_library({"sioc_nmpc1.c": cg.dump() + defs + _RPROP_C}, "sioc_nmpc1_rprop")
        if F.nnz_in(1) != nu:
            raise OptionsError(f"NMPC1: the cost function takes {F.nnz_in(1)} inputs, expected {nu}")
        self._bind = RpropLibrary(lib, F.nnz_in(0), nu, F.nnz_in(2), F.nnz_in(3), F.sz_iw(), F.sz_w())
        self._bufs = {}

    def _f(self, name, a):
        """A C-contiguous column-major float copy of ``a`` kept alive in a named buffer,
        sized as the binder declares (an empty disturbance is one zero)."""
        b = self._bufs.get(name)
        flat = np.ravel(a, order="F")
        size = self._bind.sizes[name]
        if b is None:
            b = np.zeros(size)
            self._bufs[name] = b
        if flat.size != size and not (name == "S" and flat.size == 0):
            raise OptionsError(f"NMPC1: {name} has {flat.size} entries, the cost function "
                               f"expects {size}")
        b[:flat.size] = flat
        return b

    def run(self, x0, U, Yr, S, lo, hi, o):
        """RPROP in place on U (m, N); returns (status, iterations, final cost)."""
        Ub = self._f("U", U)
        st, its, J = self._bind.run(self._f("x0", x0), Ub, self._f("Y", Yr), self._f("S", S),
                                    self._f("lo", lo), self._f("hi", hi), o.rprop_iterations,
                                    o.rprop_step_init, o.rprop_step_min, o.rprop_step_max,
                                    o.rprop_increase, o.rprop_decrease)
        U[:] = Ub.reshape(U.shape[1], U.shape[0]).T
        return st, its, J


class NMPC1(_NMPCBase):
    """Joint-space NMPC with backward Euler and RPROP (ref [18]); see the module docstring.

    Parameters
    ----------
    model : CompiledModel
        An open revolute chain (the serial arm); ModelError otherwise.
    reference : Reference, str or callable
        y~(t) (r,), metres.
    options : NMPC1Options
    disturbance : callable, optional
        sigma(t) (d,), used in the prediction when ``options.disturbance_known``.

    Attributes
    ----------
    u_min, u_max : ndarray (m,)
    iterations : int
        RPROP iterations (gradient evaluations) of the last step.
    failures : int
        Steps whose cost or gradient was not finite (previous input held).
    """

    name = "NMPC1"

    def __init__(self, model: CompiledModel, reference, options: NMPC1Options | None = None,
                 disturbance=None):
        self._setup(model, reference, options if options is not None else NMPC1Options(), disturbance)
        self.js = joint_space_model(model)
        self._rates = revolute_rates_function(model)
        self._cost = self._build()
        sz = self.sizes
        self._U = np.zeros((sz.m, self.N))
        self._yref = np.zeros((sz.r, self.N))
        self._sig = np.zeros((sz.d, self.N))
        self._lo = np.repeat(self.u_min[:, None], self.N, axis=1)
        self._hi = np.repeat(self.u_max[:, None], self.N, axis=1)

    def _build(self) -> CFunction:
        """Cost J(x0, U, Yref, Sig) and dJ/dU as one compiled function.

        Each backward-Euler step is a CasADi ``fast_newton`` rootfinder on
        z - x - h f(z, u, sigma) = 0 started at the explicit-Euler predictor; its derivatives
        follow from the implicit function theorem, so the reverse-mode gradient needs only the
        first derivatives of f and the generated C stays compact.
        """
        import casadi as cs
        js, o, sz = self.js, self.options, self.sizes
        k, m, r, d, N, h = js.k, sz.m, sz.r, sz.d, self.N, self.h
        sym = js.symbols
        ex = js.expressions
        xs = cs.vertcat(sym["theta"], sym["theta_dot"])
        us, ss = sym["u"], sym["sigma"]
        f = cs.Function("f", [xs, us, ss], [cs.cse(cs.vertcat(sym["theta_dot"], ex["theta_ddot"]))])
        z = cs.SX.sym("z", 2 * k); pz = cs.SX.sym("p", 2 * k + m + d)
        G = cs.Function("be_residual", [z, pz], [z - pz[:2 * k] - h * f(z, pz[2 * k:2 * k + m], pz[2 * k + m:])])
        be = cs.rootfinder("be_step", "fast_newton", G, {"max_iter": int(o.newton_iterations),
                                                         "abstol": 1e-12, "error_on_fail": False})
        xp = cs.SX.sym("xp", 2 * k)
        predictor = cs.Function("be_predictor", [xp, us, ss], [xp + h * f(xp, us, ss)])
        y_expr = cs.substitute(ex["y"], sym["theta_dot"], cs.DM.zeros(k))
        Qm, Rm = cs.DM(self.Q), cs.DM(self.R)
        yr = cs.SX.sym("yr", r); uu = cs.SX.sym("uu", m); xq = cs.SX.sym("xq", 2 * k)
        e = cs.substitute(y_expr, sym["theta"], xq[:k]) - yr
        stage = cs.Function("stage_cost", [xq, uu, yr], [cs.mtimes([e.T, Qm, e]) + cs.mtimes([uu.T, Rm, uu])])
        x0 = cs.MX.sym("x0", 2 * k)
        U = cs.MX.sym("U", m, N)
        Yr = cs.MX.sym("Yref", r, N)
        S = cs.MX.sym("Sig", d, N)
        x = x0
        J = 0
        for i in range(N):
            ui, si = U[:, i], S[:, i]
            x = be(predictor(x, ui, si), cs.vertcat(x, ui, si))
            J = J + stage(x, ui, Yr[:, i])
        grad = cs.gradient(J, U)
        F = cs.Function("sioc_nmpc1_cost", [x0, U, Yr, S], [J, grad, x])
        self._cost_mx = F
        self._be_residual = G
        self._rprop_c = _RpropLibrary(F, m * N)
        return CFunction(F, "sioc_nmpc1_cost", expand=False)

    def reset(self, state: PlantState) -> None:
        self._U[:] = 0.0
        self._u_prev = np.clip(np.zeros(self.sizes.m), self.u_min, self.u_max)
        self._step = None
        self.k = 0
        self.failures = 0
        self.failure_log = []

    def step(self, t: float, state: PlantState) -> np.ndarray:
        """u_{k+1} (m,) for [t, t + eta]; on a non-finite cost the previous input is held."""
        q, qd = self._check_state(t, state)
        o, N, h = self.options, self.N, self.h
        th, thd = self._rates(q, qd)
        x0 = np.concatenate([th, thd])
        for i in range(N):
            self._yref[:, i] = self.reference(t + (i + 1) * h)
            if self.sizes.d:
                self._sig[:, i] = self._sigma(t + (i + 1) * h)
        U = self._U
        if self.k > 0:                                         # shift the previous solution
            U[:, :-1] = U[:, 1:].copy()
        np.clip(U, self._lo, self._hi, out=U)
        self.k += 1
        status, its, J = self._rprop_c.run(x0, U, self._yref, self._sig, self._lo, self._hi, o)
        self.iterations = its
        if status != 0 or not np.isfinite(J):
            self._U[:] = np.repeat(self._u_prev[:, None], self.N, axis=1)
            return self._fail(t, "non-finite cost or gradient")
        self.last_cost = float(J)
        self.last_status = "ok"
        u = np.clip(U[:, 0], self.u_min, self.u_max)
        self._u_prev = u.copy()
        return u


class NMPC2(_NMPCBase):
    """Index-1 DAE NMPC with backward Euler (BDF1) and IPOPT (ref [19]); module docstring.

    Parameters
    ----------
    model : CompiledModel
        Any sioc model (serial arm, delta robot...).
    reference : Reference, str or callable
        y~(t) (r,), metres.
    options : NMPC2Options
    disturbance : callable, optional
        sigma(t) (d,), used in the prediction when ``options.disturbance_known``.

    Attributes
    ----------
    u_min, u_max : ndarray (m,)
    iterations : int
        IPOPT iterations of the last step.
    failures : int
        Steps where IPOPT did not report success (previous input held).
    last_status : str
        IPOPT return status of the last step.
    """

    name = "NMPC2"

    def __init__(self, model: CompiledModel, reference, options: NMPC2Options | None = None,
                 disturbance=None):
        self._setup(model, reference, options if options is not None else NMPC2Options(), disturbance)
        self._build()

    def _build(self):
        import casadi as cs
        cm, o, sz = self.model, self.options, self.sizes
        n, s, m, r, d, N, h = sz.n, sz.s, sz.m, sz.r, sz.d, self.N, self.h
        alpha = float(o.baumgarte)
        nf = sz.nf
        q0 = cs.SX.sym("q0", n); v0 = cs.SX.sym("v0", n); t0 = cs.SX.sym("t0")
        Yr = cs.SX.sym("Yref", r, N); S = cs.SX.sym("Sig", d, N); Fx = cs.SX.sym("fext", 3 * nf, N)
        Qv = cs.SX.sym("q", n, N); L = cs.SX.sym("lam", s, N); U = cs.SX.sym("u", m, N)
        Qm, Rm = cs.DM(self.Q), cs.DM(self.R)
        g, J = [], 0
        q_prev, v_prev = q0, v0
        for i in range(N):
            qi, li, ui = Qv[:, i], L[:, i], U[:, i]
            ti = t0 + (i + 1) * h
            vi = (qi - q_prev) / h
            ai = (vi - v_prev) / h
            r_dyn, r_con = index1_residuals(cm, qi, vi, ai, li, ui, S[:, i], ti, Fx[:, i], alpha)
            g.append(r_dyn)
            g.append(r_con)
            e = cm.output(qi) - Yr[:, i]
            J = J + cs.mtimes([e.T, Qm, e]) + cs.mtimes([ui.T, Rm, ui])
            q_prev, v_prev = qi, vi
        w = cs.vertcat(cs.vec(Qv), cs.vec(L), cs.vec(U))
        p = cs.vertcat(q0, v0, t0, cs.vec(Yr), cs.vec(S), cs.vec(Fx))
        nlp = {"x": w, "p": p, "f": J, "g": cs.vertcat(*g)}
        ip = {"print_level": 0, "sb": "yes", "max_iter": int(o.max_iter), "tol": o.tol,
              "acceptable_tol": 1e-6, "acceptable_iter": 3, "warm_start_init_point": "yes",
              "warm_start_bound_push": 1e-9, "warm_start_mult_bound_push": 1e-9, "mu_init": 1e-6,
              "mu_strategy": "monotone"}
        ip.update(dict(o.ipopt))
        nlp_opts = {"ipopt": ip, "print_time": False, "error_on_fail": False}
        if o.jit:
            nlp_opts.update({"jit": True, "compiler": "shell",
                             "jit_options": {"flags": ["-O1"], "verbose": False}})
        key = (self.Q.tobytes(), self.R.tobytes(), N, h, alpha, o.jit, repr(sorted(ip.items())))
        cache = _SOLVERS.setdefault(cm, {})
        if key not in cache:     # the NLP depends on the data only through p: share the solver
            cache[key] = cs.nlpsol("nmpc2", "ipopt", nlp, nlp_opts)
        self.solver = cache[key]
        self._nq, self._nl, self._nu = n * N, s * N, m * N
        self._nw = w.numel()
        self._ng = sum(gg.numel() for gg in g)
        lbx = np.full(self._nw, -np.inf); ubx = np.full(self._nw, np.inf)
        lbx[-self._nu:] = np.tile(self.u_min, N); ubx[-self._nu:] = np.tile(self.u_max, N)
        self._lbx, self._ubx = lbx, ubx
        self._zg = np.zeros(self._ng)
        self._w = None

    def reset(self, state: PlantState) -> None:
        self._w = None
        self._lam_x = np.zeros(self._nw)
        self._lam_g = np.zeros(self._ng)
        self._u_prev = np.clip(np.zeros(self.sizes.m), self.u_min, self.u_max)
        self.k = 0
        self.failures = 0
        self.failure_log = []

    def _initial_guess(self, q, qd, t):
        sz, N = self.sizes, self.N
        _, lam = self.model.accelerations(q, qd, t)
        Qg = np.stack([q + (i + 1) * self.h * qd for i in range(N)], axis=1)
        Lg = np.repeat(lam[:, None], N, axis=1)
        Ug = np.repeat(np.clip(np.zeros(sz.m), self.u_min, self.u_max)[:, None], N, axis=1)
        return np.concatenate([Qg.ravel(order="F"), Lg.ravel(order="F"), Ug.ravel(order="F")])

    def _shift(self, w, n_block):
        """Shift a stacked (Q, L, U) vector by one stage (last stage repeated)."""
        sz, N = self.sizes, self.N
        out = w.copy()
        off = 0
        for size in (sz.n, sz.s, sz.m):
            blk = w[off:off + size * N].reshape(N, size)
            sh = np.vstack([blk[1:], blk[-1:]])
            out[off:off + size * N] = sh.ravel()
            off += size * N
        return out

    def step(self, t: float, state: PlantState) -> np.ndarray:
        """u_{k+1} (m,) for [t, t + eta]; on an IPOPT failure the previous input is held."""
        q, qd = self._check_state(t, state)
        sz, N, h = self.sizes, self.N, self.h
        cm = self.model
        Yr = np.stack([self.reference(t + (i + 1) * h) for i in range(N)], axis=1)
        S = np.stack([self._sigma(t + (i + 1) * h) for i in range(N)], axis=1) if sz.d else np.zeros((0, N))
        Fx = (np.stack([cm.point_force_values(t + (i + 1) * h) for i in range(N)], axis=1) if sz.nf
              else np.zeros((0, N)))
        p = np.concatenate([q, qd, [t], Yr.ravel(order="F"), S.ravel(order="F"), Fx.ravel(order="F")])
        if self._w is None:
            w0 = self._initial_guess(q, qd, t)
            lx, lg = np.zeros(self._nw), np.zeros(self._ng)
        else:
            w0 = self._shift(self._w, 0)
            lx, lg = self._shift(self._lam_x, 0), self._lam_g       # multipliers: stage-wise similar
        self.k += 1
        try:
            sol = self.solver(x0=w0, p=p, lbx=self._lbx, ubx=self._ubx, lbg=self._zg, ubg=self._zg,
                              lam_x0=lx, lam_g0=lg)
        except RuntimeError as exc:                 # evaluation errors inside IPOPT
            self.iterations = 0
            return self._fail(t, f"IPOPT raised: {exc}".splitlines()[0])
        st = self.solver.stats()
        self.iterations = int(st.get("iter_count", 0))
        status = str(st.get("return_status", ""))
        ok = bool(st.get("success", False)) or status == "Solved_To_Acceptable_Level"
        wsol = np.array(sol["x"]).ravel()
        if not ok or not np.all(np.isfinite(wsol)):
            self._w = None if not np.all(np.isfinite(wsol)) else self._w
            return self._fail(t, status or "IPOPT failed")
        self.last_status = status
        self._w = wsol
        self._lam_x = np.array(sol["lam_x"]).ravel()
        self._lam_g = np.array(sol["lam_g"]).ravel()
        u = np.clip(wsol[-self._nu:][:sz.m], self.u_min, self.u_max)
        self._u_prev = u.copy()
        return u
