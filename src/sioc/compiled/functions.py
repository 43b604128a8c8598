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
"""
from __future__ import annotations

import ctypes
from dataclasses import dataclass

import numpy as np

from ..errors import CompilationError, ModelError
from ..model.assembly import Model
from . import cbuild

__all__ = ["compile_model", "CompiledModel", "Sizes", "VARIANTS"]

VARIANTS = ("midpoint", "start")


@dataclass(frozen=True)
class Sizes:
    """Problem sizes: n coordinates, s constraints, m inputs, r outputs, d disturbances,
    nf point forces, dof = n - rank(Phi_q(q0))."""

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


def _sym(name, k):
    import casadi as cs
    return cs.SX.sym(name, k, 1)


class CompiledModel:
    """Numeric functions of one model (immutable once built).

    Attributes
    ----------
    model : Model
        The model it was built from (do not modify it afterwards).
    sizes : Sizes
        Problem sizes.
    """

    def __init__(self, model: Model):
        import casadi as cs
        model.validate()
        self.model = model
        n, s, m, r, d = model.n, model.s, model.m, model.r, model.d
        nf = len(model.point_forces)
        self._nf = nf
        q = _sym("q", n)
        v = _sym("v", n)
        lam = _sym("lam", s)
        t = cs.SX.sym("t")
        fext = _sym("fext", 3 * nf)
        M = model.symbolic_mass_matrix(q)
        Mv = cs.mtimes(M, v)
        U = model.symbolic_potential(q)
        Phi = model.symbolic_constraints(q, t)
        Phi_q = cs.jacobian(Phi, q)
        A = model.symbolic_input_matrix(q)
        W = model.symbolic_disturbance_matrix(q)
        y = model.symbolic_outputs(q)
        Qa = model.symbolic_applied_forces(q, v, fext)
        F = cs.Function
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
        self.sizes = Sizes(n, s, m, r, d, nf, self._dof())

    # ------------------------------------------------------------ analysis
    def _dof(self) -> int:
        Jq = np.array(self.constraint_jacobian(self._normalized_q0(), 0.0))
        rank = np.linalg.matrix_rank(Jq, tol=1e-9 * max(1.0, np.abs(Jq).max())) if Jq.size else 0
        self.constraint_rank = int(rank)
        return self.model.n - int(rank)

    def redundant_constraints(self, q=None, tol=1e-9) -> list[str]:
        """Names of the joints / constraints involved in linearly dependent rows of Phi_q
        at q (default: q0 with normalized Euler parameters): every row with a non-zero
        entry in the left null space of Phi_q (SVD)."""
        q = self._normalized_q0() if q is None else np.asarray(q, dtype=float)
        Jq = np.array(self.constraint_jacobian(q, 0.0))
        s = Jq.shape[0]
        if s == 0:
            return []
        U, sv, _ = np.linalg.svd(Jq, full_matrices=True)
        rank = int(np.sum(sv > tol * max(1.0, sv.max() if sv.size else 1.0)))
        if rank == s:
            return []
        N = U[:, rank:]
        rows = self.model.constraint_rows()
        involved = np.flatnonzero(np.abs(N).max(axis=1) > 1e-8)
        return sorted({rows[k].owner for k in involved})

    def _normalized_q0(self) -> np.ndarray:
        q0 = self.model.q0().copy()
        for b in range(len(self.model.bodies)):
            e = q0[7 * b + 3:7 * b + 7]
            q0[7 * b + 3:7 * b + 7] = e / np.linalg.norm(e)
        return q0

    # ------------------------------------------------------------ evaluation helpers
    def point_force_values(self, t: float) -> np.ndarray:
        """Values (3*nf,) of the model's point forces at time t (N)."""
        if not self.model.point_forces:
            return np.zeros(0)
        return np.concatenate([f.value(t) for f in self.model.point_forces])

    def accelerations(self, q, qdot, t=0.0, u=None, sigma=None, fext=None):
        """Solve the index-1 system [M Phi_q^T; Phi_q 0][qdd; lam] = [Q; gamma].

        Returns
        -------
        qdd : ndarray (n,)
            Generalized accelerations.
        lam : ndarray (s,)
            Lagrange multipliers (N, N m).
        """
        n, s, m, d = self.sizes.n, self.sizes.s, self.sizes.m, self.sizes.d
        q = np.asarray(q, float); qdot = np.asarray(qdot, float)
        u = np.zeros(m) if u is None else np.asarray(u, float)
        sigma = np.zeros(d) if sigma is None else np.asarray(sigma, float)
        fext = self.point_force_values(t) if fext is None else np.asarray(fext, float)
        Q, gamma = self.velocity_terms(q, qdot, t, fext)
        Q = np.array(Q).ravel()
        if m:
            Q = Q + np.array(self.input_matrix(q)) @ u
        if d:
            Q = Q + np.array(self.disturbance_matrix(q)) @ sigma
        M = np.array(self.mass_matrix(q))
        Jq = np.array(self.constraint_jacobian(q, t))
        K = np.block([[M, Jq.T], [Jq, np.zeros((s, s))]])
        sol = np.linalg.solve(K, np.concatenate([Q, np.array(gamma).ravel()]))
        return sol[:n], sol[n:]

    # ------------------------------------------------------------ discrete scheme
    def step_residual(self, variant: str = "midpoint"):
        """CasADi function (qk, pk, x, tk, eta, sigma, fext) -> (F, J, p_{k+1}).

        F is eq (30) without the input term, J = dF/dx its exact Jacobian (eq 34),
        x = (q_{k+1}, lambda_{k+1}); p_{k+1} is the momentum update.
        """
        if variant not in VARIANTS:
            raise ModelError(f"unknown scheme variant {variant!r}; valid: {VARIANTS}")
        key = ("residual", variant)
        if key in self._libs:
            return self._libs[key]
        import casadi as cs
        n, s, d = self.sizes.n, self.sizes.s, self.sizes.d
        mdl = self.model
        qk, pk, q1 = _sym("qk", n), _sym("pk", n), _sym("q1", n)
        lam = _sym("lam", s)
        tk, eta = cs.SX.sym("tk"), cs.SX.sym("eta")
        sigma = _sym("sigma", d)
        fext = _sym("fext", 3 * self._nf)
        qm = (qk + q1) / 2
        vm = (q1 - qk) / eta
        tm = tk + eta / 2
        M = mdl.symbolic_mass_matrix(qm)
        Ld = eta * (0.5 * cs.dot(vm, cs.mtimes(M, vm)) - mdl.symbolic_potential(qm))
        D1 = cs.gradient(Ld, qk)
        forces = mdl.symbolic_applied_forces(qm, vm, fext)
        if d:
            forces = forces + cs.mtimes(mdl.symbolic_disturbance_matrix(qk), sigma)
        if variant == "midpoint":
            Jc = self.constraint_jacobian(qm, tm)
            impulse = (eta / 2) * cs.mtimes(Jc.T, lam)
        else:
            Jc = self.constraint_jacobian(qk, tk)
            impulse = eta * cs.mtimes(Jc.T, lam)
        f1 = pk + D1 + (eta / 2) * forces - impulse
        f3 = mdl.symbolic_constraints(q1, tk + eta)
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

    def library(self, variant: str = "midpoint"):
        """The compiled model library for ``variant``: generated model code + the C core,
        bound with checked signatures (:class:`sioc.compiled.binder.ModelLibrary`).

        Raises
        ------
        CompilationError
            If the library's compiled sizes (``sioc_sizes``) differ from :attr:`sizes`.
        """
        key = ("lib", variant)
        if key not in self._libs:
            from .binder import ModelLibrary
            raw = _build_c_library(self, variant)
            self._libs[key] = ModelLibrary(raw, self.sizes, variant, self.model.name)
        return self._libs[key]


