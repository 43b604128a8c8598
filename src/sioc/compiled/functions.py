"""The model compiled once into numeric functions (CasADi AD, then generated C).

:func:`compile_model` turns a :class:`sioc.model.Model` into a
:class:`CompiledModel` holding

* CasADi functions of everything eqs (13)-(18) and (34) need - M(q),
  G(q, v) = d(M v)/dq (eq 17), U_q, Phi, Phi_q, d(Phi_q^T lambda)/dq, A(q), W(q),
  y, dy/dq - evaluated from Python (tests, analysis, initial states);
* the discrete residual F = [f1; -(eta/2) f3] (eq 30) and its exact Jacobian
  (eq 34), generated as C together with the hand-written Newton / IOC / Lemke
  core (``sioc/csrc``) into one shared library per model and scheme variant.

The discrete equations follow the variational derivation of eqs (8)-(12) and
(22): with the discrete Lagrangian L_d = eta * L(q~, v~),
q~ = (q_k + q_{k+1})/2, v~ = (q_{k+1} - q_k)/eta (eq 11),

    f1 = p_k + dL_d/dq_k + (eta/2) [Q_a(q~, v~) + W(q_k) sigma] - impulse = 0,

which equals eq (22) (the printed eq (15) folds the same terms into Q).  The
constraint impulse is ``(eta/2) Phi_q(q~)^T lambda`` for the paper's scheme
(``variant="midpoint"``), or ``eta Phi_q(q_k)^T lambda`` for the SHAKE-like
variant (``variant="start"``, exactly symplectic on the constraint manifold; the
factor eta instead of eta/2 keeps lambda the physical multiplier).  The input
term (eta/2) A(q_k) u_{k+1} (zero-order hold, eq 13) is added by the C core as
B(q_k) u (eq 32).  After convergence p_{k+1} = 2 M(q~) v~ - p_k (+ eta
Phi_q(q_k)^T lambda for the start variant).

Frozen model.  The compiled object holds an immutable snapshot of the builder
(:meth:`sioc.model.Model.freeze`); the sizes are read from the CasADi functions
built here, and the C library, built lazily, is generated from the same snapshot.

Redundant constraints.  Dependent rows of Phi_q (planar loops modelled with 3-D
joints, duplicated joints) are eliminated once, at compile time, by a
rank-revealing QR factorization with column pivoting of Phi_q(q0)^T at q0 with
normalized Euler parameters (Euler-parameter normalizations are always kept).
Everything - Phi, Phi_q, the constraint Hessian, Phi_t, the index-1 system, the
projections, momenta -> velocities and the Newton step of eqs (30)-(34) - uses
only the s independent rows; lambda has s entries, and the multipliers of the
dropped rows (not unique) are zero.  This is what Adams, Simpack and MBDyn do; the
alternatives (a least-squares / pseudo-inverse Newton step, or a regularized
KKT matrix) change the Newton iteration of the paper's scheme and its cost at
every step, whereas the elimination keeps the square, regular system of eq (34).
The choice is valid while the rank of Phi_q stays what it is at q0:
:meth:`CompiledModel.check_constraint_rank` checks that (the stepper calls it
when the C core reports a singular Newton matrix; :meth:`CompiledModel.accelerations`
when the kept rows look dependent) and raises
:class:`~sioc.errors.ConstraintRankError` naming the joints.
"""
from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass

import numpy as np

from ..errors import CompilationError, ConstraintRankError, ModelError, OptionsError, ShapeError
from ..model.assembly import Model
from . import cbuild

__all__ = ["compile_model", "CompiledModel", "Sizes", "VARIANTS", "RANK_RTOL", "RANK_CHECK_RTOL",
           "check_vector", "check_time"]

VARIANTS = ("midpoint", "start")

#: Relative tolerance of every rank decision on Phi_q (compile-time row selection and
#: :meth:`CompiledModel.check_constraint_rank`): a pivot |R_ii| <= RANK_RTOL * max(1, |R_00|)
#: of the QR factorization counts as zero.
RANK_RTOL = 1e-9


