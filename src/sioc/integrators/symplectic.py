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

import enum
import math
import numbers
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..compiled.binder import StepInfo
from ..compiled.functions import VARIANTS, CompiledModel, check_time
from ..compiled.initial_state import check_vector
from ..errors import ConvergenceError, OptionsError, ShapeError

__all__ = ["StepOptions", "StepStatus", "SymplecticStepper", "StepResult", "STATUS_MESSAGES",
           "validate_step_settings"]

_INT_MAX = 2 ** 31 - 1     # max_iter is a C int in the core

#: Steps between two checks of the constraint rows chosen at compile time
#: (:meth:`CompiledModel.check_constraint_rank`) along a run, for models whose redundant rows
#: were dropped (never for the others: their rank is checked when the Newton matrix turns
#: singular).  A check costs 0.1-0.5 ms, i.e. a few microseconds per step at this period.
RANK_CHECK_EVERY = 100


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
    StepStatus.LCP_RAY: "Lemke's algorithm ended on a secondary ray",
    StepStatus.LCP_PIVOT_LIMIT: "Lemke's algorithm hit its pivot limit",
    StepStatus.BOUND_VIOLATION: "LCP solution violates the input bounds beyond round-off",
    StepStatus.SINGULAR_H: "IOC Hessian zeta2' Q zeta2 + R is singular",
    StepStatus.LCP_INVALID: "LCP data is not finite",
    StepStatus.LCP_NUMERICAL: ("neither Lemke's algorithm nor the active-set fallback produced a QP "
                               "solution passing the KKT check (ill-conditioned IOC QP; the QP is "
                               "feasible, so this is a numerical failure, not infeasibility)"),
}


