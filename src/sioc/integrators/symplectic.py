"""The paper's symplectic step (eqs 9-18, 30-34) as a stepper object.

One call of :meth:`SymplecticStepper.step` advances (q_k, p_k) to
(q_{k+1}, lambda_{k+1}, p_{k+1}) for a given input u_{k+1} (held constant over
the step, eq 13) and disturbance sigma: Newton's method on
F^ = [f1; -(eta/2) f3] + B(q_k) u (eqs 30-32) with the exact Jacobian (eq 34),
initial guess x_k = (q_k, lambda_k), convergence test (51), then the momentum
update p_{k+1} = 2 M(q~) v~ - p_k.  The whole step runs in compiled C (generated
model code + ``sioc/csrc/core.c``); Python only copies inputs and outputs.
"""
from __future__ import annotations

import ctypes
import enum
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..compiled.functions import VARIANTS, CompiledModel
from ..compiled.initial_state import check_vector
from ..errors import ConvergenceError, OptionsError

__all__ = ["StepOptions", "StepStatus", "SymplecticStepper", "StepResult", "STATUS_MESSAGES"]

_dp = ctypes.c_void_p
_d = ctypes.c_double
_i = ctypes.c_int


class StepStatus(enum.IntEnum):
    """Status codes of the C core (shared by the stepper and the IOC controller)."""

    OK = 0
    NOT_CONVERGED = 1
    NONFINITE = 2
    SINGULAR = 3
    LCP_RAY = 4
    LCP_PIVOT_LIMIT = 5
    BOUND_VIOLATION = 6
    SINGULAR_H = 7
    LCP_INVALID = 8
    LCP_NUMERICAL = 9


STATUS_MESSAGES = {
    StepStatus.NOT_CONVERGED: "Newton iteration did not converge within the iteration cap",
    StepStatus.NONFINITE: "Newton iteration produced non-finite values (diverged)",
    StepStatus.SINGULAR: "Newton matrix (eq 34) is singular",
    StepStatus.LCP_RAY: "Lemke's algorithm ended on a secondary ray (LCP has no solution)",
    StepStatus.LCP_PIVOT_LIMIT: "Lemke's algorithm hit its pivot limit",
    StepStatus.BOUND_VIOLATION: "LCP solution violates the input bounds beyond round-off",
    StepStatus.SINGULAR_H: "IOC Hessian zeta2' Q zeta2 + R is singular",
    StepStatus.LCP_INVALID: "LCP data is not finite",
    StepStatus.LCP_NUMERICAL: "Lemke's algorithm could not verify its solution (ill-conditioned LCP)",
}


def validate_step_settings(eta, eps, max_iter, variant) -> None:
    """Shared checks of the step length, tolerance, iteration cap and scheme variant."""
    if not (np.isfinite(eta) and eta > 0):
        raise OptionsError(f"eta must be a positive step length in seconds, got {eta!r}")
    if not (0 < eps < 1):
        raise OptionsError(f"eps must lie in (0, 1), got {eps!r}")
    if int(max_iter) != max_iter or max_iter < 1:
        raise OptionsError(f"max_iter must be a positive integer, got {max_iter!r}")
    if variant not in VARIANTS:
        raise OptionsError(f"variant must be one of {VARIANTS}, got {variant!r}")


@dataclass(frozen=True)
class StepOptions:
    """Options of the symplectic step.

    Parameters
    ----------
    eta : float
        Step length (s), > 0.
    eps : float
        Tolerance of the convergence test (51), 0 < eps < 1.
    max_iter : int
        Newton iteration cap, >= 1.
    variant : {"midpoint", "start"}
        ``"midpoint"``: the paper's scheme, constraint impulse (eta/2) Phi_q(q~)^T lambda;
        ``"start"``: SHAKE-like, impulse eta Phi_q(q_k)^T lambda (exactly symplectic
        on the constraint manifold).
    """

    eta: float = 0.002
    eps: float = 1e-7
    max_iter: int = 50
    variant: Literal["midpoint", "start"] = "midpoint"

    def __post_init__(self):
        validate_step_settings(self.eta, self.eps, self.max_iter, self.variant)


@dataclass(frozen=True)
class StepResult:
    """Result of one step: q (n,), lam (s,), p (n,), Newton iterations, max |Phi(q)|."""

    q: np.ndarray
    lam: np.ndarray
    p: np.ndarray
    iterations: int
    phi_max: float


def bind(lib: ctypes.CDLL):
    """Declare the C core's signatures on a loaded library (idempotent)."""
    lib.sioc_step.argtypes = [_dp, _dp, _dp, _d, _d, _dp, _dp, _dp, _d, _i, _i, _dp, _dp, _dp, _dp]
    lib.sioc_step.restype = _i
    lib.sioc_ioc_step.argtypes = ([_dp, _dp, _dp, _d, _d] + [_dp] * 7 + [_d, _i, _i] + [_dp] * 7)
    lib.sioc_ioc_step.restype = _i
    lib.sioc_ioc_psi.argtypes = [_dp, _dp, _dp, _d, _d] + [_dp] * 11
    lib.sioc_ioc_psi.restype = _i
    lib.sioc_eval_newton.argtypes = [_dp, _dp, _dp, _d, _d, _dp, _dp, _dp, _dp]
    lib.sioc_eval_inputs.argtypes = [_dp, _dp, _dp]
    lib.sioc_eval_output.argtypes = [_dp, _dp, _dp]
    lib.sioc_lu_solve.argtypes = [_dp, _dp]
    lib.sioc_bench_phase.argtypes = [_i, _i, _dp, _dp, _dp, _d, _d, _dp, _dp]
    lib.sioc_bench_phase.restype = _d
    lib.sioc_noop.argtypes = []
    lib.sioc_phi_max.argtypes = [_dp, _d]
    lib.sioc_phi_max.restype = _d
    return lib


