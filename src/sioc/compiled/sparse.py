"""Compile-time analysis of the sparse Newton matrix J (paper eq 34) for the C core.

Once per model: the sparsity pattern of J (CasADi, compressed column storage), a
fill-reducing symmetric ordering with *static* diagonal pivots, and the symbolic LU
pattern of the permuted matrix, emitted as C (:func:`c_tables`).  At each Newton iteration
the C core (``csrc/sparse.c``, ``sparse_factor``) refactorizes numerically on this pattern
without allocation and checks every static pivot against its column; a small pivot sends
that iteration to the dense partial-pivoting LU (counted as a fallback).

The numeric factorization is emitted in two forms, the same operations in the same order
(the same bits): straight-line C with constant indices (:func:`c_straight_line`: the whole
LU of models up to :data:`SPLIT_MAX_TERMS` Crout terms, inline or in units of their own;
beyond, the leading columns up to :data:`HEAD_MAX_TERMS` terms) and the Crout term tables
(:func:`crout_terms`) for the columns after those (:func:`straight_line_columns`).  Where the
straight-line code covers everything the tables are emitted for the diagnostics build only
(``SIOC_DIAGNOSTICS``: the comparison of the forms, ``benchmarks/bench_lu_forms.py``).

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
    mass-matrix entries (~M/eta), multiplier pivots Schur complements.  An unsymmetric
    Markowitz sequence (threshold partial pivoting, MA48-style; removed) had less fill (chain
    of 8: 1321 vs 1618 nonzeros) but pivoted on constraint-gradient entries such as 2 e_i of a unit quaternion, which vanish
    when the body turns (Panda: every factorization fell back).  The price of diagonal
    pivots is growth at the quaternion rows, whose coordinate block is singular along e:
    scaled pivot / column ratios down to 1.7e-5 and |L||U| ~ 3e5 against 4 for partial
    pivoting (chain of 4), a relative backward error ~3e-11, harmless for Newton (the
    root is set by F); hence the C threshold SIOC_PIVOT_TAU 1e-8 on the equilibrated
    matrix, which still catches a vanishing pivot (and falls back to dense LU)."""
    if not len(samples):
        return symbolic_lu(pat, minimum_degree(pat), "minimum degree")
    return diagonal_markowitz(pat, samples)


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
    ascending elimination step k (the order of the left-looking scatter algorithm this form
    replaced).  The dot-product form has no scatter into a work vector, so the only
    dependencies are those of the elimination itself and independent entries overlap in the
    processor.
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


# The two forms of the numeric factorization the library runs (module docstring): the
# straight-line form (every index a constant, :func:`straight_line_columns` columns of it)
# and the term tables (``sparse_factor_tab`` of csrc/sparse.c) for the columns after them.
# Both give the same bits (the same operations in the same order, every multiply-subtract an
# explicit fma).

#: largest number of Crout terms for which the whole factorization and solve are emitted as
#: straight-line C inline in the core unit; larger models split it into units (below)
STRAIGHT_LINE_MAX_TERMS = 12000


#: Crout terms per generated function of the split straight-line LU of larger models: each
#: part is its own translation unit, compiled in parallel at :data:`LU_UNIT_OPT_LEVEL` (gcc's
#: time on one straight-line function grows faster than its length)
LU_PART_TERMS = 6000

#: largest number of Crout terms for which the split straight-line LU is emitted; beyond it the
#: term tables.  The straight-line code is about 28 bytes of machine code per term: beyond
#: ~40k terms (~1 MB, twice this machine's 512 kB L2 per core) it no longer stays in cache
#: between the iterations, where the model code runs too, and the table form (indices streamed
#: in order) is faster inside the iteration although it is ~2x slower in a tight loop; gcc's
#: time grows with the straight-line code too.  Measurements: docs/performance.md ("LU forms").
SPLIT_MAX_TERMS = 40000

#: beyond SPLIT_MAX_TERMS, the leading columns of the factorization up to this many Crout terms
#: are still emitted as split straight-line units (the "head"), and the table form continues
#: from the first column after them; 0: the table form throughout.  Inside the IOC iteration
#: the head's code does not stay in cache (the sensitivity and QP code run between two
#: factorizations), so it gains little there (docs/performance.md, "LU forms").
HEAD_MAX_TERMS = 30000