def validate_step_settings(eta, eps, max_iter, variant) -> None:
    """Shared checks of the step length (s), tolerance, iteration cap and scheme variant.

    Raises OptionsError unless eta is a finite positive real, eps a real in (0, 1),
    max_iter an integer (not bool, not float) in [1, 2**31 - 1] (it is a C int), and
    variant one of VARIANTS."""
    def real(v):
        return isinstance(v, numbers.Real) and not isinstance(v, bool)
    if not (real(eta) and math.isfinite(eta) and eta > 0):
        raise OptionsError(f"eta must be a positive step length in seconds, got {eta!r}")
    if not (real(eps) and 0 < eps < 1):     # NaN fails the comparison
        raise OptionsError(f"eps must be a real number in (0, 1), got {eps!r}")
    if not isinstance(max_iter, numbers.Integral) or isinstance(max_iter, bool):
        raise OptionsError(f"max_iter must be an integer, got {max_iter!r} "
                           f"({type(max_iter).__name__})")
    if not (1 <= max_iter <= _INT_MAX):
        raise OptionsError(f"max_iter must lie in [1, {_INT_MAX}], got {max_iter!r}")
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
    ``step`` validates its inputs and copies them into persistent buffers.  Each stepper
    owns its C workspace, so steppers on the same model may run in different threads;
    one stepper must not be shared across threads.
    """

    def __init__(self, model: CompiledModel, options: StepOptions | None = None):
        if not isinstance(model, CompiledModel):
            raise OptionsError("SymplecticStepper needs a CompiledModel (see sioc.compiled.compile_model)")
        self.model = model
        self.options = options if options is not None else StepOptions()
        self.lib = model.library(self.options.variant)
        sz = model.sizes
        self.sizes = sz
        self._ws = self.lib.workspace()
        self._qk = np.zeros(sz.n); self._pk = np.zeros(sz.n); self._lk = np.zeros(sz.s)
        self._u = np.zeros(max(1, sz.m)); self._sig = np.zeros(max(1, sz.d))
        self._fext = np.zeros(max(1, 3 * sz.nf))
        self._q1 = np.zeros(sz.n); self._l1 = np.zeros(sz.s); self._p1 = np.zeros(sz.n)
        self._info = np.zeros(8)                      # the C step's record (sioc_step_info)
        self._rec = StepInfo.from_buffer(self._info)   # ... by name
        self.iterations = 0
        self.status = StepStatus.OK
        self._rank_every = RANK_CHECK_EVERY if model.dropped_rows else 0
        self._since_rank = 0
        o = self.options
        # sioc_step with its buffer addresses resolved once (see sioc.compiled.binder)
        self._hot = self.lib.step_call(self._ws, self._qk, self._pk, self._lk, self._u, self._sig,
                                       self._fext, self._q1, self._l1, self._p1, self._info,
                                       eta=o.eta, eps=o.eps, max_iter=o.max_iter)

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
            Step index, only used in error messages (negative, the default: none is named).

        Raises
        ------
        ShapeError
            For a q, p, lam, u, sigma or fext of the wrong shape or with non-finite entries,
            or a non-finite t.
        ConvergenceError
            When Newton does not converge; carries step, time and residual.
        """
        sz = self.sizes
        t = check_time(t, "t", ShapeError)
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
                          float(self._rec.phi_max))

    def c_buffers(self) -> tuple:
        """(workspace, buffers) of this stepper's C step ``sioc_step`` for a loop run in C: its
        own workspace and the dict of its buffers pqk, ppk, plk (q_k, p_k, lambda_k), pq1, pl1,
        pp1 (the step's result), pu (u), pinfo (8 doubles), which that loop reads and writes as
        :meth:`step` does (see :mod:`sioc.experiments.closed_loop`)."""
        return self._ws, dict(pqk=self._qk, ppk=self._pk, plk=self._lk, pq1=self._q1, pl1=self._l1,
                              pp1=self._p1, pu=self._u, pinfo=self._info)

    def check_status(self, status: int, t: float, k: int) -> float:
        """The end of a C step from t_k = ``t`` of status ``status`` whose info is in this
        stepper's buffers (a step a loop in C took): counters, the typed error of a failing step
        (ConvergenceError, ConstraintRankError), the periodic rank check; returns max |Phi|."""
        return self._checked(int(status), float(t), int(k))

    def step_row(self, k: int, t: float, u=None, sigma=None, fext=None) -> float:
        """Step k on the rows of :meth:`bind_trajectory` (row k -> k + 1) from t_k = ``t`` (s) with
        u (m,), sigma (d,) and the point forces (3 nf,) as given (already checked; None: zero);
        the typed error of a failing step as :meth:`step`; returns max |Phi(q_{k+1})|."""
        sz = self.sizes
        if sz.m:
            self._u[:sz.m] = 0.0 if u is None else u
        if sz.d:
            self._sig[:sz.d] = 0.0 if sigma is None else sigma
        if sz.nf:
            self._fext[:3 * sz.nf] = 0.0 if fext is None else fext
        return self._raw(t, k, row=k)

    def check_row_status(self, status: int, t: float, k: int, info: np.ndarray) -> float:
        """:meth:`check_status` for step k of a chunk on the rows of :meth:`bind_trajectory`
        (``info`` (8,): that step's info, e.g. :attr:`sioc.compiled.binder.StepRows.info`)."""
        np.copyto(self._info, info)
        return self._checked(int(status), float(t), int(k), row=int(k))

    def bind_trajectory(self, Q: np.ndarray, P: np.ndarray, L: np.ndarray) -> None:
        """Step on rows of trajectory arrays Q, P (N+1, n) and L (N+1, s) owned by the
        caller: :meth:`_raw` with ``row=k`` advances row k to row k + 1 in place (the
        addresses stay inside :mod:`sioc.compiled.binder`)."""
        self._traj = (Q, P, L)
        self._rows = self._hot.on_rows({1: Q, 2: P, 3: L}, {12: Q, 13: L, 14: P})

    def bind_rows(self, t: np.ndarray, U: np.ndarray, S: np.ndarray, phi: np.ndarray,
                  its: np.ndarray, chunk: int):
        """A :class:`sioc.compiled.binder.StepRows` on the arrays of :meth:`bind_trajectory` and
        the run's t (N+1,), U (N+1, m), S (N+1, d), phi (N+1,), iterations (N+1,) int32, with
        a point-force buffer of ``chunk`` rows (``.FX``, (chunk, 3 nf)) that the driver fills
        per chunk.  The same C step as :meth:`_raw`, ``nsteps`` times in one call."""
        Q, P, L = self._traj
        o = self.options
        FX = np.zeros((chunk, 3 * self.sizes.nf))
        rows = self.lib.step_rows_call(self._ws, Q, P, L, t, U, S, FX, phi, its, eta=o.eta,
                                       eps=o.eps, max_iter=o.max_iter)
        rows.FX = FX
        return rows

    def _raw(self, t: float, k: int, row: int | None = None):
        """Call the C step and check the status.  With ``row=None`` it works on the stepper's
        own buffers; with ``row=k`` on rows k -> k + 1 of the arrays given to
        :meth:`bind_trajectory`."""
        st = self._hot(t) if row is None else self._rows.call(t, row)
        return self._checked(st, t, k, row)

    def _checked(self, st: int, t: float, k: int, row: int | None = None) -> float:
        """The end of :meth:`_raw` for the C status ``st`` of a step from t_k = ``t`` whose info
        is in ``self._info`` (also used by the chunked loops of :func:`sioc.simulate` and
        :func:`sioc.experiments.run_closed_loop` for the step they stopped at): the counters,
        the typed error of a failing step, the periodic rank check; returns max |Phi(q_{k+1})|."""
        o = self.options
        self.iterations = int(self._rec.iterations)
        self.status = StepStatus(st)
        if st == StepStatus.SINGULAR:   # a rank change of Phi_q names the joints (ConstraintRankError)
            qk_now = self._qk if row is None else self._traj[0][row].copy()
            self.model.check_constraint_rank(qk_now, t, step=k, time=t + o.eta)
        if st != 0:
            hint = ""
            if (self.status == StepStatus.NOT_CONVERGED and self.iterations >= o.max_iter
                    and 0.0 < self._rec.rel_change <= max(100.0 * o.eps, 1e-9)):
                # the iterate stalls at a tiny change: the rounding floor of the solve (relative
                # changes of 1e-12 on small chains, ~1e-10 on chains of hundreds of unknowns),
                # not a diverging iteration
                hint = ("; the iterate stalled at a relative change near this model's rounding "
                        f"floor, so eps = {o.eps:.3g} is probably too tight (try a larger "
                        "StepOptions.eps)")
            which = "symplectic step" if k < 0 else f"symplectic step {k}"    # k < 0: a direct call
            raise ConvergenceError(
                f"{which} (t = {t:.6g} s -> {t + o.eta:.6g} s) failed: "
                f"{STATUS_MESSAGES[self.status]}; residual |F|_inf = {self._rec.residual:.3e}, "
                f"last relative change {self._rec.rel_change:.3e} after {self.iterations} iterations"
                + hint,
                step=k, time=t + o.eta, residual=float(self._rec.residual), iterations=self.iterations)
        if self._rank_every:      # dropped rows must stay implied along the run (issue 10)
            self._since_rank += 1
            if self._since_rank >= self._rank_every:
                self._since_rank = 0
                q_new = self._q1 if row is None else self._traj[0][row + 1].copy()
                self.model.check_constraint_rank(q_new, t + o.eta, step=k, time=t + o.eta)
        return float(self._rec.phi_max)