def _ptr(a: np.ndarray) -> int:
    return a.ctypes.data


class SymplecticStepper:
    """Stepper of the paper's symplectic scheme for one compiled model.

    Parameters
    ----------
    model : CompiledModel
        From :func:`sioc.compiled.compile_model`.
    options : StepOptions, optional
        Step length, tolerance, iteration cap, scheme variant.

    Notes
    -----
    ``step`` validates its inputs and copies them into persistent buffers; the C
    core is not re-entrant, so do not share one stepper across threads.
    """

    def __init__(self, model: CompiledModel, options: StepOptions | None = None):
        if not isinstance(model, CompiledModel):
            raise OptionsError("SymplecticStepper needs a CompiledModel (see sioc.compiled.compile_model)")
        self.model = model
        self.options = options if options is not None else StepOptions()
        self.lib = bind(model.library(self.options.variant))
        sz = model.sizes
        self.sizes = sz
        self._qk = np.zeros(sz.n); self._pk = np.zeros(sz.n); self._lk = np.zeros(sz.s)
        self._u = np.zeros(max(1, sz.m)); self._sig = np.zeros(max(1, sz.d))
        self._fext = np.zeros(max(1, 3 * sz.nf))
        self._q1 = np.zeros(sz.n); self._l1 = np.zeros(sz.s); self._p1 = np.zeros(sz.n)
        self._info = np.zeros(8)
        self.iterations = 0
        self.status = StepStatus.OK
        o = self.options
        # argument list of sioc_step with buffer addresses resolved once (ctypes
        # conversion of array.ctypes.data costs ~1 us per argument otherwise)
        self._args = [_ptr(self._qk), _ptr(self._pk), _ptr(self._lk), 0.0, o.eta, _ptr(self._u),
                      _ptr(self._sig), _ptr(self._fext), o.eps, int(o.max_iter), 1,
                      _ptr(self._q1), _ptr(self._l1), _ptr(self._p1), _ptr(self._info)]
        self._cstep = self.lib.sioc_step

    def step(self, q, p, lam, t: float, u=None, sigma=None, fext=None, *, k: int = -1) -> StepResult:
        """Advance from t_k = ``t`` to t_{k+1} = t + eta.

        Parameters
        ----------
        q, p : array_like (n,)
            Coordinates q_k and momentum p_k.
        lam : array_like (s,)
            Multipliers lambda_k (initial guess of lambda_{k+1}).
        t : float
            Time t_k (s).
        u : array_like (m,), optional
            Input u_{k+1}, held over the step (default zero).
        sigma : array_like (d,), optional
            Disturbance sigma at the step midpoint (default zero).
        fext : array_like (3*nf,), optional
            Point-force values; default: the model's forces at the midpoint time.
        k : int
            Step index, only used in error messages.

        Raises
        ------
        ConvergenceError
            When Newton does not converge; carries step, time and residual.
        """
        sz = self.sizes
        np.copyto(self._qk, check_vector(q, sz.n, "q"))
        np.copyto(self._pk, check_vector(p, sz.n, "p"))
        np.copyto(self._lk, check_vector(lam, sz.s, "lam"))
        if sz.m:
            self._u[:sz.m] = 0.0 if u is None else check_vector(u, sz.m, "u")
        if sz.d:
            self._sig[:sz.d] = 0.0 if sigma is None else check_vector(sigma, sz.d, "sigma")
        if sz.nf:
            eta = self.options.eta
            self._fext[:3 * sz.nf] = (self.model.point_force_values(t + eta / 2) if fext is None
                                      else check_vector(fext, 3 * sz.nf, "fext"))
        self._raw(t, k)
        return StepResult(self._q1.copy(), self._l1.copy(), self._p1.copy(), self.iterations,
                          float(self._info[3]))

    def _raw(self, t: float, k: int, q1=None, l1=None, p1=None, qk=None, pk=None, lk=None):
        """Call the C step on buffers (pointers given as ints) and check the status."""
        o = self.options
        a = self._args
        a[3] = t
        if q1 is None:
            st = self._cstep(*a)
        else:
            st = self._cstep(qk, pk, lk, t, o.eta, a[5], a[6], a[7], o.eps, a[9], 1, q1, l1, p1, a[14])
        self.iterations = int(self._info[0])
        self.status = StepStatus(st)
        if st == StepStatus.SINGULAR:   # a rank change of Phi_q names the joints (ConstraintRankError)
            qk_now = self._qk if qk is None else np.ctypeslib.as_array(
                (ctypes.c_double * self.sizes.n).from_address(qk)).copy()
            self.model.check_constraint_rank(qk_now, t, step=k, time=t + o.eta)
        if st != 0:
            raise ConvergenceError(
                f"symplectic step {k} (t = {t:.6g} s -> {t + o.eta:.6g} s) failed: "
                f"{STATUS_MESSAGES[self.status]}; residual |F|_inf = {self._info[1]:.3e}, "
                f"last relative change {self._info[2]:.3e} after {self.iterations} iterations",
                step=k, time=t + o.eta, residual=float(self._info[1]), iterations=self.iterations)
        return float(self._info[3])