def _build_c_library(cm: CompiledModel, variant: str) -> ctypes.CDLL:
    """Generate and compile the model library of ``cm`` for ``variant``.

    Everything comes from what the CompiledModel holds (its CasADi functions), never from
    the Model builder, and the size macros are read off the generated functions, so
    ``sioc_sizes`` reports what the code really computes (checked at load against
    ``cm.sizes``)."""
    import casadi as cs
    res = cm.step_residual(variant)
    sx_in = res.sx_in()
    outs = res(*sx_in)
    newton = cs.Function("sioc_gen_newton", sx_in, outs[:2])
    momentum = cs.Function("sioc_gen_momentum", sx_in, [outs[2]])
    n = res.size1_in(0)
    s = res.size1_in(2) - n
    d = res.size1_in(5)
    nf = res.size1_in(6) // 3
    q = cs.SX.sym("q", n)
    t = cs.SX.sym("t")
    A = cm.input_matrix(q)
    W = cm.disturbance_matrix(q)
    inputs = cs.Function("sioc_gen_inputs", [q], [cs.densify(A), cs.densify(W)])
    y = cm.output(q)
    outputs = cs.Function("sioc_gen_output", [q], [cs.densify(y), cs.densify(cm.output_jacobian(q))])
    phi = cs.Function("sioc_gen_phi", [q, t], [cs.densify(cm.constraints(q, t))])
    m = inputs.size2_out(0)
    r = outputs.size1_out(0)
    nres = (newton.size1_out(0), newton.size2_out(0), newton.size1_out(1), newton.size2_out(1),
            momentum.size1_out(0))
    if nres != (n + s, 1, n + s, n + s, n) or phi.size1_out(0) != s or (n, s, m, r, d, nf) != tuple(
            getattr(cm.sizes, k) for k in ("n", "s", "m", "r", "d", "nf")):
        raise CompilationError(
            f"model {cm.model.name!r}: the generated step has n={n}, s={s} (residual: "
            f"{nres[0]} rows, Phi: {phi.size1_out(0)} rows), m={m}, r={r}, d={d}, nf={nf}, but the CompiledModel has "
            f"{cm.sizes}; the model was changed after compile_model (compile it again)")
    funcs = [newton, momentum, inputs, outputs, phi]
    cg = cs.CodeGenerator("sioc_model.c", {"with_header": False, "casadi_int": "long long int"})
    for f in funcs:
        cg.add(f)
    gen = cg.dump()
    defines = [f"#define SIOC_N {n}", f"#define SIOC_S {s}", f"#define SIOC_M {m}",
               f"#define SIOC_R {r}", f"#define SIOC_D {d}", f"#define SIOC_NF {nf}",
               f"#define SIOC_VARIANT_START {1 if variant == 'start' else 0}"]
    for f in funcs:
        up = f.name().upper()
        defines += [f"#define {up}_SZ_ARG {f.sz_arg()}", f"#define {up}_SZ_RES {f.sz_res()}",
                    f"#define {up}_SZ_IW {max(1, f.sz_iw())}", f"#define {up}_SZ_W {max(1, f.sz_w())}"]
    text = gen + "\n/* ---- sioc sizes ---- */\n" + "\n".join(defines) + "\n"
    sources = {"model.c": text + '#include "lemke.inc"\n#include "iocqp.inc"\n#include "core.inc"\n',
               "core.inc": cbuild.core_source("core.c"),
               "iocqp.inc": cbuild.core_source("iocqp.c"),
               "lemke.inc": cbuild.core_source("lemke.c")}
    return cbuild.build_library(sources, f"sioc_{cm.model.name}_{variant}")


def compile_model(model: Model) -> CompiledModel:
    """Compile ``model`` into numeric functions (see :class:`CompiledModel`)."""
    if not isinstance(model, Model):
        raise ModelError(f"compile_model expects a sioc.model.Model, got {type(model).__name__}")
    cm = CompiledModel(model)
    redundant = cm.redundant_constraints()
    if redundant:
        import warnings
        warnings.warn(f"model {model.name!r}: redundant constraints at q0 (rank "
                      f"{cm.constraint_rank} < s = {cm.sizes.s}) involving {redundant}; "
                      "the Newton matrix may be singular", UserWarning, stacklevel=2)
    return cm
