"""Post-processing of a trajectory in generated C: velocities, energies and outputs per row.

:func:`sioc.simulate` and :func:`sioc.experiments.run_closed_loop` derive, per stored sample
k, the velocities qdot_k from (q_k, p_k) (the KKT system [M Phi_q^T; Phi_q 0][qdot; mu] =
[p; -Phi_t] of :func:`sioc.integrators.simulate.velocities_from_momenta`), the kinetic and
potential energies and the outputs y(q_k).  Through CasADi's virtual machine and the
conversion of its results to numpy this cost about 200 us per row on the serial arm (10^6
rows: 195 s) and 13-30 ms per row on a 32-link chain.  Here the same expressions (the
CompiledModel's ``mass_matrix``, ``constraint_jacobian``, ``constraint_time_derivatives``,
``energy`` and ``output``) are generated as C into one translation unit, ``sioc_post.c``
(:func:`post_sources`), that is part of every model library (:meth:`CompiledModel.library
<sioc.compiled.functions.CompiledModel.library>`: built, cached and loaded with it, no library
of its own), and evaluated over all rows in one call; the KKT matrix is factorized by the
static-pivot sparse LU of ``csrc/sparse.c`` on its own pattern (dense partial-pivoting LU
when a pivot is small), see ``csrc/post.c``.

The unit does not depend on the scheme variant: its object file is cached for reuse (the
``share`` of :func:`sioc.compiled.cbuild.build_library`), so the library of the second variant
links it without compiling it again, and its text is generated once per compiled model (the
KKT pattern and pivot analysis once per base model, shared by its copies with appended outputs).

The results agree with the CasADi / LAPACK path to rounding (different arithmetic order;
tests/test_chunked_loops.py compares them).
"""
from __future__ import annotations

import numpy as np

from ..errors import CompilationError
from . import cbuild
from .binder import PostLibrary, _rows_ok

__all__ = ["post_library", "postprocess_rows", "post_sources", "POST_UNIT"]

#: name of the post-processing translation unit in a model library's sources
POST_UNIT = "sioc_post.c"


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


def _kkt_part(cm) -> dict:
    """The parts of the unit that depend on M, Phi and U only: the CasADi functions of the
    KKT matrix (sparse, on its structural pattern) with Phi_t, and of the energies; the C
    tables of the KKT pattern and its static-pivot analysis.  Kept on the base model (a copy
    with appended outputs, :func:`sioc.compiled.functions.compile_model` with ``base``, has
    the same M, Phi, U)."""
    import casadi as cs
    from . import sparse
    root = getattr(cm, "_base", None) or cm
    key = ("post_kkt",)
    got = root._libs.get(key)
    if got is not None:
        return got
    sz = root.sizes
    n, s = sz.n, sz.s
    q = cs.SX.sym("q", n)
    v = cs.SX.sym("v", n)
    t = cs.SX.sym("t")
    M = root.mass_matrix(q)
    G = root.constraint_jacobian(q, t)
    Pt = root.constraint_time_derivatives(q, t)[0]
    K = cs.blockcat([[M, G.T], [G, cs.SX(s, s)]]) if s else M
    opts = {"cse": True}
    kkt = cs.Function("sioc_post_kkt", [q, t], [cs.sparsify(K), cs.densify(cs.reshape(Pt, s, 1))], opts)
    T, U = root.energy(q, v)
    energy = cs.Function("sioc_post_energy", [q, v], [T, U], opts)
    pattern = sparse.SparsePattern.from_casadi(kkt.sparsity_out(0))
    dense_kkt = cs.Function("kkt_dense", [q, t], [cs.densify(K)])
    symbolic = sparse.analyze(pattern, _kkt_samples(root, dense_kkt, n, s))
    got = root._libs[key] = {"kkt": kkt, "energy": energy, "tables": sparse.c_tables(pattern, symbolic)}
    return got


def post_sources(cm) -> dict:
    """The post-processing unit of ``cm``'s model library: ``{POST_UNIT: text, "post.inc":
    csrc/post.c}`` (the unit also includes ``sparse.inc`` and ``denselu.inc``, which every
    model library has).  The same for both scheme variants; generated once per compiled model.

    The generated functions ``sioc_post_kkt``, ``sioc_post_energy`` and ``sioc_post_output``
    are compiled at :data:`sioc.compiled.functions.GEN_OPT_LEVEL` (a pragma), the rest at the
    library's flags; everything else in the unit is static, so it links beside the model code."""
    key = ("post_code",)
    got = cm._libs.get(key)
    if got is not None:
        return dict(got)
    import casadi as cs
    from .functions import GEN_OPT_LEVEL
    part = _kkt_part(cm)
    sz = cm.sizes
    n, s, r = sz.n, sz.s, sz.r
    q = cs.SX.sym("q", n)
    output = cs.Function("sioc_post_output", [q], [cs.densify(cm.output(q))], {"cse": True})
    funcs = [part["kkt"], part["energy"], output]
    cg = cs.CodeGenerator("sioc_post.c", {"with_header": False, "casadi_int": "long long int"})
    for f in funcs:
        cg.add(f)
    defines = [f"#define SIOC_N {n}", f"#define SIOC_S {s}", f"#define SIOC_R {r}"]
    for f in funcs:
        up = f.name().upper()
        defines += [f"#define {up}_SZ_ARG {f.sz_arg()}", f"#define {up}_SZ_RES {f.sz_res()}",
                    f"#define {up}_SZ_IW {max(1, f.sz_iw())}", f"#define {up}_SZ_W {max(1, f.sz_w())}"]
    text = (f'#pragma GCC push_options\n#pragma GCC optimize ("{GEN_OPT_LEVEL}")\n' + cg.dump()
            + "\n#pragma GCC pop_options\n" + "\n".join(defines) + "\n"
            + part["tables"] + '#include "post.inc"\n')
    got = cm._libs[key] = {POST_UNIT: text, "post.inc": cbuild.core_source("post.c")}
    return dict(got)


