"""Compile-time analysis of the sparse Newton matrix J (paper eq 34) for the C core.

Once per model: the sparsity pattern of J (CasADi, compressed column storage), a
fill-reducing symmetric ordering with *static* diagonal pivots, and the symbolic LU
pattern of the permuted matrix, emitted as C tables (:func:`c_tables`).  At each Newton
iteration the C core (``csrc/core.c``, ``sparse_factor``) refactorizes numerically on these
tables without allocation and checks every static pivot against its column; a small pivot
sends that iteration to the dense partial-pivoting LU (counted as a fallback).

J is a saddle-point matrix ``[[Jqq, Jql], [Jlq, 0]]``: the multiplier block has a
structurally zero diagonal.  The ordering therefore only picks a node whose diagonal is
structurally nonzero at that point of the elimination; a multiplier becomes eligible once
one of its coupled coordinates has been eliminated (the fill puts a Schur-complement entry
on its diagonal).  The pattern is symmetrized (J's pattern is symmetric up to a few
entries), so L's pattern is the transpose of U's.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import CompilationError


@dataclass(frozen=True)
class SparsePattern:
    """CCS pattern of an ``nx x nx`` matrix: ``colptr`` (nx+1,), ``rows`` (nnz,), rows sorted."""

    nx: int
    colptr: np.ndarray
    rows: np.ndarray

    @property
    def nnz(self) -> int:
        return int(self.colptr[-1])

    @classmethod
    def from_casadi(cls, sp) -> "SparsePattern":
        """From a ``casadi.Sparsity`` (square)."""
        if sp.size1() != sp.size2():
            raise CompilationError(f"Newton matrix pattern is {sp.size1()}x{sp.size2()}, not square")
        return cls(sp.size1(), np.asarray(sp.colind(), dtype=np.int64),
                   np.asarray(sp.row(), dtype=np.int64))

    def adjacency(self) -> tuple[list[set], np.ndarray]:
        """Symmetrized off-diagonal adjacency sets and the structural diagonal (bool, nx)."""
        adj = [set() for _ in range(self.nx)]
        diag = np.zeros(self.nx, dtype=bool)
        for c in range(self.nx):
            for r in self.rows[self.colptr[c]:self.colptr[c + 1]]:
                r = int(r)
                if r == c:
                    diag[c] = True
                else:
                    adj[r].add(c)
                    adj[c].add(r)
        return adj, diag


@dataclass(frozen=True)
class SymbolicLU:
    """Static-pivot symbolic LU of ``P J P'`` (new index i holds old index ``perm[i]``).

    ``lp, li``: CCS of the strictly lower part of L (unit diagonal), rows ascending.
    ``up, ui``: CCS of U including the diagonal, rows ascending (diagonal last).
    ``ap, ai, asrc``: per new column, the new row and the index into J's nonzeros of each
    entry of the permuted J (to scatter J into the work column).
    """

    nx: int
    perm: np.ndarray
    lp: np.ndarray
    li: np.ndarray
    up: np.ndarray
    ui: np.ndarray
    ap: np.ndarray
    ai: np.ndarray
    asrc: np.ndarray
    ordering: str
    pcol: np.ndarray | None = None

    @property
    def colperm(self) -> np.ndarray:
        """Column order (new column j is J's column ``colperm[j]``; = perm when symmetric)."""
        return self.perm if self.pcol is None else self.pcol

    @property
    def fill(self) -> int:
        """Nonzeros of L + U (L's unit diagonal not counted)."""
        return int(self.lp[-1] + self.up[-1])

    @property
    def flops(self) -> int:
        """Multiply-adds of one numeric factorization."""
        lcount = np.diff(self.lp)
        return int(sum(int(lcount[k]) for j in range(self.nx)
                       for k in self.ui[self.up[j]:self.up[j + 1] - 1]) + self.lp[-1])


def minimum_degree(pat: SparsePattern) -> np.ndarray:
    """Minimum-degree ordering on the symmetrized graph of J, picking only nodes with a
    structurally nonzero diagonal (static pivots of a saddle-point matrix; see module doc).
    Ties are broken by the lowest index, so the ordering is deterministic.  O(nx * deg^2)."""
    adj, diag = pat.adjacency()
    nx = pat.nx
    alive = np.ones(nx, dtype=bool)
    order = []
    for _ in range(nx):
        best, bdeg = -1, None
        for v in range(nx):
            if alive[v] and diag[v]:
                dv = len(adj[v])
                if bdeg is None or dv < bdeg:
                    best, bdeg = v, dv
        if best < 0:
            raise CompilationError("the Newton matrix has no static pivot order: a block of "
                                   "multipliers is coupled to no coordinate (structurally singular J)")
        nb = adj[best]
        for a in nb:
            adj[a].discard(best)
            adj[a] |= nb
            adj[a].discard(a)
            diag[a] = True          # a_ab a_bb^-1 a_ba fills the diagonal of every neighbour
        adj[best] = set()
        alive[best] = False
        order.append(best)
    return np.asarray(order, dtype=np.int64)


def reverse_cuthill_mckee(pat: SparsePattern) -> np.ndarray:
    """SciPy's RCM on the symmetrized pattern (a baseline; may violate the static-pivot
    rule, in which case :func:`symbolic_lu` reports it)."""
    import scipy.sparse as sps
    from scipy.sparse.csgraph import reverse_cuthill_mckee as rcm
    A = sps.csc_matrix((np.ones(pat.nnz), pat.rows, pat.colptr), shape=(pat.nx, pat.nx))
    A = (A + A.T).tocsr()
    return np.asarray(rcm(A, symmetric_mode=True), dtype=np.int64)


def symbolic_lu(pat: SparsePattern, perm: np.ndarray, ordering: str = "custom") -> SymbolicLU:
    """Symbolic elimination of the symmetrized pattern of ``P J P'`` with diagonal pivots.

    Raises CompilationError when a pivot is structurally zero under ``perm``."""
    nx = pat.nx
    perm = np.asarray(perm, dtype=np.int64)
    iperm = np.empty(nx, dtype=np.int64)
    iperm[perm] = np.arange(nx)
    adj0, diag0 = pat.adjacency()
    # permuted adjacency (upper and lower neighbours), structural diagonal
    adj = [set(int(iperm[a]) for a in adj0[int(perm[i])]) for i in range(nx)]
    diag = diag0[perm].copy()
    lower_cols: list[list[int]] = []
    for k in range(nx):
        if not diag[k]:
            raise CompilationError(f"ordering {ordering!r}: static pivot {k} (J index {perm[k]}) "
                                   "is structurally zero")
        hi = sorted(a for a in adj[k] if a > k)
        lower_cols.append(hi)
        for a in hi:
            adj[a].update(b for b in hi if b != a)
            diag[a] = True
    lp = np.zeros(nx + 1, dtype=np.int64)
    for k in range(nx):
        lp[k + 1] = lp[k] + len(lower_cols[k])
    li = np.asarray([i for k in range(nx) for i in lower_cols[k]], dtype=np.int64)
    ucols: list[list[int]] = [[] for _ in range(nx)]
    for k in range(nx):
        for i in lower_cols[k]:
            ucols[i].append(k)          # U(k, i) mirrors L(i, k); k ascending
    for j in range(nx):
        ucols[j].append(j)
    up = np.zeros(nx + 1, dtype=np.int64)
    for j in range(nx):
        up[j + 1] = up[j] + len(ucols[j])
    ui = np.asarray([i for j in range(nx) for i in ucols[j]], dtype=np.int64)
    # scatter map of the permuted J
    ap = np.zeros(nx + 1, dtype=np.int64)
    ai, asrc = [], []
    for j in range(nx):
        c = int(perm[j])
        ent = sorted((int(iperm[pat.rows[e]]), e) for e in range(pat.colptr[c], pat.colptr[c + 1]))
        ai += [r for r, _ in ent]
        asrc += [e for _, e in ent]
        ap[j + 1] = ap[j] + len(ent)
    return SymbolicLU(nx, perm, lp, li, up, ui, ap, np.asarray(ai, dtype=np.int64),
                      np.asarray(asrc, dtype=np.int64), ordering, perm)


def analyze(pat: SparsePattern, samples=()) -> SymbolicLU:
    """The static pivot sequence used by the C core: :func:`diagonal_markowitz` on J at
    the given samples (dense values; none: plain :func:`minimum_degree`).

    Diagonal (symmetric) pivots are what survives a motion: coordinate pivots are
    mass-matrix entries (~M/eta), multiplier pivots Schur complements.  The unsymmetric
    :func:`markowitz` sequence has less fill (chain of 8: 1321 vs 1618 nonzeros) but
    pivots on constraint-gradient entries such as 2 e_i of a unit quaternion, which vanish
    when the body turns (Panda: every factorization fell back).  The price of diagonal
    pivots is growth at the quaternion rows, whose coordinate block is singular along e:
    scaled pivot / column ratios down to 1.7e-5 and |L||U| ~ 3e5 against 4 for partial
    pivoting (chain of 4), a relative backward error ~3e-11, harmless for Newton (the
    root is set by F); hence the C threshold SIOC_PIVOT_TAU 1e-8 on the equilibrated
    matrix, which still catches a vanishing pivot (and falls back to dense LU)."""
    if not len(samples):
        return symbolic_lu(pat, minimum_degree(pat), "minimum degree")
    return diagonal_markowitz(pat, samples)


def fill_report(pat: SparsePattern, values: np.ndarray | None = None) -> dict[str, dict]:
    """Fill (nnz of L+U) and flops of natural, RCM and minimum-degree orderings, for the
    benchmark; an ordering without a valid static pivot sequence is reported as None."""
    out = {}
    for name, fn in (("natural", lambda p: np.arange(p.nx)), ("rcm", reverse_cuthill_mckee),
                     ("minimum degree", minimum_degree)):
        try:
            sym = symbolic_lu(pat, fn(pat), name)
            out[name] = {"fill": sym.fill, "flops": sym.flops}
        except CompilationError:
            out[name] = None
    sym = markowitz(pat, values)
    out["markowitz"] = {"fill": sym.fill, "flops": sym.flops}
    return out


def _c_array(ctype: str, name: str, vals) -> str:
    vals = [int(v) for v in vals] or [0]
    body = ",".join(str(v) for v in vals)
    return f"static const {ctype} {name}[{len(vals)}] = {{{body}}};\n"


@dataclass(frozen=True)
class CroutTerms:
    """The numeric factorization of a :class:`SymbolicLU` as dot products (Crout form).

    Every entry of L (strict lower, CCS index q) and U (CCS index p, diagonal included) is

        value = A_entry - sum_t Lx[tl[t]] * Ux[tu[t]],   t = tp[e] .. tp[e+1]-1

    (then L entries are divided by the pivot), where A_entry is ``Jnz[asrc]`` or 0 (``a = -1``),
    entries e are numbered U first (e = p) then L (e = UNZ + q), and each entry's terms come in
    ascending elimination step k: the order in which the left-looking scatter algorithm
    (``sparse_factor_ll`` in csrc/sparse.c) subtracts them, so both give the same bits.  The
    dot-product form has no scatter into a work vector, so the only dependencies are those of
    the elimination itself and independent entries overlap in the processor.
    """

    a: np.ndarray      # (UNZ + LNZ,) index into J's nonzeros, or -1
    tp: np.ndarray     # (UNZ + LNZ + 1,)
    tl: np.ndarray     # (NT,) index into Lx
    tu: np.ndarray     # (NT,) index into Ux

    @property
    def terms(self) -> int:
        return int(self.tp[-1])


def crout_terms(sym: SymbolicLU) -> CroutTerms:
    """:class:`CroutTerms` of ``sym`` (O(flops) Python work, once per model)."""
    nx = sym.nx
    unz, lnz = int(sym.up[-1]), int(sym.lp[-1])
    a = np.full(unz + lnz, -1, dtype=np.int64)
    terms: list[list[tuple[int, int]]] = [[] for _ in range(unz + lnz)]
    for j in range(nx):
        slot = {}                                  # row of column j -> entry number
        for p in range(sym.up[j], sym.up[j + 1]):
            slot[int(sym.ui[p])] = p
        for q in range(sym.lp[j], sym.lp[j + 1]):
            slot[int(sym.li[q])] = unz + q
        for t in range(sym.ap[j], sym.ap[j + 1]):
            a[slot[int(sym.ai[t])]] = int(sym.asrc[t])
        for p in range(sym.up[j], sym.up[j + 1] - 1):   # U(k, j), k ascending
            k = int(sym.ui[p])
            for q in range(sym.lp[k], sym.lp[k + 1]):
                e = slot.get(int(sym.li[q]))
                if e is None:
                    raise CompilationError("internal: symbolic LU misses fill of column "
                                           f"{j} from step {k}")
                terms[e].append((q, p))
    tp = np.zeros(unz + lnz + 1, dtype=np.int64)
    tp[1:] = np.cumsum([len(t) for t in terms])
    tl = np.asarray([q for t in terms for q, _ in t], dtype=np.int64)
    tu = np.asarray([p for t in terms for _, p in t], dtype=np.int64)
    return CroutTerms(a, tp, tl, tu)


#: largest number of Crout terms for which the numeric factorization is emitted as
#: straight-line C (:func:`c_factor_code`); larger models use the term tables
STRAIGHT_LINE_MAX_TERMS = 12000


#: Crout terms per generated function of the split straight-line LU of larger models
#: (:func:`c_lu_units`): each part is its own translation unit, compiled in parallel at
#: :data:`LU_UNIT_OPT_LEVEL` (gcc's time on one straight-line function grows faster than
#: its length)
LU_PART_TERMS = 6000

#: largest number of Crout terms for which the split straight-line LU is emitted; beyond it the
#: term tables.  The straight-line code is about 28 bytes of machine code per term: beyond
#: ~40k terms (~1 MB, twice this machine's 512 kB L2 per core) it no longer stays in cache
#: between the iterations, where the model code (1.6 MB for the 64-link chain) runs too, and
#: the table form (4-byte indices streamed in order) is faster inside the iteration although
#: it is ~2x slower in a tight loop (``benchmarks/bench_lu_forms.py``).  Side by side in one
#: process (``benchmarks/bench_lu_in_loop.py``, 2026-12-24, a slow VM), symplectic step / IOC
#: step, split straight-line vs 16-bit tables: 32 links (33.9k terms) 682 vs 985 us / 1881 vs
#: 1959 us; 64 links (70.5k terms) 3088 vs 1130 us / 2780 vs 2344 us.  gcc's time grows with
#: the code too (a ladder of 8 four-bar loops, 130k terms, took 143 s to compile; the 64-link
#: chain compiled in 66.1 s with the split units, 34.3 s with the tables: ``bench_scaling.py``
#: on a slow VM, 2026-12-23 and -24)
SPLIT_MAX_TERMS = 40000

#: beyond SPLIT_MAX_TERMS, the leading columns of the factorization up to this many Crout terms
#: are still emitted as split straight-line units (the "head"), and the table form continues
#: from the first column after them (:func:`c_lu_head_units`); 0: the table form throughout.
#: Side by side in one process, state by state with who goes first rotating
#: (``benchmarks/bench_lu_in_loop.py --n 64 --forms compact head``, 2026-12-24, four runs of
#: 5-10 rounds), the 64-link chain (70.5k terms, a head of 30k terms in 5 units): symplectic
#: step 0.90-1.01x of the 16-bit tables throughout, IOC step 0.97-1.03x (its factorization
#: phase unchanged: between two IOC iterations the sensitivity and QP code run too, and the
#: head's ~0.8 MB of code does not stay in cache)
HEAD_MAX_TERMS = 30000

#: the table form (beyond SPLIT_MAX_TERMS) reads its terms as interleaved 16-bit index pairs
#: where L and U have at most 65535 nonzeros each (``sioc_ct16``, csrc/sparse.c)
COMPACT_TERMS = True

#: gcc optimisation level of the split LU units (the inline form of the small models is
#: compiled with the core at -O3); the factors are the same bits at every level (every
#: multiply-subtract is an explicit fma, nothing else is contracted)
LU_UNIT_OPT_LEVEL = "O1"

_FMS_PRELUDE = ["#include <math.h>",
                "#if defined(__FMA__) || defined(FP_FAST_FMA)",
                "#define SIOC_GEN_FMS(a, b, c) fma(-(a), (b), (c))",
                "#else",
                "#define SIOC_GEN_FMS(a, b, c) ((c) - (a) * (b))",
                "#endif"]


def _factor_column_lines(sym: SymbolicLU, ct: CroutTerms, j: int) -> list:
    """Straight-line C of column j of the Crout factorization (see :func:`c_factor_code`)."""
    unz = int(sym.up[-1])

    def expr(e):
        a = int(ct.a[e])
        v = f"J[{a}]" if a >= 0 else "0.0"
        for t in range(ct.tp[e], ct.tp[e + 1]):
            v = f"SIOC_GEN_FMS(L[{int(ct.tl[t])}], U[{int(ct.tu[t])}], {v})"
        return v
    lines = []
    for p in range(sym.up[j], sym.up[j + 1]):
        lines.append(f"  U[{p}] = {expr(p)};")
    lines.append("  cmax = 0.0;")
    for q in range(sym.lp[j], sym.lp[j + 1]):
        lines.append(f"  L[{q}] = {expr(unz + q)};")
        lines.append(f"  r = fabs(L[{q}]) * dp[{int(sym.li[q])}]; "
                     "cmax = r > cmax ? r : (r == r ? cmax : r);")
    d = int(sym.up[j + 1]) - 1
    lines.append(f"  piv = U[{d}];")
    lines.append(f"  if (!(fabs(piv) * dp[{j}] >= tau * cmax) || !(fabs(piv) > 0.0) || "
                 f"!isfinite(piv)) return {j + 1};")
    if sym.lp[j + 1] > sym.lp[j]:
        lines.append("  inv = 1.0 / piv;")
        lines.append("  " + " ".join(f"L[{q}] *= inv;" for q in range(sym.lp[j], sym.lp[j + 1])))
    return lines


def _solve_steps(sym: SymbolicLU) -> list:
    """The column steps of the straight-line solve in execution order: ("L", j) forward for
    j ascending, then ("U", j) backward for j descending."""
    return [("L", j) for j in range(sym.nx)] + [("U", j) for j in range(sym.nx - 1, -1, -1)]


def _solve_step_lines(sym: SymbolicLU, step) -> list:
    """Straight-line C of one column step of the solve (see :func:`c_solve_code`)."""
    kind, j = step
    if kind == "L":
        return [f"  w[{int(sym.li[p])}] = SIOC_GEN_FMS(L[{p}], w[{j}], w[{int(sym.li[p])}]);"
                for p in range(sym.lp[j], sym.lp[j + 1])]
    d = int(sym.up[j + 1]) - 1
    return [f"  w[{j}] /= U[{d}];"] + [f"  w[{int(sym.ui[p])}] = SIOC_GEN_FMS(U[{p}], w[{j}], w[{int(sym.ui[p])}]);"
                                        for p in range(sym.up[j], d)]


def _column_terms(sym: SymbolicLU, ct: CroutTerms) -> np.ndarray:
    """Crout terms (plus entries) of each column j: the work of column j's code."""
    unz = int(sym.up[-1])
    tp = np.asarray(ct.tp)
    out = np.zeros(sym.nx, dtype=np.int64)
    for j in range(sym.nx):
        u0, u1 = int(sym.up[j]), int(sym.up[j + 1])
        l0, l1 = unz + int(sym.lp[j]), unz + int(sym.lp[j + 1])
        out[j] = (tp[u1] - tp[u0]) + (tp[l1] - tp[l0]) + (u1 - u0) + (l1 - l0)
    return out


def _parts(weights, per_part: int) -> list:
    """Consecutive ranges [a, b) of indices with about ``per_part`` total weight each."""
    out, a, acc = [], 0, 0
    for i, w in enumerate(weights):
        acc += int(w)
        if acc >= per_part:
            out.append((a, i + 1)); a, acc = i + 1, 0
    if a < len(weights):
        out.append((a, len(weights)))
    return out


def _factor_part_units(sym: SymbolicLU, ct: CroutTerms, fparts) -> tuple[dict, list]:
    """The straight-line factorization of the column ranges ``fparts`` ([a, b) each), one
    function ``sioc_factor_part_k`` per range in its own unit: ({file name: C text}, prototypes)."""
    units, protos = {}, []
    for k, (a, b) in enumerate(fparts):
        name = f"sioc_factor_part_{k}"
        sig = (f"int {name}(const double* restrict J, double* restrict L, double* restrict U, "
               "const double* restrict dp, double tau)")
        body = ["  double cmax, r, piv, inv;"]
        for j in range(a, b):
            body += _factor_column_lines(sym, ct, j)
        body += ["  (void)inv; (void)r; (void)cmax;", "  return 0;", "}", ""]
        units[f"sioc_lu_f{k}.c"] = "\n".join(_FMS_PRELUDE + [sig + " {"] + body)
        protos.append(sig + ";")
    return units, protos


def c_lu_units(sym: SymbolicLU, ct: CroutTerms, part_terms: int | None = None) -> tuple[str, dict]:
    """The straight-line factorization and solve of :func:`c_factor_code` and
    :func:`c_solve_code` (the same operations in the same order, so the same bits) split into
    functions of about ``part_terms`` (default :data:`LU_PART_TERMS`) Crout terms (factorization, by columns) or nonzeros
    (solve, by columns of L and then of U), one translation unit each, for models too large
    for one inline function.  Returns (prelude for the core unit: prototypes and the
    ``sioc_factor_gen`` / ``sioc_solve_gen`` wrappers that call the parts in order,
    {file name: C text of each part})."""
    nx = sym.nx
    part_terms = LU_PART_TERMS if part_terms is None else int(part_terms)
    fparts = _parts(_column_terms(sym, ct), part_terms)
    units, protos = _factor_part_units(sym, ct, fparts)
    # solve: L forward (column order), then U backward, in parts of about part_terms updates
    steps = _solve_steps(sym)
    w = [(sym.lp[j + 1] - sym.lp[j]) if kd == "L" else (sym.up[j + 1] - sym.up[j]) for kd, j in steps]
    sparts = _parts(w, part_terms)
    for k, (a, b) in enumerate(sparts):
        name = f"sioc_solve_part_{k}"
        sig = f"void {name}(const double* restrict L, const double* restrict U, double* restrict w)"
        body = []
        for step in steps[a:b]:
            body += _solve_step_lines(sym, step)
        units[f"sioc_lu_s{k}.c"] = "\n".join(_FMS_PRELUDE + [sig + " {"] + body + ["}", ""])
        protos.append(sig + ";")
    pre = ["/* split straight-line LU (sioc.compiled.sparse.c_lu_units) */", *protos,
           "#define SIOC_FACTOR_GEN 1",
           "static int sioc_factor_gen(const double* restrict J, double* restrict L, "
           "double* restrict U, const double* restrict dp, double tau) {",
           "  int st;"]
    pre += [f"  if ((st = sioc_factor_part_{k}(J, L, U, dp, tau))) return st;" for k in range(len(fparts))]
    pre += ["  return 0;", "}",
            "#define SIOC_SOLVE_GEN 1",
            "static void sioc_solve_gen(const double* restrict L, const double* restrict U, "
            "double* restrict b, double* restrict w) {",
            "  " + " ".join(f"w[{j}] = b[{int(sym.perm[j])}];" for j in range(nx))]
    pre += [f"  sioc_solve_part_{k}(L, U, w);" for k in range(len(sparts))]
    pre += ["  " + " ".join(f"b[{int(sym.colperm[j])}] = w[{j}];" for j in range(nx)), "}", ""]
    return "\n".join(pre), units


def c_lu_head_units(sym: SymbolicLU, ct: CroutTerms, head_terms: int | None = None,
                    part_terms: int | None = None) -> tuple[str, dict, int]:
    """The leading columns 0 .. c-1 of the straight-line factorization (:func:`c_lu_units`'
    factorization parts, the same operations in the same order) with at most ``head_terms``
    (default :data:`HEAD_MAX_TERMS`) Crout terms and entries in all, for models beyond
    SPLIT_MAX_TERMS: ``sparse_factor`` (csrc/sparse.c) runs them, then the table form from
    column c on (``SIOC_FACTOR_HEAD_COLS``), so the factors are the table form's bits.  The
    solve stays the table form.  Returns (prelude for the core unit: prototypes and
    ``sioc_factor_head``, {file name: C text of each part}, c)."""
    head_terms = HEAD_MAX_TERMS if head_terms is None else int(head_terms)
    part_terms = LU_PART_TERMS if part_terms is None else int(part_terms)
    w = _column_terms(sym, ct)
    c = int(np.searchsorted(np.cumsum(w), head_terms, side="right"))
    if c == 0:
        return "", {}, 0
    fparts = _parts(w[:c], part_terms)
    units, protos = _factor_part_units(sym, ct, fparts)
    pre = [f"/* straight-line head of the LU, columns 0 .. {c - 1} (sioc.compiled.sparse.c_lu_head_units) */",
           *protos, f"#define SIOC_FACTOR_HEAD_COLS {c}",
           "static int sioc_factor_head(const double* restrict J, double* restrict L, "
           "double* restrict U, const double* restrict dp, double tau) {",
           "  int st;"]
    pre += [f"  if ((st = sioc_factor_part_{k}(J, L, U, dp, tau))) return st;" for k in range(len(fparts))]
    pre += ["  return 0;", "}", ""]
    return "\n".join(pre), units, c


def c_factor_code(sym: SymbolicLU, ct: CroutTerms) -> str:
    """``sioc_factor_gen``: the Crout factorization of :class:`CroutTerms` as straight-line
    C (every index a constant, each entry one nested fused multiply-subtract expression in
    the terms' order; the same operations as ``sparse_factor`` in csrc/sparse.c, so the
    same factors), with the same threshold test per pivot.  Without the index loads of the
    table form it runs about twice as fast on the delta robot (benchmarks/bench_delta.py)."""
    lines = _FMS_PRELUDE + [
        "#define SIOC_FACTOR_GEN 1",
        "static int sioc_factor_gen(const double* restrict J, double* restrict L, "
        "double* restrict U, const double* restrict dp, double tau) {",
        "  double cmax, r, piv, inv;"]
    for j in range(sym.nx):
        lines += _factor_column_lines(sym, ct, j)
    lines += ["  (void)inv; (void)r;", "  return 0;", "}", ""]
    return "\n".join(lines)


def c_solve_code(sym: SymbolicLU) -> str:
    """``sioc_solve_gen``: ``sparse_solve`` of csrc/sparse.c (J x = b in place by the LU of
    P J Q: gather, L forward and U backward substitution in column (push) order, scatter)
    as straight-line C with constant indices, the same operations in the same order."""
    nx = sym.nx
    lines = ["#define SIOC_SOLVE_GEN 1",
             "static void sioc_solve_gen(const double* restrict L, const double* restrict U, "
             "double* restrict b, double* restrict w) {"]
    lines.append("  " + " ".join(f"w[{j}] = b[{int(sym.perm[j])}];" for j in range(nx)))
    for step in _solve_steps(sym):
        lines += _solve_step_lines(sym, step)
    lines.append("  " + " ".join(f"b[{int(sym.colperm[j])}] = w[{j}];" for j in range(nx)))
    lines += ["}", ""]
    return "\n".join(lines)


def c_tables(pat: SparsePattern, sym: SymbolicLU, units: dict | None = None) -> str:
    """C definitions of the pattern of J and its symbolic LU (read by ``csrc/core.c``):
    SIOC_JNZ, SIOC_LNZ, SIOC_UNZ, SIOC_NT and the const int tables sioc_jp/ji (J, CCS),
    sioc_perm (row order), sioc_pcol (column order), sioc_lp/li, sioc_up/ui,
    sioc_ap/ai/asrc, the Crout terms sioc_ca/ctp/ctl/ctu (:class:`CroutTerms`; for the table
    form with at most 65535 nonzeros in L and in U, ctl/ctu as the interleaved 16-bit pairs
    sioc_ct16 instead, :data:`COMPACT_TERMS`) and, up to
    STRAIGHT_LINE_MAX_TERMS terms, the straight-line factorization and solve
    (:func:`c_factor_code`, :func:`c_solve_code`).  With ``units`` (a dict), larger models up
    to :data:`SPLIT_MAX_TERMS` get the straight-line code too, split into translation units
    added to ``units`` (:func:`c_lu_units`; compile them at :data:`LU_UNIT_OPT_LEVEL`)."""
    ct = crout_terms(sym)
    out = [f"#define SIOC_SPARSE 1\n#define SIOC_JNZ {max(1, pat.nnz)}\n",
           f"#define SIOC_LNZ {max(1, int(sym.lp[-1]))}\n#define SIOC_UNZ {max(1, int(sym.up[-1]))}\n",
           f"#define SIOC_NT {max(1, ct.terms)}\n"]
    out += [_c_array("int", "sioc_jp", pat.colptr), _c_array("int", "sioc_ji", pat.rows),
            _c_array("int", "sioc_perm", sym.perm), _c_array("int", "sioc_pcol", sym.colperm),
            _c_array("int", "sioc_lp", sym.lp), _c_array("int", "sioc_li", sym.li),
            _c_array("int", "sioc_up", sym.up), _c_array("int", "sioc_ui", sym.ui),
            _c_array("int", "sioc_ap", sym.ap), _c_array("int", "sioc_ai", sym.ai),
            _c_array("int", "sioc_asrc", sym.asrc),
            _c_array("int", "sioc_ca", ct.a), _c_array("int", "sioc_ctp", ct.tp)]
    compact = (ct.terms > STRAIGHT_LINE_MAX_TERMS and (units is None or ct.terms > SPLIT_MAX_TERMS)
               and COMPACT_TERMS and max(int(sym.lp[-1]), int(sym.up[-1])) <= 0xFFFF)
    if not compact:
        out += [_c_array("int", "sioc_ctl", ct.tl), _c_array("int", "sioc_ctu", ct.tu)]
    if ct.terms <= STRAIGHT_LINE_MAX_TERMS:
        out.append(c_factor_code(sym, ct))
        out.append(c_solve_code(sym))
    elif units is not None and ct.terms <= SPLIT_MAX_TERMS:
        pre, parts = c_lu_units(sym, ct)
        units.update(parts)
        out.append(pre)
    elif units is not None and HEAD_MAX_TERMS > 0:
        # the table form from the first column after a straight-line head
        pre, parts, _ = c_lu_head_units(sym, ct)
        units.update(parts)
        out.append(pre)
    if compact:
        # the table form's terms as interleaved 16-bit (L index, U index) pairs: one stream
        # of 4 bytes per term instead of two of 4 bytes each (the tables are what the table
        # form reads from memory; the same terms in the same order)
        pairs = np.empty(2 * ct.terms, dtype=np.int64)
        pairs[0::2], pairs[1::2] = ct.tl, ct.tu
        out.append("#define SIOC_CT16 1\n" + _c_array("unsigned short", "sioc_ct16", pairs))
    return "".join(out)


def ruiz_scale(A: np.ndarray, iters: int = 6) -> np.ndarray:
    """Symmetric Ruiz equilibration d (nx,) of a dense square A: max-abs of every row and
    column of diag(d) A diag(d) close to 1 (the same sweeps as ``sparse_scale`` in C)."""
    d = np.ones(A.shape[0])
    B = np.abs(A)
    for _ in range(iters):
        S = B * d[:, None] * d[None, :]
        r = np.maximum(S.max(axis=0), S.max(axis=1))
        d = np.where((r > 0) & np.isfinite(r), d / np.sqrt(np.where(r > 0, r, 1.0)), d)
    return d


def markowitz(pat: SparsePattern, values: np.ndarray | None = None, u: float = 0.1,
              diagonal: bool = False) -> SymbolicLU:
    """Static pivot sequence by Markowitz search with threshold partial pivoting on the
    equilibrated J at a representative point (``values``: dense nx x nx J there; None:
    structure only), the classical MA48-style analysis: at each step the entry of least
    Markowitz cost (r_i - 1)(c_j - 1) among those with |a_ij| >= u max_i |a_ij| (scaled)
    is the pivot.  Row and column orders differ, which a saddle-point J needs: the unit
    quaternion rows of J have a (nearly) singular coordinate block, so no symmetric order
    with diagonal pivots is stable (measured: |L||U| ~ 3e5 vs 4 for partial pivoting).
    O(nx^3) numpy work on a dense copy, once per model."""
    nx = pat.nx
    S = np.zeros((nx, nx), dtype=bool)
    for c in range(nx):
        S[pat.rows[pat.colptr[c]:pat.colptr[c + 1]], c] = True
    if values is None:
        V = S.astype(float)
    else:
        d = ruiz_scale(values)
        V = np.where(S, values, 0.0) * d[:, None] * d[None, :]
    V = V.copy()
    eye = np.eye(nx, dtype=bool)
    prow, pcol = np.empty(nx, dtype=np.int64), np.empty(nx, dtype=np.int64)
    lrows, ucols = [], []
    for k in range(nx):
        rc = S.sum(axis=1)
        cc = S.sum(axis=0)
        A = np.abs(V) * S
        cmax = A.max(axis=0)
        ok = S & (A >= u * cmax[None, :]) & (A > 0)
        if diagonal:
            ok &= eye
            if not ok.any():               # no diagonal passes: the largest relative one
                dv = np.where(np.diag(S), np.diag(A) / np.where(cmax > 0, cmax, 1.0), -1.0)
                if dv.max() > 0:
                    ok = eye & (np.arange(nx)[:, None] == int(np.argmax(dv)))
        if not ok.any():
            ok = S
            if not ok.any():
                raise CompilationError("the Newton matrix is structurally singular (no pivot "
                                       f"left at step {k} of {nx})")
        cost = np.where(ok, (rc[:, None] - 1) * (cc[None, :] - 1), np.iinfo(np.int64).max)
        best = cost.min()
        cand = np.argwhere(cost == best)
        # tie-break: the largest scaled entry relative to its column
        rel = A[cand[:, 0], cand[:, 1]] / np.where(cmax[cand[:, 1]] > 0, cmax[cand[:, 1]], 1.0)
        p, q = (int(v) for v in cand[int(np.argmax(rel))])
        R = np.flatnonzero(S[:, q])
        C = np.flatnonzero(S[p, :])
        Ro = R[R != p]
        Co = C[C != q]
        if V[p, q] != 0.0 and len(Ro) and len(Co):
            V[np.ix_(Ro, Co)] -= np.outer(V[Ro, q] / V[p, q], V[p, Co])
        S[np.ix_(Ro, Co)] = True
        prow[k], pcol[k] = p, q
        lrows.append(Ro)
        ucols.append(C)
        S[p, :] = False
        S[:, q] = False
        V[p, :] = 0.0
        V[:, q] = 0.0
    return _tables_from_sequence(pat, prow, pcol, lrows, ucols,
                                 "diagonal markowitz" if diagonal else "markowitz")


def _tables_from_sequence(pat, prow, pcol, lrows, ucols, ordering) -> SymbolicLU:
    nx = pat.nx
    posr = np.empty(nx, dtype=np.int64); posr[prow] = np.arange(nx)
    posc = np.empty(nx, dtype=np.int64); posc[pcol] = np.arange(nx)
    lp = np.zeros(nx + 1, dtype=np.int64)
    li = []
    for k in range(nx):
        rows = sorted(int(posr[i]) for i in lrows[k])
        li += rows
        lp[k + 1] = lp[k] + len(rows)
    ucol_rows: list[list[int]] = [[] for _ in range(nx)]
    for k in range(nx):
        for j in ucols[k]:
            ucol_rows[int(posc[j])].append(k)
    up = np.zeros(nx + 1, dtype=np.int64)
    ui = []
    for j in range(nx):
        rows = sorted(ucol_rows[j])
        if not rows or rows[-1] != j:
            raise CompilationError("internal: U column without its diagonal")
        ui += rows
        up[j + 1] = up[j] + len(rows)
    ap = np.zeros(nx + 1, dtype=np.int64)
    ai, asrc = [], []
    for j in range(nx):
        c = int(pcol[j])
        ent = sorted((int(posr[pat.rows[e]]), e) for e in range(pat.colptr[c], pat.colptr[c + 1]))
        ai += [r for r, _ in ent]
        asrc += [e for _, e in ent]
        ap[j + 1] = ap[j] + len(ent)
    return SymbolicLU(nx, np.asarray(prow), lp, np.asarray(li, dtype=np.int64), up,
                      np.asarray(ui, dtype=np.int64), ap, np.asarray(ai, dtype=np.int64),
                      np.asarray(asrc, dtype=np.int64), ordering, np.asarray(pcol))


def diagonal_markowitz(pat: SparsePattern, samples, u: float = 1e-5) -> SymbolicLU:
    """Symmetric static pivot sequence: at each step, among the diagonal entries that pass
    the threshold test |a_jj| >= u max_i |a_ij| on the equilibrated J at *every* sample
    (dense nx x nx values at a few configurations), the one of least degree (minimum
    degree; ties to the lowest index); when none passes at all samples, the one with the
    best worst-case ratio.  Several samples (q0 and perturbations of it) keep pivots that
    vanish at one configuration out: a quaternion coordinate's mass entry is zero at the
    identity orientation, a planar loop's last multipliers have a zero Schur complement.

    Cost: each elimination updates only the rows and columns of the pivot's neighbours
    (their degrees, column maxima and threshold ratios are recomputed, eliminated rows and
    columns are zeroed in place), O(nx * number of neighbours) numpy work per step, so
    the analysis grows with nx times the fill instead of nx^3 (benchmarks/bench_compile.py,
    loaded machine: chain of 32 1.7-5.8 s -> 0.1-0.2 s, chain of 64 14.0 s -> 0.5-0.7 s).  The sequence is the one of
    :func:`diagonal_markowitz_dense` (same arithmetic on the same entries; checked in
    tests/test_sparse_solve.py)."""
    nx = pat.nx
    S = np.zeros((nx, nx), dtype=bool)
    for c in range(nx):
        S[pat.rows[pat.colptr[c]:pat.colptr[c + 1]], c] = True
    S |= S.T
    Vs = []
    for A in samples:
        d = ruiz_scale(A)
        Vs.append(np.where(S, A, 0.0) * d[:, None] * d[None, :])
    K = len(Vs)
    V = np.stack(Vs) if Vs else np.zeros((0, nx, nx))
    alive = np.ones(nx, dtype=bool)
    diag_s = np.diagonal(S).copy()
    deg = S.sum(axis=1)
    worst = np.full(nx, np.inf)

    def refresh(cols):
        """Threshold ratio (worst over samples) of the columns ``cols`` (eliminated rows
        and columns of V are zero, so the max runs over the active submatrix)."""
        if not K:
            worst[cols] = np.where(diag_s[cols], np.inf, 0.0)
            return
        blk = np.abs(V[:, :, cols])                       # (K, nx, len(cols))
        dv = blk[:, cols, np.arange(len(cols))].copy()    # |a_jj|
        blk[:, cols, np.arange(len(cols))] = 0.0
        cmax = blk.max(axis=1)
        ratio = np.where(cmax > 0, dv / np.where(cmax > 0, cmax, 1.0), np.where(dv > 0, np.inf, 0.0))
        worst[cols] = ratio.min(axis=0)

    refresh(np.arange(nx))
    seq = []
    for _ in range(nx):
        ok = alive & diag_s & (worst >= u)
        if ok.any():
            idx = np.flatnonzero(ok)
            j = int(idx[np.argmin(deg[idx])])
        else:
            cand = np.where(alive & diag_s, worst, -1.0)
            if cand.max() < 0:
                k = int(alive.sum())
                raise CompilationError("the Newton matrix has no static diagonal pivot left "
                                       f"({k} of {nx} rows remain): structurally singular J")
            j = int(np.argmax(cand))
        nb = np.flatnonzero(S[:, j] & alive)
        nb = nb[nb != j]
        if K and len(nb):
            piv = V[:, j, j]
            piv = np.where(piv != 0.0, piv, 1.0)
            V[:, nb[:, None], nb[None, :]] -= (V[:, nb, j] / piv[:, None])[:, :, None] * V[:, j, nb][:, None, :]
        S[np.ix_(nb, nb)] = True
        seq.append(j)
        alive[j] = False
        S[j, :] = False
        S[:, j] = False
        if K:
            V[:, j, :] = 0.0
            V[:, :, j] = 0.0
        if len(nb):
            diag_s[nb] = True
            deg[nb] = S[nb].sum(axis=1)
            refresh(nb)
    return symbolic_lu(pat, np.asarray(seq, dtype=np.int64), "diagonal markowitz")


def diagonal_markowitz_dense(pat: SparsePattern, samples, u: float = 1e-5) -> SymbolicLU:
    """The reference implementation of :func:`diagonal_markowitz` on the dense active
    submatrix (compacted as it shrinks, about nx^3 / 3 numpy work per sample); kept for
    the tests.  Symmetric static pivot sequence: at each step, among the diagonal entries that pass
    the threshold test |a_jj| >= u max_i |a_ij| on the equilibrated J at *every* sample
    (dense nx x nx values at a few configurations), the one of least degree (minimum
    degree); when none passes at all samples, the one with the best worst-case ratio.
    Several samples (q0 and perturbations of it) keep pivots that vanish at one
    configuration out: a quaternion coordinate's mass entry is zero at the identity
    orientation, a planar loop's last multipliers have a zero Schur complement.  The
    active submatrix is compacted as it shrinks (about nx^3 / 3 numpy work per sample)."""
    nx = pat.nx
    S = np.zeros((nx, nx), dtype=bool)
    for c in range(nx):
        S[pat.rows[pat.colptr[c]:pat.colptr[c + 1]], c] = True
    S |= S.T
    Vs = []
    for A in samples:
        d = ruiz_scale(A)
        Vs.append(np.where(S, A, 0.0) * d[:, None] * d[None, :])
    V = np.stack(Vs) if Vs else np.zeros((0, nx, nx))
    alive = np.arange(nx)                 # original index of each active row/col
    seq = []
    while len(alive):
        k = len(alive)
        deg = S.sum(axis=1)
        diag_s = np.diagonal(S).copy()
        if len(V):
            Aabs = np.abs(V)
            off = Aabs.copy()
            idx = np.arange(k)
            off[:, idx, idx] = 0.0
            cmax = off.max(axis=1)        # (K, k) column max below/above the diagonal
            dv = Aabs[:, idx, idx]
            ratio = np.where(cmax > 0, dv / np.where(cmax > 0, cmax, 1.0), np.where(dv > 0, np.inf, 0.0))
            worst = ratio.min(axis=0)
        else:
            worst = np.where(diag_s, np.inf, 0.0)
        ok = diag_s & (worst >= u)
        if ok.any():
            j = int(np.flatnonzero(ok)[np.argmin(deg[ok])])
        else:
            cand = np.where(diag_s, worst, -1.0)
            if cand.max() < 0:
                raise CompilationError("the Newton matrix has no static diagonal pivot left "
                                       f"({k} of {nx} rows remain): structurally singular J")
            j = int(np.argmax(cand))
        nb = np.flatnonzero(S[:, j])
        nb = nb[nb != j]
        if len(V) and len(nb):
            piv = V[:, j, j]
            piv = np.where(piv != 0.0, piv, 1.0)
            V[:, nb[:, None], nb[None, :]] -= (V[:, nb, j] / piv[:, None])[:, :, None] * V[:, j, nb][:, None, :]
        S[np.ix_(nb, nb)] = True
        seq.append(int(alive[j]))
        keep = np.ones(k, dtype=bool); keep[j] = False
        S = S[np.ix_(keep, keep)]
        if len(V):
            V = V[:, keep][:, :, keep]
        alive = alive[keep]
    return symbolic_lu(pat, np.asarray(seq, dtype=np.int64), "diagonal markowitz")