def check_vector(value, size: int, what: str, error=ShapeError) -> np.ndarray:
    """Finite float vector of shape (size,) or a typed error naming ``what``."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise error(f"{what} must be {size} numbers, got {type(value).__name__}") from None
    if arr.shape != (size,):
        raise error(f"{what} must have shape ({size},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.flatnonzero(~np.isfinite(arr))
        raise error(f"{what} has non-finite entries at indices {bad.tolist()}")
    return arr


def check_time(value, what: str = "t", error=OptionsError) -> float:
    """A finite time in seconds as a float, or a typed error naming ``what``."""
    try:
        if isinstance(value, (str, bytes, bool, np.bool_)):
            raise TypeError
        t = float(value)
    except (TypeError, ValueError):
        raise error(f"{what} must be a finite time in seconds, got {type(value).__name__} "
                    f"{str(value)[:40]!r}") from None
    if not math.isfinite(t):
        raise error(f"{what} must be a finite time in seconds, got {t!r}")
    return t


@dataclass(frozen=True)
class Sizes:
    """Problem sizes, read from the compiled functions: n coordinates, s independent
    constraint rows (the rows kept at compile time, see :class:`CompiledModel`), m inputs,
    r outputs, d disturbances, nf point forces, dof = n - rank(Phi_q(q0)) = n - s."""

    n: int
    s: int
    m: int
    r: int
    d: int
    nf: int
    dof: int

    def __str__(self):
        return (f"n={self.n} coordinates, s={self.s} constraints, m={self.m} inputs, "
                f"r={self.r} outputs, d={self.d} disturbances, {self.dof} degrees of freedom")


#: Default relative tolerance of :meth:`CompiledModel.check_constraint_rank` along a run
#: (looser than :data:`RANK_RTOL`: configurations merely near a singularity still pass).
RANK_CHECK_RTOL = 1e-7


def _rank_ratio(J: np.ndarray, R: np.ndarray | None = None) -> float:
    """min |R_ii| / max |R_ii| of the QR factorization of J^T (J: rows x n, rows <= n);
    0 for a rank-deficient J (also when J has more rows than columns)."""
    if J.shape[0] > J.shape[1]:
        return 0.0
    if R is None:
        R = np.linalg.qr(J.T, mode="r")
    d = np.abs(np.diag(R))
    return float(d.min() / d.max()) if d.size and d.max() > 0 else 0.0


def _sym(name, k):
    import casadi as cs
    return cs.SX.sym(name, k, 1)


def _independent_rows(J: np.ndarray, n_norm: int, rtol: float = RANK_RTOL):
    """Split the rows of J (s, n) into independent (kept) and dependent (dropped) ones.

    The first ``n_norm`` rows (the Euler-parameter normalizations, one per body, on
    disjoint coordinates) are always kept.  The other rows are first made orthogonal
    to them, then a rank-revealing QR factorization with column pivoting of their
    transpose, J_rest^T P = Q R (LAPACK geqp3 through scipy.linalg.qr), selects them:
    the first ``rank`` pivots are kept, the others dropped.  Column pivoting keeps the
    best-conditioned subset (each pivot is the row farthest from the span of those
    already chosen).

    Returns
    -------
    kept, dropped : ndarray of int
        Sorted row indices into J.
    diag : ndarray
        |R_ii| of the pivoted factorization (for messages).
    """
    import scipy.linalg
    s = J.shape[0]
    rest = J[n_norm:]
    if rest.shape[0] == 0:
        return np.arange(s), np.zeros(0, int), np.zeros(0)
    if n_norm:
        Qn, _ = np.linalg.qr(J[:n_norm].T)
        rest = rest - (rest @ Qn) @ Qn.T
    _, R, piv = scipy.linalg.qr(rest.T, mode="economic", pivoting=True)
    diag = np.abs(np.diag(R))
    scale = max(1.0, float(np.abs(J).max()) if J.size else 1.0)
    rank = int(np.sum(diag > rtol * scale))
    kept = np.concatenate([np.arange(n_norm), n_norm + np.sort(piv[:rank])])
    dropped = n_norm + np.sort(piv[rank:])
    return kept.astype(int), dropped.astype(int), diag


class CompiledModel:
    """Numeric functions of one frozen model.

    Redundant constraints
    ---------------------
    Dependent rows of Phi_q (a planar loop modelled with 3-D joints, two identical
    hinges, CAD/URDF mechanisms) make the Newton matrix (eq 34), the index-1 system
    and the projections singular.  As in Adams, Simpack or MBDyn they are removed once,
    at compile time: the rows of Phi_q(q0, 0) (q0 with normalized Euler parameters)
    are split by a rank-revealing QR factorization with column pivoting of
    Phi_q(q0)^T (:func:`scipy.linalg.qr`, Euler-parameter normalizations always kept),
    and every function of this object - ``constraints``, ``constraint_jacobian``,
    ``constraint_hessian``, ``constraint_time_derivatives``, the velocity terms, the
    discrete residual (f3 and the constraint impulse of eq 30) and the C code
    (``sioc_gen_phi``, the Newton step) - uses only the ``s`` kept rows, so lambda has
    ``s`` entries.  The dropped rows are implied by the kept ones near q0 (same
    manifold while the rank of Phi_q stays constant); their multipliers are not
    unique and are taken as zero, so constraint forces are the minimal set carried by
    the kept rows.  :meth:`check_constraint_rank` verifies along a run that the kept
    rows stay independent and the dropped rows stay implied; it is called by the
    symplectic stepper whenever the C core reports a singular Newton matrix, and by
    :meth:`accelerations` on a singular index-1 matrix; a run driver may call it at
    any step (it costs one evaluation of the full Phi and Phi_q and a QR of Phi_q^T).

    Attributes
    ----------
    model : Model
        The frozen snapshot it was built from (:meth:`sioc.model.Model.freeze`).
    sizes : Sizes
        Problem sizes, taken from the compiled functions (s = kept rows).
    constraint_rank : int
        Rank of the full Phi_q at q0 (= sizes.s).
    full_constraint_count : int
        Number of rows of the model's full Phi (normalizations + joints + custom).
    kept_rows, dropped_rows : tuple of int
        Indices into :meth:`Model.constraint_rows` of the rows used / eliminated.
    dropped_constraint_rows : tuple of ConstraintRow
        The eliminated rows with their owner (joint / constraint) names.
    full_constraints, full_constraint_jacobian : casadi.Function
        Phi(q, t) and Phi_q(q, t) with every row of the model (for checks).
    """

    def __init__(self, model: Model, base: "CompiledModel | None" = None):
        import casadi as cs
        if not isinstance(model, Model):
            raise ModelError(f"CompiledModel expects a sioc.model.Model, got {type(model).__name__}")
        model = model.freeze()
        if base is not None:
            self._init_from_base(model, base)
            return
        self._base = None
        self.model = model
        n = model.n
        nb = len(model.bodies)
        nf = len(model.point_forces)
        self._nf = nf
        q = _sym("q", n)
        v = _sym("v", n)
        t = cs.SX.sym("t")
        fext = _sym("fext", 3 * nf)
        F = cs.Function
        # ---- constraint rows: eliminate the dependent ones at q0 (see class docstring)
        Phi_full = model.symbolic_constraints(q, t)
        self.full_constraint_count = int(Phi_full.numel())
        self.full_constraints = F("Phi_full", [q, t], [Phi_full])
        self.full_constraint_jacobian = F("Phi_q_full", [q, t], [cs.jacobian(Phi_full, q)])
        self._full_rows = tuple(model.constraint_rows())
        J0 = np.array(self.full_constraint_jacobian(self._normalized_q0(), 0.0)).reshape(
            self.full_constraint_count, n)
        kept, dropped, _ = _independent_rows(J0, nb)
        self.kept_rows = tuple(int(k) for k in kept)
        self.dropped_rows = tuple(int(k) for k in dropped)
        self.dropped_constraint_rows = tuple(self._full_rows[k] for k in dropped)
        self.constraint_rank = len(kept)
        s = len(kept)
        lam = _sym("lam", s)
        M = model.symbolic_mass_matrix(q)
        Mv = cs.mtimes(M, v)
        U = model.symbolic_potential(q)
        Phi = self._symbolic_phi(q, t, Phi_full)
        Phi_q = cs.jacobian(Phi, q)
        A = model.symbolic_input_matrix(q)
        W = model.symbolic_disturbance_matrix(q)
        y = model.symbolic_outputs(q)
        Qa = model.symbolic_applied_forces(q, v, fext)
        self.mass_matrix = F("M", [q], [M])
        self.momentum_jacobian = F("G", [q, v], [cs.jacobian(Mv, q)])            # eq (17)
        self.potential = F("U", [q], [U])
        self.potential_gradient = F("U_q", [q], [cs.gradient(U, q)])
        self.constraints = F("Phi", [q, t], [Phi])
        self.constraint_jacobian = F("Phi_q", [q, t], [Phi_q])
        self.constraint_hessian = F("Phi_qq_lam", [q, lam, t],
                                    [cs.jacobian(cs.mtimes(Phi_q.T, lam), q)])
        self.constraint_time_derivatives = F("Phi_t", [q, t], [cs.jacobian(Phi, t),
                                                              cs.jacobian(cs.jacobian(Phi, t), t)])
        self.input_matrix = F("A", [q], [A])
        self.disturbance_matrix = F("W", [q], [W])
        self.applied_forces = F("Q_a", [q, v, fext], [Qa])
        self.output = F("y", [q], [y])
        self.output_jacobian = F("y_q", [q], [cs.jacobian(y, q)])
        kinetic = 0.5 * cs.dot(v, Mv)
        self.energy = F("energy", [q, v], [kinetic, U])
        # Velocity-level terms of the index-1 system (accelerations):
        #   M qdd + Phi_q^T lam = -U_q + Q_a + A u + W sigma + c(q, v)
        #   c = (1/2) d(v^T M v)/dq - d(M v)/dq v        (eq 6)
        #   Phi_q qdd = gamma = -d(Phi_q v)/dq v - 2 Phi_qt v - Phi_tt
        c = 0.5 * cs.gradient(cs.dot(v, Mv), q) - cs.mtimes(cs.jacobian(Mv, q), v)
        Phiqv = cs.mtimes(Phi_q, v)
        gamma = (-cs.mtimes(cs.jacobian(Phiqv, q), v) - 2 * cs.mtimes(cs.jacobian(cs.jacobian(Phi, t), q), v)
                 - cs.jacobian(cs.jacobian(Phi, t), t))
        self.velocity_terms = F("vel_terms", [q, v, t, fext],
                                [-cs.gradient(U, q) + Qa + c, gamma])
        self._sym = dict(q=q, v=v, lam=lam, t=t, fext=fext)
        self._libs = {}
        self.sizes = self._sizes_from_functions()

    def _init_from_base(self, model: Model, base: "CompiledModel") -> None:
        """``model`` is ``base.model`` with outputs appended: share everything else with
        ``base`` (functions, kept rows, the generated step code of the C library) and
        build only y(q) and dy/dq."""
        import casadi as cs
        if not isinstance(base, CompiledModel):
            raise ModelError(f"base must be a CompiledModel, got {type(base).__name__}")
        problem = _differs_beyond_outputs(base.model, model)
        if problem:
            raise ModelError(f"model {model.name!r} cannot be compiled from base {base.model.name!r}: "
                             f"{problem} (only appended outputs may differ)")
        root = base._base if base._base is not None else base
        skip = ("model", "output", "output_jacobian", "_libs", "sizes", "_base")
        self.__dict__.update({k: v for k, v in root.__dict__.items() if k not in skip})
        self.model = model
        self._base = root
        self._libs = {}
        q = self._sym["q"]
        y = model.symbolic_outputs(q)
        self.output = cs.Function("y", [q], [y])
        self.output_jacobian = cs.Function("y_q", [q], [cs.jacobian(y, q)])
        self.sizes = self._sizes_from_functions()

    def _symbolic_phi(self, q, t, full=None):
        """The kept rows of Phi(q, t) as a CasADi SX column (s x 1); the model's own
        expression when nothing was dropped (so the generated code is unchanged)."""
        full = self.model.symbolic_constraints(q, t) if full is None else full
        if not self.dropped_rows:
            return full
        return full[list(self.kept_rows)]

    def _sizes_from_functions(self) -> Sizes:
        """Sizes read from the compiled functions, checked against the model."""
        n = int(self.mass_matrix.size1_out(0))
        s = int(self.constraints.size1_out(0))
        m = int(self.input_matrix.size2_out(0))
        r = int(self.output.size1_out(0))
        d = int(self.disturbance_matrix.size2_out(0))
        nf = int(self.applied_forces.size1_in(2)) // 3
        mdl = self.model
        expected = (mdl.n, self.constraint_rank, mdl.m, mdl.r, mdl.d, len(mdl.point_forces))
        if (n, s, m, r, d, nf) != expected:          # pragma: no cover - internal consistency
            raise ModelError(f"model {mdl.name!r}: compiled sizes {(n, s, m, r, d, nf)} differ from "
                             f"the model's {expected}")
        return Sizes(n, s, m, r, d, nf, n - s)

    # ------------------------------------------------------------ analysis
    def constraint_rows(self) -> list:
        """Owner of each row of :attr:`constraints` (the kept rows), as ConstraintRow."""
        return [self._full_rows[k] for k in self.kept_rows]

    def redundant_constraints(self, q=None, tol=1e-9) -> list[str]:
        """Names of the joints / constraints involved in linearly dependent rows of the
        model's full Phi_q at q (default: q0 with normalized Euler parameters): every row
        with a non-zero entry in the left null space of the full Phi_q (SVD); bodies (owners
        of Euler-parameter normalization rows) only if no joint is involved.  These are the
        joints of the loop(s) whose dependent rows were eliminated at compile time."""
        q = self._normalized_q0() if q is None else check_vector(q, self.model.n, "q", ModelError)
        Jq = np.array(self.full_constraint_jacobian(q, 0.0)).reshape(self.full_constraint_count, -1)
        return self._dependent_owners(Jq, self._full_rows, tol)

    @staticmethod
    def _dependent_owners(Jq, rows, tol=1e-9) -> list[str]:
        s = Jq.shape[0]
        if s == 0:
            return []
        U, sv, _ = np.linalg.svd(Jq, full_matrices=True)
        rank = int(np.sum(sv > tol * max(1.0, sv.max() if sv.size else 1.0)))
        if rank == s:
            return []
        N = U[:, rank:]
        involved = np.flatnonzero(np.abs(N).max(axis=1) > 1e-8)
        joints = sorted({rows[k].owner for k in involved if rows[k].kind != "normalization"})
        return joints or sorted({rows[k].owner for k in involved})

    def _normalized_q0(self) -> np.ndarray:
        q0 = self.model.q0().copy()
        for b in range(len(self.model.bodies)):
            e = q0[7 * b + 3:7 * b + 7]
            q0[7 * b + 3:7 * b + 7] = e / np.linalg.norm(e)
        return q0

    def _describe_rows(self, idx) -> str:
        """'jD (revolute rows 3, 4), forty (custom rows 0-39)' for row indices ``idx``."""
        groups: dict = {}
        for k in idx:
            r = self._full_rows[k]
            groups.setdefault((r.owner, r.kind), []).append(r.index)
        parts = []
        for (owner, kind), ks in groups.items():
            ks = sorted(ks)
            if len(ks) == 1:
                parts.append(f"{owner} ({kind} row {ks[0]})")
            elif len(ks) > 3 and ks == list(range(ks[0], ks[-1] + 1)):
                parts.append(f"{owner} ({kind} rows {ks[0]}-{ks[-1]})")
            else:
                parts.append(f"{owner} ({kind} rows {', '.join(map(str, ks))})")
        return ", ".join(parts)

    def check_constraint_rank(self, q, t: float = 0.0, *, step: int = -1, time: float = float("nan"),
                              rtol: float | None = None, value_tol: float = 1e-8) -> None:
        """Check that the rows chosen at compile time are still the right ones at (q, t).

        Two conditions, checked with one evaluation of the full Phi_q (and Phi, if rows
        were dropped) and one QR factorization of the kept Phi_q^T (n, s) - about
        0.1-0.5 ms from Python for the bundled robots, i.e. several C steps: call it on a
        failure and every few hundred steps rather than at every step:

        * the kept rows are independent: min |R_ii| / max |R_ii| of the QR of
          Phi_q,kept^T exceeds ``rtol`` (a singular configuration of a loop, a drive
          that locks the mechanism, ...).  Since sigma_min <= |R_ii| <= sigma_max the
          ratio is >= 1 / cond(Phi_q,kept), so a small ratio proves near-dependence
          (it is 0.24-0.5 at q0 for the bundled robots);
        * the dropped rows are still implied: the part of each dropped gradient outside
          the span of the kept gradients is below ``rtol`` relative to its norm, and
          |Phi_dropped(q, t)| <= value_tol + 100 |Phi_kept(q, t)|_inf (m, or
          dimensionless for orientation rows).

        Parameters
        ----------
        q : array_like (n,)
            Coordinates.
        t : float
            Time (s).
        step, time : int, float
            Step index and time (s) reported in the error.
        rtol, value_tol : float
            Tolerances described above (default rtol: :data:`RANK_CHECK_RTOL`).

        Raises
        ------
        ConstraintRankError
            Naming the joints / constraints involved (``exc.joints``); ``exc.residual``
            holds the offending ratio or residual.

        Notes
        -----
        Called by :class:`sioc.integrators.SymplecticStepper` when the C core reports a
        singular Newton matrix (status SINGULAR, before the ConvergenceError), and by
        :meth:`accelerations` when the kept rows look dependent.  Run drivers
        (``simulate``, plants, controllers) may call it on any failure or periodically.
        """
        rtol = RANK_CHECK_RTOL if rtol is None else float(rtol)
        n = self.model.n
        q = check_vector(q, n, "q")
        Jf = np.array(self.full_constraint_jacobian(q, t)).reshape(self.full_constraint_count, n)
        kept = list(self.kept_rows)
        Jk = Jf[kept]
        where = f"at step {step} (t = {time:.6g} s)" if step >= 0 else f"at t = {t:.6g} s"
        if Jk.size:
            if self.dropped_rows:
                Qk, Rk = np.linalg.qr(Jk.T)
            else:
                Qk, Rk = None, np.linalg.qr(Jk.T, mode="r")
            ratio = _rank_ratio(Jk, Rk)
            if not ratio > rtol:
                owners = self._dependent_owners(Jk, [self._full_rows[k] for k in kept], tol=rtol)
                raise ConstraintRankError(
                    f"model {self.model.name!r}: the {len(kept)} independent constraint rows chosen at "
                    f"q0 have become dependent {where} (min/max |R_ii| of Phi_q^T = {ratio:.2e} <= "
                    f"{rtol:g}): a singular configuration involving {owners}",
                    joints=owners, step=step, time=time, residual=ratio)
        else:
            Qk = np.zeros((n, 0))
        if not self.dropped_rows:
            return
        drop = list(self.dropped_rows)
        Jd = Jf[drop]
        out = Jd.T - Qk @ (Qk.T @ Jd.T)
        rel = np.linalg.norm(out, axis=0) / np.maximum(np.linalg.norm(Jd, axis=1), 1e-300)
        phi = np.array(self.full_constraints(q, t)).ravel()
        kres = float(np.abs(phi[kept]).max()) if kept else 0.0
        dres = np.abs(phi[drop])
        bad = np.flatnonzero((rel > rtol) | (dres > value_tol + 100.0 * kres))
        if bad.size:
            owners = sorted({self._full_rows[drop[i]].owner for i in bad})
            worst = int(bad[np.argmax(rel[bad])])
            raise ConstraintRankError(
                f"model {self.model.name!r}: constraint rows eliminated at compile time as redundant "
                f"are no longer implied by the others {where}: "
                f"{self._describe_rows([drop[i] for i in bad])} (gradient outside the kept span "
                f"{rel[worst]:.2e} relative, |Phi| up to {dres[bad].max():.2e}); the rank of Phi_q "
                f"changed - joints {owners}",
                joints=owners, step=step, time=time, residual=float(max(rel[bad].max(), dres[bad].max())))

    # ------------------------------------------------------------ evaluation helpers
    def point_force_values(self, t: float) -> np.ndarray:
        """Values (3*nf,) of the model's point forces at time t (N)."""
        if not self.model.point_forces:
            return np.zeros(0)
        return np.concatenate([f.value(t) for f in self.model.point_forces])

    def accelerations(self, q, qdot, t=0.0, u=None, sigma=None, fext=None):
        """Solve the index-1 system ``[M Phi_q^T; Phi_q 0] [qdd; lam] = [Q; gamma]``.

        Phi_q holds the ``s`` independent rows kept at compile time, so the matrix is
        regular wherever their rank holds (else :meth:`check_constraint_rank` names
        the joints).

        Parameters
        ----------
        q, qdot : array_like (n,)
            Coordinates and velocities.
        t : float
            Time (s).
        u : array_like (m,), optional
            Inputs (N m or N); default zero.
        sigma : array_like (d,), optional
            Disturbances; default zero.
        fext : array_like (3 nf,), optional
            Point-force values (N); default: the model's forces at t.

        Returns
        -------
        qdd : ndarray (n,)
            Generalized accelerations.
        lam : ndarray (s,)
            Lagrange multipliers of the kept rows (N, N m).

        Raises
        ------
        ShapeError
            For arguments of the wrong size or with non-finite entries.
        ConstraintRankError
            If the index-1 matrix is singular (the kept rows became dependent).
        """
        n, s, m, d = self.sizes.n, self.sizes.s, self.sizes.m, self.sizes.d
        q = check_vector(q, n, "q"); qdot = check_vector(qdot, n, "qdot")
        u = np.zeros(m) if u is None else check_vector(u, m, "u")
        sigma = np.zeros(d) if sigma is None else check_vector(sigma, d, "sigma")
        fext = self.point_force_values(t) if fext is None else check_vector(fext, 3 * self._nf, "fext")
        Q, gamma = self.velocity_terms(q, qdot, t, fext)
        Q = np.array(Q).ravel()
        if m:
            Q = Q + np.array(self.input_matrix(q)) @ u
        if d:
            Q = Q + np.array(self.disturbance_matrix(q)) @ sigma
        M = np.array(self.mass_matrix(q))
        Jq = np.array(self.constraint_jacobian(q, t)).reshape(s, n)
        if s and not _rank_ratio(Jq) > RANK_CHECK_RTOL:   # a singular configuration: name it
            self.check_constraint_rank(q, t, time=float(t))
        K = np.block([[M, Jq.T], [Jq, np.zeros((s, s))]])
        try:
            sol = np.linalg.solve(K, np.concatenate([Q, np.array(gamma).ravel()]))
        except np.linalg.LinAlgError:
            self.check_constraint_rank(q, t, time=float(t))
            raise ConstraintRankError(
                f"model {self.model.name!r}: the index-1 matrix [M Phi_q^T; Phi_q 0] is singular at "
                f"t = {float(t):.6g} s although Phi_q has full row rank", time=float(t)) from None
        return sol[:n], sol[n:]

    # ------------------------------------------------------------ discrete scheme
    def step_residual(self, variant: str = "midpoint"):
        """CasADi function (qk, pk, x, tk, eta, sigma, fext) -> (F, J, p_{k+1}).

        F is eq (30) without the input term, J = dF/dx its exact Jacobian (eq 34),
        x = (q_{k+1}, lambda_{k+1}) with lambda over the ``s`` kept constraint rows
        (f3 and the impulse use the same rows); p_{k+1} is the momentum update.
        """
        if variant not in VARIANTS:
            raise ModelError(f"unknown scheme variant {variant!r}; valid: {VARIANTS}")
        if self._base is not None:              # same step as the base (outputs aside)
            return self._base.step_residual(variant)
        key = ("residual", variant)
        if key in self._libs:
            return self._libs[key]
        import casadi as cs
        n, s, d = self.sizes.n, self.sizes.s, self.sizes.d
        qk, pk, q1 = _sym("qk", n), _sym("pk", n), _sym("q1", n)
        lam = _sym("lam", s)
        tk, eta = cs.SX.sym("tk"), cs.SX.sym("eta")
        sigma = _sym("sigma", d)
        fext = _sym("fext", 3 * self._nf)
        body, Jc, factor, M, vm = self._scheme_terms(variant, qk, pk, q1, tk, eta, sigma, fext)
        impulse = factor * cs.mtimes(Jc.T, lam)
        f1 = body - impulse
        f3 = self._symbolic_phi(q1, tk + eta)
        x = cs.vertcat(q1, lam)
        Fres = cs.vertcat(f1, -(eta / 2) * f3)
        J = cs.densify(cs.jacobian(Fres, x))
        p1 = 2 * cs.mtimes(M, vm) - pk
        if variant == "start":
            p1 = p1 + impulse
        fun = cs.Function("step_residual", [qk, pk, x, tk, eta, sigma, fext], [Fres, J, p1],
                          ["qk", "pk", "x", "tk", "eta", "sigma", "fext"], ["F", "J", "p1"])
        self._libs[key] = fun
        return fun

    def _scheme_terms(self, variant, qk, pk, q1, tk, eta, sigma, fext):
        """The terms of f1 (eq 30) but the constraint impulse, over the given symbols:
        ``(body, Jc, factor, M, vm)`` with body = p_k + dL_d/dq_k + (eta/2) [Q_a(q~, v~) +
        W(q_k) sigma] (n,), the impulse factor * Jc' lambda (Jc = Phi_q(q~) and eta/2 for the
        ``midpoint`` variant, Phi_q(q_k) and eta for ``start``), M = M(q~) and v~."""
        import casadi as cs
        mdl = self.model
        qm = (qk + q1) / 2
        vm = (q1 - qk) / eta
        tm = tk + eta / 2
        M = mdl.symbolic_mass_matrix(qm)
        Ld = eta * (0.5 * cs.dot(vm, cs.mtimes(M, vm)) - mdl.symbolic_potential(qm))
        D1 = cs.gradient(Ld, qk)
        forces = mdl.symbolic_applied_forces(qm, vm, fext)
        if self.sizes.d:
            forces = forces + cs.mtimes(mdl.symbolic_disturbance_matrix(qk), sigma)
        if variant == "midpoint":
            Jc, factor = self.constraint_jacobian(qm, tm), eta / 2
        else:
            Jc, factor = self.constraint_jacobian(qk, tk), eta
        return pk + D1 + (eta / 2) * forces, Jc, factor, M, vm

    def constraint_row_groups(self) -> list[list[int]]:
        """The kept constraint rows grouped by owner (a joint, a custom constraint, a body's
        normalization), in row order: lists of row indices into :attr:`constraints`."""
        owners: dict = {}
        for k, row in enumerate(self.constraint_rows()):
            owners.setdefault(row.owner, []).append(k)
        return list(owners.values())

    def step_pieces(self, variant: str, sx_in) -> list:
        """The residual F of :meth:`step_residual` as a sum of pieces, one per body and one
        per owner of constraint rows (a joint, a custom constraint, a body's Euler-parameter
        normalization): ``[(rows, expr), ...]`` with ``expr`` a CasADi SX column over the
        inputs ``sx_in`` = (qk, pk, x, tk, eta, sigma, fext) of :meth:`step_residual` and
        ``rows`` the global rows of F it adds to.  Summed, the pieces are F (eq 30):

        * body b, rows of its coordinates: p_k + dL_d/dq_k + (eta/2) [Q_a + W(q_k) sigma]
          (whatever of these the rows depend on; a force coupling bodies makes the piece
          depend on the others' coordinates, which stays exact);
        * constraint rows R of one owner: -(eta/2) Phi_q,R(q~)^T lambda_R on the coordinates
          those rows involve (eta Phi_q,R(q_k)^T lambda_R for the ``start`` variant), and
          -(eta/2) Phi_R(q_{k+1}, t_{k+1}) on rows n + R.

        Pieces of the same shape (same operations up to the values of constants: identical
        links, joints of one kind and axis layout) share one generated function in
        :func:`sioc.compiled.codegen.generate_step_code`."""
        if variant not in VARIANTS:
            raise ModelError(f"unknown scheme variant {variant!r}; valid: {VARIANTS}")
        import casadi as cs
        root = self._base or self
        n = root.sizes.n
        qk, pk, x, tk, eta, sigma, fext = sx_in
        q1, lam = x[:n], x[n:]
        body, Jc, factor, _, _ = root._scheme_terms(variant, qk, pk, q1, tk, eta, sigma, fext)
        pieces = [(list(range(7 * b, 7 * b + 7)), body[7 * b:7 * b + 7]) for b in range(n // 7)]
        f3 = -(eta / 2) * root._symbolic_phi(q1, tk + eta)
        for R in root.constraint_row_groups():
            imp = cs.mtimes(Jc[R, :].T, lam[R])
            C = sorted(set(int(i) for i in imp.sparsity().row()))
            pieces.append((C + [n + k for k in R], cs.vertcat(-factor * imp[C], f3[R])))
        return pieces

    def library(self, variant: str = "midpoint", diagnostics: bool | None = None):
        """The compiled model library for ``variant``: generated model code + the C core +
        the post-processing of trajectories (:mod:`sioc.compiled.postprocess`), bound with
        checked signatures (:class:`sioc.compiled.binder.ModelLibrary`).

        ``diagnostics``: the diagnostics build (``-DSIOC_DIAGNOSTICS``: the same library plus
        the entry points of the benchmarks and of the LU-form tests, ``sioc_bench_phase``,
        ``sioc_ioc_profile`` and the IOC phase profile, ``sioc_sparse_factor_compare`` with the
        comparison form of the LU, ``sioc_lu_solve``, ``sioc_noop``; csrc/diagnostics.c);
        None: the environment variable ``SIOC_DIAGNOSTICS`` decides (set by the benchmarks), so
        the libraries of controllers and steppers built meanwhile are diagnostics builds too.
        Both builds are cached side by side (the flag is part of the cache key).

        A copy with appended outputs (``compile_model(..., base=...)``) registers its library
        with its base, whose post-processing may use it (same M, Phi, U; see
        :func:`sioc.compiled.postprocess.post_library`).

        Raises
        ------
        CompilationError
            If the library's compiled sizes (``sioc_sizes``) differ from :attr:`sizes`.
        """
        diag = diagnostics_requested() if diagnostics is None else bool(diagnostics)
        key = ("lib", variant) if not diag else ("lib", variant, "diagnostics")
        if key not in self._libs:
            from .binder import ModelLibrary
            raw = _build_c_library(self, variant, diag)
            self._libs[key] = ModelLibrary(raw, self.sizes, variant, self.model.name)
            if self._base is not None:
                self._base._libs.setdefault(("copy_lib",), self._libs[key])
        return self._libs[key]


def diagnostics_requested() -> bool:
    """Whether ``$SIOC_DIAGNOSTICS`` asks for the diagnostics build of model libraries (set
    and not one of "", "0", "false", "no", "off"; see :meth:`CompiledModel.library`)."""
    import os
    return os.environ.get("SIOC_DIAGNOSTICS", "").strip().lower() not in ("", "0", "false", "no", "off")


#: gcc optimisation level of the large generated units (see _build_c_library; measured in
#: benchmarks/bench_compile.py and bench_scaling.py --opt-levels).  -Og evaluates F, J as fast
#: as -O1 (chain of 8: 13.1 vs 13.3 us; -O0: 55 us) for about 35 % less gcc time (register
#: allocation dominates gcc's time on this straight-line code).
GEN_OPT_LEVEL = "Og"

#: Generated units shorter than this (lines) are compiled at GEN_SMALL_OPT_LEVEL instead:
#: small models (the serial arm, the delta's inputs), where gcc's time is set by the -O3 core
#: compiled alongside.  -O1 there, as before: its results are bit-identical to -Og's and to the
#: earlier code's; -O2 evaluates F, J about 10 % faster (chain of 8) but contracts a*b+c into
#: FMAs, which changes the last bits (A of the arm 2e-16, the IOC's u after 100 steps 2.5e-11).
GEN_SMALL_UNIT_LINES = 8000
GEN_SMALL_OPT_LEVEL = "O1"


#: Newton matrices with more structural nonzeros than this get F and J from shared per-piece
#: code (one generated function per shape of body or constraint piece, a loop over the
#: pieces: :meth:`CompiledModel.step_pieces`, :func:`sioc.compiled.codegen.generate_step_code`)
#: instead of one straight-line function of the whole model, whose machine code outgrows the
#: caches (the 64-link chain: 1.6 MB, 4.6x slower inside the IOC iteration than in a tight
#: loop).  Smaller models keep the straight-line code (faster there, and their bits).
SHARED_MIN_JNZ = 2000


def _unit_opt_level(text: str) -> str:
    """gcc -O level of one generated unit (see GEN_OPT_LEVEL, GEN_SMALL_UNIT_LINES)."""
    return GEN_SMALL_OPT_LEVEL if text.count("\n") < GEN_SMALL_UNIT_LINES else GEN_OPT_LEVEL


def _newton_matrix_samples(cm: CompiledModel, newton, n: int, s: int, d: int, nf: int) -> list:
    """Dense J (eq 34) at three points (eta = 1 ms): q0 with lambda = 0, and two fixed
    pseudo-random perturbations of (q0, lambda) by 0.05 and 0.3; the static pivot
    sequence must pass its threshold at all of them (see sparse.diagonal_markowitz).
    Points that cannot be evaluated are left out (none: the structure alone decides)."""
    out = []
    rng = np.random.default_rng(11)
    try:
        q0 = np.asarray(cm.model.q0(), dtype=float).ravel()
    except Exception:                       # noqa: BLE001 - a heuristic input only
        return out
    for amp in (0.0, 0.05, 0.3):
        try:
            q = q0 + amp * rng.standard_normal(q0.shape)
            x0 = np.concatenate([q, amp * rng.standard_normal(s)])
            res = newton(q, np.zeros(n), x0, 0.0, 1e-3, np.zeros(d), np.zeros(3 * nf))
            J = cs_densify(res[1])
            if np.all(np.isfinite(J)):
                out.append(J)
        except Exception:                   # noqa: BLE001
            pass
    return out


def cs_densify(m) -> np.ndarray:
    """A CasADi (sparse) numeric matrix as a dense numpy array."""
    import casadi as cs
    return cs.DM(cs.densify(m)).full()


def _step_code(cm: CompiledModel, variant: str) -> dict:
    """Everything of the model library but the outputs, for ``variant``: the sparse pattern
    of J, its static-pivot analysis and the generated step units (Newton blocks, momentum,
    inputs, Phi).  Computed once per compiled model and variant and kept; a compiled model
    made from a ``base`` (:func:`compile_model`) takes its base's."""
    import casadi as cs
    from . import codegen, sparse
    root = getattr(cm, "_base", None) or cm
    key = ("step_code", variant)
    if key in root._libs:
        return root._libs[key]
    res = root.step_residual(variant)
    sx_in = res.sx_in()
    outs = res(*sx_in)
    Jsp = cs.sparsify(outs[1])
    # numeric J at sample points for the pivot order (CasADi's virtual machine)
    newton = cs.Function("newton_samples", sx_in, [outs[0], Jsp])
    n = res.size1_in(0)
    s = res.size1_in(2) - n
    d = res.size1_in(5)
    nf = res.size1_in(6) // 3
    q = cs.SX.sym("q", n)
    t = cs.SX.sym("t")
    A = root.input_matrix(q)
    W = root.disturbance_matrix(q)
    phi = root.constraints(q, t)
    m = int(A.size2())
    pieces = None
    if Jsp.nnz() > SHARED_MIN_JNZ:
        pieces = {"newton": root.step_pieces(variant, sx_in),
                  "momentum": [(list(range(7 * b, 7 * b + 7)), outs[2][7 * b:7 * b + 7])
                               for b in range(n // 7)],
                  "phi": [(R, phi[R]) for R in root.constraint_row_groups()]}
    code = codegen.generate_step_code(sx_in, outs[0], Jsp, outs[2], q, t, A, W, phi, pieces=pieces)
    pattern = sparse.SparsePattern.from_casadi(code.jacobian)
    symbolic = sparse.analyze(pattern, _newton_matrix_samples(root, newton, n, s, d, nf))
    nres = (outs[0].size1(), outs[0].size2(), Jsp.size1(), Jsp.size2(), outs[2].size1())
    if nres != (n + s, 1, n + s, n + s, n) or phi.size1() != s or (n, s, m, d, nf) != tuple(
            getattr(root.sizes, k) for k in ("n", "s", "m", "d", "nf")):
        raise CompilationError(
            f"model {cm.model.name!r}: the generated step has n={n}, s={s} (residual: "
            f"{nres[0]} rows, Phi: {phi.size1()} rows), m={m}, d={d}, nf={nf}, but the CompiledModel has "
            f"{root.sizes}; the model was changed after compile_model (compile it again)")
    out = {"pattern": pattern, "symbolic": symbolic, "sizes": (n, s, m, d, nf), "code": code}
    root._libs[key] = out
    return out


def _build_c_library(cm: CompiledModel, variant: str, diagnostics: bool = False) -> ctypes.CDLL:
    """Generate and compile the model library of ``cm`` for ``variant`` (``diagnostics``: its
    diagnostics build, see :meth:`CompiledModel.library`: the core unit compiled with
    ``-DSIOC_DIAGNOSTICS`` and csrc/diagnostics.c; every other unit the same objects).

    Everything comes from what the CompiledModel holds (its CasADi functions), never from
    the Model builder, and the size macros are read off the generated functions, so
    ``sioc_sizes`` reports what the code really computes (checked at load against
    ``cm.sizes``).

    The library also holds the post-processing of trajectories (velocities from momenta,
    energies, outputs per row: the unit ``sioc_post.c`` of :mod:`sioc.compiled.postprocess`,
    the same in both variants, its object cached for reuse like the generated units).

    Scaling choices (issue 11, measured in ``benchmarks/bench_scaling.py`` and
    ``benchmarks/bench_compile.py``):

    * J (eq 34) is emitted in compressed column storage on its structural pattern
      (``cs.sparsify`` of the residual's J drops the exact zeros), never densified; its
      fill-reducing static-pivot ordering and symbolic LU (:mod:`sioc.compiled.sparse`)
      are emitted as C tables for the numeric refactorization in ``csrc/sparse.c``.
    * Every generated function shares common subexpressions (CasADi ``cse``).
    * The generated code is split into translation units (:mod:`sioc.compiled.codegen`):
      the Newton residual in blocks of bodies of bounded size, the outputs apart, sparse
      A, W and dy/dq scattered into their dense arrays; the units are compiled in parallel,
      large ones at ``GEN_OPT_LEVEL``, small ones at ``GEN_SMALL_OPT_LEVEL`` (the
      hand-written core at the library's -O3), and their objects
      are cached for reuse by libraries that contain the same unit (a model and its copy
      with posture outputs, which also reuses the step code generated here: see
      :func:`compile_model`).  gcc's time on one large straight-line function grows faster
      than its length, and its time on model code grows fast with the -O level for little
      run time.
    """
    import casadi as cs
    from . import codegen, postprocess, sparse
    step = _step_code(cm, variant)
    n, s, m, d, nf = step["sizes"]
    q = cs.SX.sym("q", n)
    y = cm.output(q)
    Yq = cm.output_jacobian(q)
    r = int(y.size1())
    if r != cm.sizes.r or int(Yq.size2()) != n:
        raise CompilationError(f"model {cm.model.name!r}: the generated outputs have {r} rows, the "
                               f"CompiledModel has {cm.sizes}; compile the model again")
    groups = None
    if step["code"].newton_shapes and r:          # a large model: outputs shared per shape too
        ends = np.cumsum([0] + [o.size for o in cm.model.outputs])
        groups = [list(range(a, b)) for a, b in zip(ends[:-1], ends[1:])]
    code = codegen.merge(step["code"], codegen.generate_output_code(q, y, Yq, row_groups=groups))
    pattern, symbolic = step["pattern"], step["symbolic"]
    defines = [f"#define SIOC_N {n}", f"#define SIOC_S {s}", f"#define SIOC_M {m}",
               f"#define SIOC_R {r}", f"#define SIOC_D {d}", f"#define SIOC_NF {nf}",
               f"#define SIOC_VARIANT_START {1 if variant == 'start' else 0}"]
    lu_units: dict = {}
    text = (code.core_prelude + "/* ---- sioc sizes ---- */\n" + "\n".join(defines)
            + "\n/* ---- sparse Newton matrix (sioc.compiled.sparse) ---- */\n"
            + sparse.c_tables(pattern, symbolic, lu_units))
    sources = {"model.c": text + '#include "lemke.inc"\n#include "iocqp.inc"\n#include "core.inc"\n'
                          '#include "loop.inc"\n' + ('#include "diagnostics.inc"\n' if diagnostics else ""),
               "core.inc": cbuild.core_source("core.c"),
               "loop.inc": cbuild.core_source("loop.c"),
               "sparse.inc": cbuild.core_source("sparse.c"),
               "denselu.inc": cbuild.core_source("denselu.c"),
               "iocqp.inc": cbuild.core_source("iocqp.c"),
               "lemke.inc": cbuild.core_source("lemke.c")}
    sources.update(code.units)
    sources.update(lu_units)
    sources.update(postprocess.post_sources(cm))      # the same unit in both variants: shared
    flags = {u: (f"-{_unit_opt_level(t)}",) for u, t in code.units.items()}
    flags.update({u: (f"-{sparse.LU_UNIT_OPT_LEVEL}",) for u in lu_units})
    if diagnostics:
        sources["diagnostics.inc"] = cbuild.core_source("diagnostics.c")
        flags["model.c"] = ("-DSIOC_DIAGNOSTICS",)
    lib = cbuild.build_library(sources, f"sioc_{cm.model.name}_{variant}" + ("_diag" if diagnostics else ""),
                               unit_flags=flags,
                               share=tuple(code.units) + tuple(lu_units) + (postprocess.POST_UNIT,))
    lib.sioc_generated_bytes = (sum(len(t) for t in code.units.values())
                                + sum(len(t) for t in lu_units.values()) + len(text))
    lib.sioc_generated_units = {u: len(t) for u, t in {**code.units, **lu_units}.items()}
    lib.sioc_newton_blocks = len(code.newton_blocks)
    lib.sioc_newton_shapes = (code.newton_shapes, code.newton_pieces)   # 0: straight-line F, J
    lib.sioc_shared_functions = {k: v[:2] for k, v in code.shared.items()}   # name -> (shapes, pieces)
    lib.sioc_symbolic = symbolic                  # static pivot sequence (benchmarks)
    return lib


def _differs_beyond_outputs(a: Model, b: Model) -> str:
    """What makes ``b`` more than ``a`` with outputs appended ("" if nothing): the same
    model class, gravity and items (the same objects, in order) but for outputs, of which
    ``a``'s come first in ``b``."""
    from ..model.assembly import _ITEM_LISTS
    if type(a) is not type(b):
        return f"model class {type(b).__name__} differs from {type(a).__name__}"
    if not np.array_equal(np.asarray(a.gravity, float), np.asarray(b.gravity, float)):
        return "gravity differs"
    for key in _ITEM_LISTS:
        la, lb = list(getattr(a, key)), list(getattr(b, key))
        if key == "outputs":
            lb = lb[:len(la)]
        if len(la) != len(lb) or any(x is not y for x, y in zip(la, lb)):
            return f"its {key} differ" if key != "outputs" else "the base's outputs do not come first"
    return ""


def compile_model(model: Model, *, base: CompiledModel | None = None) -> CompiledModel:
    """Compile a snapshot of ``model`` into numeric functions (see :class:`CompiledModel`).

    The model is frozen first (:meth:`sioc.model.Model.freeze`): changing the builder
    afterwards changes nothing compiled.  Dependent constraint rows are eliminated
    (see :class:`CompiledModel`) with one ``UserWarning`` naming them.

    ``base``: a compiled model of which ``model`` is a copy with outputs appended (the same
    item objects otherwise, as :func:`sioc.controllers.ioc.with_posture_outputs` makes):
    everything but the outputs - CasADi functions, kept constraint rows, and the generated
    step code and static-pivot analysis of the C library - is taken from it, so only the
    outputs are compiled.  A ``model`` that differs otherwise raises ModelError.
    """
    if not isinstance(model, Model):
        raise ModelError(f"compile_model expects a sioc.model.Model, got {type(model).__name__}")
    cm = CompiledModel(model, base)
    if cm.dropped_rows:
        import warnings
        warnings.warn(f"model {cm.model.name!r}: redundant constraints at q0: rank of Phi_q is "
                      f"{cm.constraint_rank} < {cm.full_constraint_count} rows; the loop involves "
                      f"{cm.redundant_constraints()}; dropped {len(cm.dropped_rows)} dependent "
                      f"row(s): {cm._describe_rows(cm.dropped_rows)}; s = {cm.sizes.s} independent "
                      "rows are used", UserWarning, stacklevel=2)
    return cm