class _CopyPostLibrary(PostLibrary):
    """The :class:`~sioc.compiled.binder.PostLibrary` of a copy's model library (a copy of the
    model with appended outputs: the same M, Phi, U) bound for the model itself: the same
    velocities and energies, and as y the first ``sizes.r`` outputs of the copy (the model's)."""

    def __init__(self, lib, copy_sizes, sizes, name: str):
        super().__init__(lib, copy_sizes, name)
        if (self.n, self.s) != (int(sizes.n), int(sizes.s)) or self.r < int(sizes.r):
            raise CompilationError(f"model {name!r}: the copy's post-processing has n, s, r = "
                                   f"{self.n, self.s, self.r}, the CompiledModel {sizes}")
        self.copy_r, self.r = self.r, int(sizes.r)

    def rows(self, q, p, t, *, qdot=None, kinetic=None, potential=None, y=None, tau: float = 0.0) -> int:
        if y is not None:
            _rows_ok(y, int(q.shape[0]) if isinstance(q, np.ndarray) and q.ndim == 2 else -1, self.r, "y")
        bad = super().rows(q, p, t, qdot=qdot, kinetic=kinetic, potential=potential, tau=tau)
        if y is not None:
            fallbacks, r, self.r = self.fallbacks, self.r, self.copy_r
            try:
                for a in range(0, len(y), 2048):        # the copy's rows, cm's columns
                    b = min(len(y), a + 2048)
                    full = np.empty((b - a, self.copy_r))
                    super().rows(q[a:b], None, t[a:b], y=full, tau=tau)
                    y[a:b] = full[:, :r]
            finally:
                self.r, self.fallbacks = r, fallbacks
        return bad


def _loaded_variant(cm):
    """A scheme variant whose model library ``cm`` has loaded already (midpoint first), or None."""
    from .functions import VARIANTS
    for v in VARIANTS:
        if ("lib", v) in cm._libs:
            return v
    return None


def post_library(cm, variant: str | None = None) -> PostLibrary:
    """The post-processing functions of ``cm``, from its model library of ``variant``
    (:meth:`~sioc.compiled.functions.CompiledModel.library`, built, cached and loaded on first
    use; the post-processing unit is part of it).

    ``variant`` None (any library will do: the unit is the same in both): a library of ``cm``
    that is loaded already; else one of a copy of ``cm`` with appended outputs (its posture
    copy, :func:`~sioc.compiled.functions.compile_model` with ``base=cm``), which has the same
    M, Phi and U and whose outputs begin with ``cm``'s (its binding returns ``cm``'s rows of
    y); else the midpoint library of ``cm``, built now.  One binding (one workspace, see
    :class:`~sioc.compiled.binder.PostLibrary`) per library."""
    if variant is None:
        variant = _loaded_variant(cm)
        if variant is None:
            copy = cm._libs.get(("copy_lib",))       # registered by CompiledModel.library
            if copy is not None:
                key = ("post", "copy")
                post = cm._libs.get(key)
                if post is None:
                    post = cm._libs[key] = _CopyPostLibrary(copy.lib, copy.sizes, cm.sizes, cm.model.name)
                return post
            variant = "midpoint"
    key = ("post", variant)
    post = cm._libs.get(key)
    if post is None:
        post = cm._libs[key] = PostLibrary(cm.library(variant).lib, cm.sizes, cm.model.name)
    return post


def postprocess_rows(cm, q: np.ndarray, p: np.ndarray | None, t: np.ndarray, *, qdot=None,
                     kinetic=None, potential=None, y=None, variant: str | None = None) -> int:
    """Fill the given outputs from rows of q (N, n), p (N, n) and t (N,) s, in C.

    qdot (N, n), kinetic, potential (N,) J and y (N, r) m are optional preallocated
    C-contiguous float64 arrays (None: not computed; energies need qdot and p).  ``variant``:
    whose model library (see :func:`post_library`).  Returns the number of rows whose KKT
    matrix was singular (qdot and energies NaN there)."""
    return post_library(cm, variant).rows(q, p, t, qdot=qdot, kinetic=kinetic, potential=potential, y=y)