#: the table form reads its terms as interleaved (L index, U index) pairs, 16-bit where L and
#: U have at most this many nonzeros each (4 bytes per term), else 32-bit
CT16_MAX_NNZ = 0xFFFF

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
    """Straight-line C of column j of the Crout factorization: each entry one nested fused
    multiply-subtract expression over its terms in order, then the threshold test of the pivot
    (the operations of ``sparse_factor_tab`` in csrc/sparse.c with constant indices)."""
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
    """Straight-line C of one column step of the solve (``sparse_solve_tab`` of csrc/sparse.c)."""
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


def straight_line_columns(sym: SymbolicLU, ct: CroutTerms, split: bool = True) -> tuple[int, bool]:
    """(c, in units): the factorization's columns 0 .. c-1 are straight-line code, the others
    the table form (``c == nx``: the solve is straight-line too).  Up to
    :data:`STRAIGHT_LINE_MAX_TERMS` Crout terms everything, inline in the core unit; else, where
    the library takes extra units (``split``), everything up to :data:`SPLIT_MAX_TERMS` and
    beyond it the columns of the first :data:`HEAD_MAX_TERMS` terms, in units of about
    :data:`LU_PART_TERMS`; else nothing."""
    if ct.terms <= STRAIGHT_LINE_MAX_TERMS:
        return sym.nx, False
    if not split:
        return 0, False
    if ct.terms <= SPLIT_MAX_TERMS:
        return sym.nx, True
    if HEAD_MAX_TERMS <= 0:
        return 0, True
    return int(np.searchsorted(np.cumsum(_column_terms(sym, ct)), HEAD_MAX_TERMS, side="right")), True


def c_straight_line(sym: SymbolicLU, ct: CroutTerms, cols: int, split: bool) -> tuple[str, dict]:
    """The straight-line form of columns 0 .. cols-1 of the factorization (``sioc_factor_gen``,
    ``SIOC_FACTOR_GEN_COLS``) and, when ``cols == nx``, of the solve (``sioc_solve_gen``,
    ``SIOC_SOLVE_GEN``; gather, L forward and U backward substitution in column order, scatter),
    the operations of the table form in the same order (so the same bits) with constant indices.
    ``split``: as functions of about :data:`LU_PART_TERMS` terms (factorization, by columns) or
    updates (solve) in translation units of their own, which the returned wrappers call in order.
    Returns (C text for the core unit, {unit file name: C text})."""
    nx = sym.nx
    if cols <= 0:
        return "", {}
    full = cols == nx
    fsig = ("(const double* restrict J, double* restrict L, double* restrict U, "
            "const double* restrict dp, double tau)")
    ssig = "(const double* restrict L, const double* restrict U, double* restrict w)"
    gather = "  " + " ".join(f"w[{j}] = b[{int(sym.perm[j])}];" for j in range(nx))
    scatter = "  " + " ".join(f"b[{int(sym.colperm[j])}] = w[{j}];" for j in range(nx))
    head = [f"/* straight-line LU, columns 0 .. {cols - 1} (sioc.compiled.sparse.c_straight_line) */",
            f"#define SIOC_FACTOR_GEN_COLS {cols}"] + (["#define SIOC_SOLVE_GEN 1"] if full else [])
    fdecl = "static int sioc_factor_gen" + fsig + " {"
    sdecl = ("static void sioc_solve_gen(const double* restrict L, const double* restrict U, "
             "double* restrict b, double* restrict w) {")
    if not split:
        lines = _FMS_PRELUDE + head + [fdecl, "  double cmax, r, piv, inv;"]
        for j in range(cols):
            lines += _factor_column_lines(sym, ct, j)
        lines += ["  (void)inv; (void)r;", "  return 0;", "}"]
        if full:
            lines += [sdecl, gather]
            for step in _solve_steps(sym):
                lines += _solve_step_lines(sym, step)
            lines += [scatter, "}"]
        return "\n".join(lines) + "\n", {}
    units, protos = {}, []
    fparts = _parts(_column_terms(sym, ct)[:cols], LU_PART_TERMS)
    for k, (a, b) in enumerate(fparts):
        body = ["  double cmax, r, piv, inv;"]
        for j in range(a, b):
            body += _factor_column_lines(sym, ct, j)
        body += ["  (void)inv; (void)r; (void)cmax;", "  return 0;", "}", ""]
        sig = f"int sioc_factor_part_{k}" + fsig
        units[f"sioc_lu_f{k}.c"] = "\n".join(_FMS_PRELUDE + [sig + " {"] + body)
        protos.append(sig + ";")
    sparts = []
    if full:
        steps = _solve_steps(sym)
        w = [(sym.lp[j + 1] - sym.lp[j]) if kd == "L" else (sym.up[j + 1] - sym.up[j]) for kd, j in steps]
        sparts = _parts(w, LU_PART_TERMS)
        for k, (a, b) in enumerate(sparts):
            body = []
            for step in steps[a:b]:
                body += _solve_step_lines(sym, step)
            sig = f"void sioc_solve_part_{k}" + ssig
            units[f"sioc_lu_s{k}.c"] = "\n".join(_FMS_PRELUDE + [sig + " {"] + body + ["}", ""])
            protos.append(sig + ";")
    lines = head + protos + [fdecl, "  int st;"]
    lines += [f"  if ((st = sioc_factor_part_{k}(J, L, U, dp, tau))) return st;" for k in range(len(fparts))]
    lines += ["  return 0;", "}"]
    if full:
        lines += [sdecl, gather] + [f"  sioc_solve_part_{k}(L, U, w);" for k in range(len(sparts))]
        lines += [scatter, "}"]
    return "\n".join(lines) + "\n", units


