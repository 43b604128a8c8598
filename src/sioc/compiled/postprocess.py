"""Post-processing of a trajectory in generated C: velocities, energies and outputs per row.

:func:`sioc.simulate` and :func:`sioc.experiments.run_closed_loop` derive, per stored sample
k, the velocities qdot_k from (q_k, p_k) (the KKT system [M Phi_q^T; Phi_q 0][qdot; mu] =
[p; -Phi_t] of :func:`sioc.integrators.simulate.velocities_from_momenta`), the kinetic and
potential energies and the outputs y(q_k).  Through CasADi's virtual machine and the
conversion of its results to numpy this cost about 200 us per row on the serial arm (10^6
rows: 195 s).  Here the same expressions (the CompiledModel's ``mass_matrix``,
``constraint_jacobian``, ``constraint_time_derivatives``, ``energy`` and ``output``) are
generated as C into a small second library per model (built on first use, cached like the
model library) and evaluated over all rows in one call; the KKT matrix is factorized by the
static-pivot sparse LU of ``csrc/sparse.c`` on its own pattern (dense partial-pivoting LU
when a pivot is small), see ``csrc/post.c``.

The results agree with the CasADi / LAPACK path to rounding (different arithmetic order;
tests/test_chunked_loops.py compares them).
"""
from __future__ import annotations

import numpy as np

from . import cbuild
from .binder import PostLibrary

__all__ = ["post_library", "postprocess_rows"]


def _kkt_samples(cm, kkt, n: int, s: int) -> list:
    """Dense KKT matrices at q0 and two fixed perturbations (for the static pivot order)."""
    rng = np.random.default_rng(12)
    out = []
    try:
        q0 = np.asarray(cm.model.q0(), dtype=float).ravel()
    except Exception:                        # noqa: BLE001 - a heuristic input only
        return out
    for amp in (0.0, 0.05, 0.3):
        try:
            K = np.asarray(kkt(q0 + amp * rng.standard_normal(q0.shape), 0.0).full(), dtype=float)
            if np.all(np.isfinite(K)):
                out.append(K)
        except Exception:                    # noqa: BLE001
            pass
    return out


def _build(cm) -> PostLibrary:
    import casadi as cs
    from . import sparse
    sz = cm.sizes
    n, s, r = sz.n, sz.s, sz.r
    q = cs.SX.sym("q", n)
    v = cs.SX.sym("v", n)
    t = cs.SX.sym("t")
    M = cm.mass_matrix(q)
    G = cm.constraint_jacobian(q, t)
    Pt = cm.constraint_time_derivatives(q, t)[0]
    K = cs.blockcat([[M, G.T], [G, cs.SX(s, s)]]) if s else M
    opts = {"cse": True}
    kkt = cs.Function("sioc_post_kkt", [q, t], [cs.sparsify(K), cs.densify(cs.reshape(Pt, s, 1))], opts)
    T, U = cm.energy(q, v)
    energy = cs.Function("sioc_post_energy", [q, v], [T, U], opts)
    output = cs.Function("sioc_post_output", [q], [cs.densify(cm.output(q))], opts)
    pattern = sparse.SparsePattern.from_casadi(kkt.sparsity_out(0))
    dense_kkt = cs.Function("kkt_dense", [q, t], [cs.densify(K)])
    symbolic = sparse.analyze(pattern, _kkt_samples(cm, dense_kkt, n, s))
    funcs = [kkt, energy, output]
    cg = cs.CodeGenerator("sioc_post.c", {"with_header": False, "casadi_int": "long long int"})
    for f in funcs:
        cg.add(f)
    defines = [f"#define SIOC_N {n}", f"#define SIOC_S {s}", f"#define SIOC_R {r}"]
    for f in funcs:
        up = f.name().upper()
        defines += [f"#define {up}_SZ_ARG {f.sz_arg()}", f"#define {up}_SZ_RES {f.sz_res()}",
                    f"#define {up}_SZ_IW {max(1, f.sz_iw())}", f"#define {up}_SZ_W {max(1, f.sz_w())}"]
    from .functions import GEN_OPT_LEVEL
    text = (f'#pragma GCC push_options\n#pragma GCC optimize ("{GEN_OPT_LEVEL}")\n' + cg.dump()
            + "\n#pragma GCC pop_options\n" + "\n".join(defines) + "\n"
            + sparse.c_tables(pattern, symbolic) + '#include "post.inc"\n')
    sources = {"post.c": text, "post.inc": cbuild.core_source("post.c"),
               "sparse.inc": cbuild.core_source("sparse.c"), "denselu.inc": cbuild.core_source("denselu.c")}
    lib = cbuild.build_library(sources, f"sioc_{cm.model.name}_post")
    return PostLibrary(lib, sz, cm.model.name)


def post_library(cm) -> PostLibrary:
    """The post-processing library of ``cm`` (generated, compiled and cached on first use)."""
    key = ("post",)
    lib = cm._libs.get(key)
    if lib is None:
        lib = cm._libs[key] = _build(cm)
    return lib


def postprocess_rows(cm, q: np.ndarray, p: np.ndarray | None, t: np.ndarray, *, qdot=None,
                     kinetic=None, potential=None, y=None) -> int:
    """Fill the given outputs from rows of q (N, n), p (N, n) and t (N,) s, in C.

    qdot (N, n), kinetic, potential (N,) J and y (N, r) m are optional preallocated
    C-contiguous float64 arrays (None: not computed; energies need qdot and p).  Returns the
    number of rows whose KKT matrix was singular (qdot and energies NaN there)."""
    return post_library(cm).rows(q, p, t, qdot=qdot, kinetic=kinetic, potential=potential, y=y)
