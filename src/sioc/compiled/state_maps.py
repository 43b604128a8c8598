"""The constraint and mass maps of a model at one state, as one generated C function.

The per-step paths that turn a state into another - the internal plant's velocities from its
momenta (eq 17: M qdot = p on Phi_q qdot + Phi_t = 0) and a controller's projection of a
noisy measurement onto the constraints - need Phi, Phi_q, Phi_t and M at one (q, t).  As
four CasADi calls from Python they cost about 0.2 ms each (the call, the virtual machine and
the DM -> NumPy copies), several times the symplectic step itself; :func:`state_maps` is
the same four maps generated as C (:class:`~sioc.compiled.cfunction.CFunction`, about a
microsecond per call), built once per model and process (cached by sources on disk).
"""
from __future__ import annotations

import numpy as np

from .functions import CompiledModel
from .joint_coordinates import model_cache

__all__ = ["state_maps", "velocity_from_momentum"]


class _StateMaps:
    """(q, t) -> (Phi, Phi_q, Phi_t, M) from generated C that computes only the structural
    nonzeros of Phi_q and M, scattered into dense buffers whose zeros are written once.
    Dense generated outputs cost one store per zero, O(N^2) code for an N-link chain (its
    gcc time reached minutes at N = 64); the nonzeros alone are O(N)."""

    def __init__(self, cm: CompiledModel):
        import casadi as cs
        from .cfunction import CFunction
        n, s = cm.sizes.n, cm.sizes.s
        q, t = cs.SX.sym("q", n), cs.SX.sym("t")
        G = cs.sparsify(cm.constraint_jacobian(q, t))
        M = cs.sparsify(cm.mass_matrix(q))
        self._idx = []
        nz = []
        for A in (G, M):
            sp = A.sparsity()
            rows, cols = np.asarray(sp.get_triplet()[0]), np.asarray(sp.get_triplet()[1])
            self._idx.append((rows, cols))
            nz.append(cs.vertcat(*A.nonzeros()) if A.nnz() else cs.SX(0, 1))
        F = cs.Function("state_maps", [q, t], [cm.constraints(q, t), nz[0],
                                               cm.constraint_time_derivatives(q, t)[0], nz[1]],
                        {"cse": True})
        self._f = CFunction(F, "sioc_state_maps", model_opt_level=True)
        self._G, self._M = np.zeros((s, n)), np.zeros((n, n))

    def __call__(self, q, t):
        phi, gnz, pt, mnz = self._f(q, t)
        (gr, gc), (mr, mc) = self._idx
        self._G[gr, gc] = gnz
        self._M[mr, mc] = mnz
        return phi, self._G, pt, self._M


def state_maps(cm: CompiledModel):
    """The compiled map (q (n,), t) -> (Phi (s,), Phi_q (s, n), Phi_t (s,), M (n, n)) of ``cm``
    (kept constraint rows; units of the constraints, per unit of q, per s, and kg / kg m^2),
    cached per model; None for a model without constraints (s = 0).  The returned arrays are
    reused buffers (copy them to keep values across calls)."""
    c = model_cache(cm)
    if "state_maps_c" not in c:
        c["state_maps_c"] = _StateMaps(cm) if cm.sizes.s else None
    return c["state_maps_c"]


def velocity_from_momentum(cm: CompiledModel, q, p, t: float = 0.0, maps=None) -> np.ndarray:
    """qdot (n,) from (q, p) at one state: the solution of [M Phi_q^T; Phi_q 0][qdot; mu] =
    [p; -Phi_t] (the one-row case of :func:`sioc.integrators.simulate.velocities_from_momenta`,
    the same system) with the maps of :func:`state_maps` (``maps``; default ``state_maps(cm)``)."""
    maps = state_maps(cm) if maps is None else maps
    if maps is None:                       # no constraints: M qdot = p
        return np.linalg.solve(np.array(cm.mass_matrix(q)), np.asarray(p, float))
    n, s = cm.sizes.n, cm.sizes.s
    _, J, Pt, M = maps(q, float(t))
    K = np.zeros((n + s, n + s))
    K[:n, :n] = M
    K[:n, n:] = J.T
    K[n:, :n] = J
    rhs = np.concatenate([np.asarray(p, float), -Pt])
    return np.linalg.solve(K, rhs)[:n]