def c_tables(pat: SparsePattern, sym: SymbolicLU, units: dict | None = None) -> str:
    """C definitions of the pattern of J and its LU (read by csrc/sparse.c): SIOC_JNZ, SIOC_LNZ,
    SIOC_UNZ and the const int tables sioc_jp/ji (J, CCS), sioc_perm (row order), sioc_pcol
    (column order), sioc_lp/li (L), sioc_up/ui (U); the straight-line form of the leading
    :func:`straight_line_columns` columns (:func:`c_straight_line`; with ``units``, a dict,
    larger models get it in translation units added to ``units``: compile them at
    :data:`LU_UNIT_OPT_LEVEL`) and the term tables of the table form (``SIOC_CT_TABLES``:
    sioc_ca, sioc_ctp and the pairs sioc_ct of :class:`CroutTerms`) where it runs the other
    columns; where it runs none, the tables only in the diagnostics build (``SIOC_DIAGNOSTICS``,
    for the comparison of the two forms)."""
    ct = crout_terms(sym)
    out = [f"#define SIOC_JNZ {max(1, pat.nnz)}\n",
           f"#define SIOC_LNZ {max(1, int(sym.lp[-1]))}\n#define SIOC_UNZ {max(1, int(sym.up[-1]))}\n"]
    out += [_c_array("int", "sioc_jp", pat.colptr), _c_array("int", "sioc_ji", pat.rows),
            _c_array("int", "sioc_perm", sym.perm), _c_array("int", "sioc_pcol", sym.colperm),
            _c_array("int", "sioc_lp", sym.lp), _c_array("int", "sioc_li", sym.li),
            _c_array("int", "sioc_up", sym.up), _c_array("int", "sioc_ui", sym.ui)]
    cols, split = straight_line_columns(sym, ct, units is not None)
    code, parts = c_straight_line(sym, ct, cols, split)
    if units is not None:
        units.update(parts)
    out.append(code)
    pairs = np.empty(2 * ct.terms, dtype=np.int64)
    pairs[0::2], pairs[1::2] = ct.tl, ct.tu
    short = max(int(sym.lp[-1]), int(sym.up[-1])) <= CT16_MAX_NNZ
    tables = ("#define SIOC_CT_TABLES 1\n" + _c_array("int", "sioc_ca", ct.a) + _c_array("int", "sioc_ctp", ct.tp)
              + _c_array("unsigned short" if short else "int", "sioc_ct", pairs))
    out.append(tables if cols < sym.nx else "#ifdef SIOC_DIAGNOSTICS\n" + tables + "#endif\n")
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
