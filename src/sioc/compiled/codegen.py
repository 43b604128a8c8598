"""Generated model code split into translation units that stay small as the model grows.

The C core (``csrc/core.c``) calls five generated functions with CasADi's calling
convention ``f(const double** arg, double** res, long long* iw, double* w, int mem)``:
``sioc_gen_newton`` (F of eq 30 and the nonzeros of J, eq 34), ``sioc_gen_momentum``,
``sioc_gen_inputs`` (dense A, W), ``sioc_gen_output`` (dense y, dy/dq) and ``sioc_gen_phi``.
This module emits them so that the work of gcc grows about linearly with the model:

* **The Newton residual in blocks of bodies.**  The columns of J (and the same entries of
  F: f1 rows go with the coordinates, f3 rows with their multipliers) are grouped by body -
  a coordinate column by its body, a multiplier column by the last body its constraint row
  acts on - and the groups are cut into blocks of about :data:`NEWTON_UNIT_JNZ` nonzeros of
  J.  Each block is one CasADi function (own common-subexpression elimination) in its own
  translation unit; ``sioc_gen_newton`` is a small hand-made C wrapper that calls the blocks
  with their output pointers offset into F and J.  gcc's time on one straight-line function
  grows faster than its length; bounded blocks, compiled in parallel, keep it linear.  A
  model whose J has fewer nonzeros than that is one function, generated as before.
* **Sparse outputs scattered into the dense arrays.**  A (n x m), W (n x d) and dy/dq
  (r x n) are mostly zero; they are generated on their sparsity pattern and a wrapper
  clears the dense array and scatters the nonzeros (a table), instead of one generated
  store per zero (O(N^2) code for the chain).
* **Shared per-shape code for large models** (Newton matrix with more than
  ``functions.SHARED_MIN_JNZ`` nonzeros).  Straight-line code of the whole model grows with
  it (the 64-link chain's F, J: 1.6 MB of machine code, evicted from the caches between two
  IOC iterations and 4.6x slower there than in a tight loop).  F is instead a sum of pieces,
  one per body and one per owner of constraint rows (``CompiledModel.step_pieces``), and the
  momentum, the constraint rows and the outputs are split by rows the same way; pieces with
  the same operations up to the values of constants (identical links, joints of one kind
  and layout) share one generated function that takes the constants as an input
  (:func:`_signature`, :func:`_parametric`: CasADi's instruction list replayed, checked to
  the bit against each piece's own function at compile time), and a loop over the pieces
  gathers each one's inputs, calls its shape's function and adds its rows and Jacobian
  entries in (:func:`_shared`).  The code is then the size of a few pieces: the 64-link chain
  has 192 Newton pieces of 5 shapes.  The sums run in another order than the straight-line
  code's (last bits differ, trajectories equal to 1e-12: ``tests/test_shared_newton.py``).
* **Sharing.**  The output unit is separate from the others, so a model and its copy with
  posture outputs (:func:`sioc.controllers.ioc.with_posture_outputs`) generate the same
  Newton / momentum / inputs / Phi units, whose objects :mod:`sioc.compiled.cbuild` caches
  and links again instead of compiling them again.

The wrappers keep the symbol names, signatures and ``*_SZ_*`` size macros the core reads, so
``csrc/core.c`` and :mod:`sioc.compiled.binder` are unchanged by the split.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["NEWTON_UNIT_JNZ", "GeneratedCode", "column_blocks", "generate_step_code", "generate_output_code",
           "merge"]

#: Target number of nonzeros of J per generated Newton block (one translation unit each).
#: Blocks change neither the values (bit-identical F, J for the chain of 16) nor the evaluation
#: time (21.2 vs 21.3 us, chain of 16).  gcc -Og CPU time of the Newton code, measured
#: (/tmp one-off, load 6, noisy to +-20 %): chain of 64, one function 26.6 s (0.18 ms per line,
#: growing with the function), blocks of 2000 nonzeros (5 units of 30000 lines) 12.6 s, of 500
#: 22.6 s; chain of 32: 9.7 s, 6.0 s (2 units), 1500: 6.2 s (3 units).  Blocks of 6-8 bodies
#: came out slow for a reason not found (chain of 16 in 2 blocks: 7.0 s against 2.8 s).
NEWTON_UNIT_JNZ = 2000

_CG_OPTS = {"with_header": False, "casadi_int": "long long int"}


@dataclass
class GeneratedCode:
    """The generated translation units and what the core TU needs to call them.

    ``units``: file name -> C text of each generated unit; ``core_prelude``: prototypes,
    wrappers and ``*_SZ_*`` macros for the core translation unit; ``newton_blocks``: the
    column blocks of J (one array of column indices each)."""

    units: dict = field(default_factory=dict)
    core_prelude: str = ""
    newton_blocks: list = field(default_factory=list)
    #: functions made of shared per-shape code (:func:`_shared`): name -> (shapes, pieces,
    #: the wrapper's (sz_arg, sz_res, sz_iw, sz_w))
    shared: dict = field(default_factory=dict)
    #: the pattern of J the Newton code writes (casadi.Sparsity)
    jacobian: object = None

    @property
    def newton_shapes(self) -> int:
        """Shapes of the shared Newton code (0: straight-line F, J)."""
        return self.shared.get("sioc_gen_newton", (0, 0))[0]

    @property
    def newton_pieces(self) -> int:
        return self.shared.get("sioc_gen_newton", (0, 0))[1]


def _dump(unit: str, funcs) -> str:
    """C text of ``funcs`` for translation unit ``unit`` (CasADi names its exported helpers
    after the file, so every unit gets its own prefix)."""
    import casadi as cs
    cg = cs.CodeGenerator(unit, dict(_CG_OPTS))
    for f in funcs:
        cg.add(f)
    return cg.dump()


def _proto(name: str) -> str:
    return (f"int {name}(const double** arg, double** res, long long int* iw, double* w, "
            "int mem);\n")


def _sizes(name: str, sz_arg: int, sz_res: int, sz_iw: int, sz_w: int) -> str:
    up = name.upper()
    return (f"#define {up}_SZ_ARG {max(1, sz_arg)}\n#define {up}_SZ_RES {max(1, sz_res)}\n"
            f"#define {up}_SZ_IW {max(1, sz_iw)}\n#define {up}_SZ_W {max(1, sz_w)}\n")


def _fsizes(f) -> tuple[int, int, int, int]:
    return int(f.sz_arg()), int(f.sz_res()), int(f.sz_iw()), int(f.sz_w())


def _int_table(name: str, vals) -> str:
    vals = [int(v) for v in vals] or [0]
    return f"static const int {name}[{len(vals)}] = {{{','.join(map(str, vals))}}};\n"


def column_blocks(colptr: np.ndarray, rows: np.ndarray, n: int, target_nnz: int) -> list[np.ndarray]:
    """Columns of J (nx = len(colptr) - 1) grouped into blocks of bodies with about
    ``target_nnz`` nonzeros each.

    A coordinate column c < n belongs to body c // 7; a multiplier column to the last body
    whose coordinates its constraint row involves (rows of J's column below n).  Bodies are
    taken in order and a block is closed, at a body boundary, once it holds its share of
    the nonzeros; every column is in exactly one block, blocks are sorted column arrays."""
    colptr = np.asarray(colptr, dtype=np.int64)
    rows = np.asarray(rows, dtype=np.int64)
    nx = len(colptr) - 1
    per = 7 if n % 7 == 0 else 1
    key = np.empty(nx, dtype=np.int64)
    for c in range(nx):
        if c < n:
            key[c] = c // per
        else:
            r = rows[colptr[c]:colptr[c + 1]]
            r = r[r < n]
            key[c] = int(r.max()) // per if len(r) else 0
    order = np.lexsort((np.arange(nx), key))
    nnz = np.diff(colptr)
    total = int(nnz.sum())
    k = max(1, int(round(total / max(1, target_nnz))))
    goal = total / k
    blocks, cur, acc = [], [], 0
    for i, c in enumerate(order):
        cur.append(int(c))
        acc += int(nnz[c])
        end_of_body = i + 1 == nx or key[order[i + 1]] != key[c]
        if end_of_body and len(blocks) < k - 1 and acc >= goal * (len(blocks) + 1):
            blocks.append(np.asarray(sorted(cur), dtype=np.int64))
            cur = []
    if cur:
        blocks.append(np.asarray(sorted(cur), dtype=np.int64))
    return blocks


def _runs(cols: np.ndarray) -> list[tuple[int, int]]:
    """Maximal ranges [a, b) of consecutive integers in the sorted array ``cols``."""
    out = []
    a = prev = int(cols[0])
    for c in cols[1:]:
        c = int(c)
        if c != prev + 1:
            out.append((a, prev + 1))
            a = c
        prev = c
    out.append((a, prev + 1))
    return out


def _newton(sx_in, F, J, opts, target_nnz, code: GeneratedCode) -> None:
    """Units and wrapper of sioc_gen_newton(arg) -> (F (nx,), nonzeros of J (jnz,))."""
    import casadi as cs
    sp = J.sparsity()
    colptr = np.asarray(sp.colind(), dtype=np.int64)
    rows = np.asarray(sp.row(), dtype=np.int64)
    n = int(sx_in[0].numel())
    blocks = column_blocks(colptr, rows, n, target_nnz)
    code.newton_blocks = blocks
    if len(blocks) == 1:          # small model: one function, as it always was
        f = cs.Function("sioc_gen_newton", sx_in, [F, J], opts)
        code.units["gen_newton.c"] = _dump("sioc_gen_newton.c", [f])
        code.core_prelude += _proto("sioc_gen_newton") + _sizes("sioc_gen_newton", *_fsizes(f))
        return
    Jnz = J.nz[:]
    sizes = np.zeros(4, dtype=np.int64)
    calls = []
    for b, cols in enumerate(blocks):
        name = f"sioc_gen_newton_b{b}"
        outs, ptrs = [], []
        for a, e in _runs(cols):
            outs += [cs.densify(F[a:e]), Jnz[int(colptr[a]):int(colptr[e])]]
            ptrs += [f"F ? F + {a} : 0", f"J ? J + {int(colptr[a])} : 0"]
        f = cs.Function(name, sx_in, outs, opts)
        code.units[f"gen_newton_b{b}.c"] = _dump(f"sioc_gen_newton_b{b}.c", [f])
        sizes = np.maximum(sizes, _fsizes(f))
        code.core_prelude += _proto(name)
        sets = " ".join(f"r[{i}] = {p};" for i, p in enumerate(ptrs))
        calls.append(f"  {sets}\n  if ({name}(arg, r, iw, w, mem)) return 1;\n")
    sz_arg, sz_res, sz_iw, sz_w = (int(v) for v in sizes)
    code.core_prelude += (
        _sizes("sioc_gen_newton", sz_arg, 2, sz_iw, sz_w)
        + f"/* F and J (eq 30, 34) from {len(blocks)} blocks of bodies (sioc.compiled.codegen) */\n"
        + "static int sioc_gen_newton(const double** arg, double** res, long long int* iw, double* w,"
        + " int mem) {\n"
        + f"  double* r[{max(1, sz_res)}];\n  double* F = res[0]; double* J = res[1];\n"
        + "".join(calls) + "  return 0;\n}\n")


def _signature(f) -> tuple[tuple, list]:
    """The operation sequence of the SX function ``f`` without its constants, and the
    constants in the order they are loaded.  Two functions with the same signature compute
    the same operations on their inputs and constants (CasADi's instruction list: opcode,
    work-vector operands, destination)."""
    import casadi as cs
    ops, consts = [], []
    for k in range(f.n_instructions()):
        op = int(f.instruction_id(k))
        if op == cs.OP_CONST:
            consts.append(float(f.instruction_constant(k)))
            ops.append((op, (), tuple(f.instruction_output(k))))
        else:
            ops.append((op, tuple(f.instruction_input(k)), tuple(f.instruction_output(k))))
    shape = tuple((f.nnz_in(i),) for i in range(f.n_in())) + tuple((f.nnz_out(i),) for i in range(f.n_out()))
    return (shape, tuple(ops)), consts


def _parametric(f, nconst: int, name: str, opts):
    """``f``'s operations replayed with its constants as a second input p (nconst,): a
    function (z, p) -> outputs of ``f`` that equals ``f`` bit for bit when p holds ``f``'s
    constants (:func:`_signature` order), and any function of the same signature with its
    own constants.  None if ``f`` holds an operation that is not unary or binary."""
    import casadi as cs
    z = cs.SX.sym("z", f.nnz_in(0))
    p = cs.SX.sym("p", nconst)
    work: dict = {}
    outs = [[cs.SX(0)] * f.nnz_out(i) for i in range(f.n_out())]
    ci = 0
    for k in range(f.n_instructions()):
        op = int(f.instruction_id(k))
        a = f.instruction_input(k)
        o = f.instruction_output(k)
        if op == cs.OP_CONST:
            work[o[0]] = p[ci]
            ci += 1
        elif op == cs.OP_INPUT:
            if a[0] != 0:
                return None
            work[o[0]] = z[a[1]]
        elif op == cs.OP_OUTPUT:
            outs[o[0]][o[1]] = work[a[0]]
        elif op == cs.OP_PARAMETER or len(a) not in (1, 2):
            return None
        elif len(a) == 1:
            work[o[0]] = cs.SX.unary(op, work[a[0]])
        else:
            work[o[0]] = cs.SX.binary(op, work[a[0]], work[a[1]])
    return cs.Function(name, [z, p], [cs.vertcat(*v) if v else cs.SX(0, 1) for v in outs], opts)


def _shared(fname: str, sx_in, pieces, nrows: int, jac_input: int | None, opts, code: GeneratedCode,
            tag: str):
    """Unit ``gen_{tag}.c`` defining ``fname(arg, res, iw, w, mem)`` as the sum of ``pieces``
    (``[(rows, expr), ...]``, exprs over the inputs ``sx_in``): res[0] (nrows,) = the pieces
    added into their rows and, when ``jac_input`` is an index into ``sx_in``, res[1] = the
    nonzeros of the Jacobian with respect to that input on the union of the pieces' patterns.

    One generated function per distinct piece shape (:func:`_signature`: the same operations
    up to the values of constants, which become an input, :func:`_parametric`) and a loop
    over the pieces that gathers each one's inputs, calls its shape's function with its own
    constants and adds its rows and Jacobian entries in (a piece's rows may overlap another's).
    The machine code stays the size of a few pieces however many bodies the model has.
    Returns the Jacobian's pattern (casadi.Sparsity; a 0 x 0 one without ``jac_input``), or
    None when a piece cannot be made parametric (the caller generates straight-line code)."""
    import casadi as cs
    z = cs.vertcat(*sx_in)
    prims = [z[i] for i in range(z.numel())]
    pos = {e.element_hash(): i for i, e in enumerate(prims)}
    offs = np.cumsum([0] + [int(v.numel()) for v in sx_in])
    j0, nj_cols = ((int(offs[jac_input]), int(sx_in[jac_input].numel())) if jac_input is not None
                   else (0, 0))
    shapes: dict = {}
    instances = []
    for rows, expr in pieces:
        idx = sorted(pos[e.element_hash()] for e in cs.symvar(expr))
        zl = cs.vertcat(*[prims[i] for i in idx]) if idx else cs.SX(0, 1)
        outs, entries = [cs.densify(expr)], []
        if jac_input is not None:
            xl = [i for i in idx if j0 <= i < j0 + nj_cols]
            Jl = cs.sparsify(cs.jacobian(expr, cs.vertcat(*[prims[i] for i in xl]) if xl else cs.SX(0, 1)))
            rr, cc = Jl.sparsity().get_triplet()
            entries = [(rows[a], xl[b] - j0) for a, b in zip(rr, cc)]
            outs.append(Jl.nz[:] if Jl.nnz() else cs.SX(0, 1))
        f = cs.Function("piece", [zl], outs, opts)
        sig, consts = _signature(f)
        if not all(np.isfinite(consts)):
            return None
        if sig not in shapes:
            shapes[sig] = (len(shapes), f, len(consts))
        instances.append((shapes[sig][0], idx, consts, list(rows), entries, f))
    if jac_input is not None:
        allent = sorted({e for inst in instances for e in inst[4]}, key=lambda e: (e[1], e[0]))
        sp = cs.Sparsity.triplet(nrows, nj_cols, [e[0] for e in allent], [e[1] for e in allent])
        rr, cc = sp.get_triplet()
        nzpos = {e: k for k, e in enumerate(zip(rr, cc))}
    else:
        sp, nzpos = cs.Sparsity(0, 0), {}
    funcs = [_parametric(f, ncon, f"sioc_{tag}_piece{g}", opts) for g, f, ncon in shapes.values()]
    if any(pf is None for pf in funcs):
        return None
    # the replay must be each piece's own function, to the bit, at a random point (NaN
    # where the piece is NaN there)
    check = np.random.default_rng(7)
    for g, _, consts, _, _, fe in instances:
        zv = check.standard_normal(fe.nnz_in(0))
        ref, got = fe.call([zv]), funcs[g].call([zv, consts])
        if any(not np.array_equal(np.asarray(a).ravel(), np.asarray(b).ravel(), equal_nan=True)
               for a, b in zip(ref, got)):
            return None
    sizes = np.max([_fsizes(pf) for pf in funcs], axis=0) if funcs else np.zeros(4, dtype=np.int64)
    nz = int(z.numel())
    text = f"/* {fname}: {len(instances)} pieces of {len(shapes)} shapes (sioc.compiled.codegen) */\n"
    loops = []
    max_in = max_f = max_j = 1
    for sig, (g, f, ncon) in shapes.items():
        mine = [i for i in instances if i[0] == g]
        nin, nf = f.nnz_in(0), f.nnz_out(0)
        nj = f.nnz_out(1) if jac_input is not None else 0
        max_in, max_f, max_j = max(max_in, nin), max(max_f, nf), max(max_j, nj)
        pre = f"sioc_{tag}_piece{g}"
        text += _int_table(f"{pre}_in", [v for i in mine for v in i[1]])
        text += _int_table(f"{pre}_f", [v for i in mine for v in i[3]])
        if jac_input is not None:
            text += _int_table(f"{pre}_j", [nzpos[e] for i in mine for e in i[4]])
        pars = [float(c).hex() for i in mine for c in i[2]] or ["0"]
        text += f"static const double {pre}_p[{len(pars)}] = {{{','.join(pars)}}};\n"
        text += _proto(pre)
        loops.append(
            f"  for (int e = 0; e < {len(mine)}; e++) {{\n"
            f"    const int* gi = {pre}_in + e * {nin};\n"
            f"    for (int k = 0; k < {nin}; k++) zl[k] = z[gi[k]];\n"
            f"    a[0] = zl; a[1] = {pre}_p + e * {ncon}; r[0] = fl; r[1] = jl;\n"
            f"    if ({pre}(a, r, iw, wl, 0)) return 1;\n"
            f"    if (F) {{ const int* fi = {pre}_f + e * {nf}; for (int k = 0; k < {nf}; k++) F[fi[k]] += fl[k]; }}\n"
            + (f"    if (J) {{ const int* ji = {pre}_j + e * {nj}; for (int k = 0; k < {nj}; k++) J[ji[k]] += jl[k]; }}\n"
               if jac_input is not None else "")
            + "  }\n")
    sz_arg, sz_res, sz_iw, sz_w = (int(v) for v in sizes)
    copy = "".join(f"  for (int k = 0; k < {int(offs[i + 1] - offs[i])}; k++) z[{int(offs[i])} + k] = arg[{i}] ? arg[{i}][k] : 0;\n"
                   for i in range(len(sx_in)) if offs[i + 1] > offs[i])
    text += (f"int {fname}(const double** arg, double** res, long long int* iw, double* w, int mem) {{\n"
             f"  const double* a[{max(2, sz_arg)}]; double* r[{max(2, sz_res)}];\n"
             f"  double* z = w; double* zl = z + {nz}; double* fl = zl + {max_in}; double* jl = fl + {max_f};\n"
             f"  double* wl = jl + {max_j};\n  double* F = res[0];\n"
             + ("  double* J = res[1];\n" if jac_input is not None else "")
             + "  (void)mem;\n" + copy
             + f"  if (F) memset(F, 0, sizeof(double) * {nrows});\n"
             + (f"  if (J) memset(J, 0, sizeof(double) * {int(sp.nnz())});\n" if jac_input is not None else "")
             + "".join(loops) + "  return 0;\n}\n")
    code.units[f"gen_{tag}.c"] = "#include <string.h>\n" + _dump(f"sioc_gen_{tag}.c", funcs) + text
    wsizes = (len(sx_in), 2 if jac_input is not None else 1, sz_iw, nz + max_in + max_f + max_j + sz_w)
    code.core_prelude += _proto(fname) + _sizes(fname, *wsizes)
    code.shared[fname] = (len(shapes), len(instances), wsizes)
    return sp


def _newton_shared(sx_in, pieces, opts, code: GeneratedCode):
    """sioc_gen_newton from the pieces of F (CompiledModel.step_pieces) by :func:`_shared`:
    F (n+s,) and the nonzeros of J = dF/dx.  Returns the pattern of J (the union of the
    pieces' entries, a superset of the summed J's structural pattern) or None."""
    return _shared("sioc_gen_newton", sx_in, pieces, int(sx_in[2].numel()), 2, opts, code, "newton")


def _dense_wrapper(name: str, inner, shapes, sparsities=None, sizes=None) -> str:
    """Wrapper ``name`` that evaluates ``inner`` (sparse outputs) into scratch and scatters
    every output into a cleared dense column-major array; returns the C text (prototype of
    ``inner``, size macros of ``name``, index tables, the wrapper).  ``inner`` is a CasADi
    function, or the name of a C function with the output ``sparsities`` and work ``sizes``
    (sz_arg, sz_res, sz_iw, sz_w) given (a :func:`_shared` one)."""
    sz_arg, sz_res, sz_iw, sz_w = _fsizes(inner) if sizes is None else sizes
    inner_name = inner if isinstance(inner, str) else inner.name()
    lines, tables, off = [], [], 0
    for i, (r, c) in enumerate(shapes):
        sp = inner.sparsity_out(i) if sparsities is None else sparsities[i]
        rr, cc = sp.get_triplet()
        idx = [int(a) + int(b) * r for a, b in zip(rr, cc)]
        nnz = len(idx)
        tables.append(_int_table(f"{name}_idx{i}", idx))
        if name == "sioc_gen_output" and i == 1:
            # the pattern of dy/dq (column-major order: columns ascending, rows ascending
            # within), for the core's sparse products with it (SIOC_YQ_NNZ, csrc/core.c)
            tables.append(f"#define SIOC_YQ_NNZ {nnz}\n" + _int_table("sioc_yq_row", rr)
                          + _int_table("sioc_yq_col", cc))
        if name == "sioc_gen_inputs" and i == 0:
            # the pattern of A (same order), for B = (eta/2) [I; 0] A built from A's
            # nonzeros (SIOC_A_NNZ, build_B in csrc/core.c) instead of the dense n x m A
            tables.append(f"#define SIOC_A_NNZ {nnz}\n" + _int_table("sioc_a_row", rr)
                          + _int_table("sioc_a_col", cc))
        lines.append((i, off, nnz, r * c))
        off += nnz
    text = "".join(tables)
    # two wrappers: ``name`` clears each dense destination and scatters the nonzeros into
    # it; ``name``_ws only scatters, for destinations whose other entries are zero and stay
    # so (arrays of the zeroed workspace that nothing else writes: dy/dq of the IOC
    # iteration, r x n, which the clear made O(r n) per call instead of O(nnz))
    for fname, clear in ((name, True), (f"{name}_ws", False)):
        text += (f"static {'' if clear else '__attribute__((unused)) '}int {fname}(const double** arg, double** res, long long int* iw, double* w, "
                 f"int mem) {{\n  double* r[{max(1, sz_res)}];\n  double* nz = w + {sz_w};\n")
        for i, o, nnz, _ in lines:
            text += f"  r[{i}] = res[{i}] ? nz + {o} : 0;\n"
        text += f"  if ({inner_name}(arg, r, iw, w, mem)) return 1;\n"
        for i, o, nnz, dense in lines:
            if dense:
                text += (f"  if (res[{i}]) {{ " + (f"memset(res[{i}], 0, sizeof(double) * {dense}); "
                                                   if clear else "")
                         + f"for (int k = 0; k < {nnz}; k++) res[{i}][{name}_idx{i}[k]] = nz[{o} + k]; }}\n")
        text += "  return 0;\n}\n"
    return (_proto(inner_name) + _sizes(name, sz_arg, max(sz_res, len(shapes)), sz_iw, sz_w + off)
            + text)


def generate_step_code(sx_in, F, J, p1, q, t, A, W, phi, *, cse: bool = True,
                       target_nnz: int | None = None, pieces=None) -> GeneratedCode:
    """Generate every unit but the outputs (see the module docstring).

    Parameters
    ----------
    sx_in : list of casadi.SX
        Inputs (qk, pk, x, tk, eta, sigma, fext) of the step functions.
    F, J, p1 : casadi.SX
        Residual (nx x 1), Newton matrix on its structural pattern (nx x nx), momentum (n x 1).
    q, t : casadi.SX
        Inputs of the configuration functions.
    A, W, phi : casadi.SX
        Functions of q (and t for phi): input matrix (n x m), disturbance matrix (n x d),
        kept constraint rows (s x 1).
    target_nnz : int, optional
        Nonzeros of J per Newton block (default :data:`NEWTON_UNIT_JNZ`, read at call time).
    pieces : dict, optional
        ``{"newton": F as a sum of pieces (rows, expr) over ``sx_in``
        (:meth:`sioc.compiled.functions.CompiledModel.step_pieces`), "momentum": p1 by rows
        (over ``sx_in``), "phi": phi by rows (over ``q, t``)}``: generate those functions as
        one function per piece shape and a loop over the pieces (:func:`_shared`) instead of
        straight-line code.  ``code.jacobian`` is then the union of the Newton pieces'
        patterns, which the caller must factorize on.
    """
    import casadi as cs
    opts = {"cse": bool(cse)}
    pieces = pieces or {}
    code = GeneratedCode(core_prelude="#include <string.h>\n")
    sp = _newton_shared(sx_in, pieces["newton"], opts, code) if "newton" in pieces else None
    if sp is None:
        _newton(sx_in, F, J, opts, NEWTON_UNIT_JNZ if target_nnz is None else int(target_nnz), code)
        sp = J.sparsity()
    code.jacobian = sp
    misc = []
    if "momentum" not in pieces or _shared("sioc_gen_momentum", sx_in, pieces["momentum"], int(p1.numel()),
                                           None, opts, code, "momentum") is None:
        momentum = cs.Function("sioc_gen_momentum", sx_in, [p1], opts)
        code.core_prelude += _proto("sioc_gen_momentum") + _sizes("sioc_gen_momentum", *_fsizes(momentum))
        misc.append(momentum)
    if "phi" not in pieces or _shared("sioc_gen_phi", [q, t], pieces["phi"], int(phi.numel()), None, opts,
                                      code, "phi") is None:
        phi_f = cs.Function("sioc_gen_phi", [q, t], [cs.densify(phi)], opts)
        code.core_prelude += _proto("sioc_gen_phi") + _sizes("sioc_gen_phi", *_fsizes(phi_f))
        misc.append(phi_f)
    # A and W on their structural nonzeros: the model builds their columns from dense
    # zeros (a joint torque's column is nonzero on its two bodies' rows only), which left
    # every entry in the generated code and the pattern (the 64-link chain: 28672 entries
    # for 512 nonzeros, 0.6 MB of machine code)
    A, W = cs.sparsify(A), cs.sparsify(W)
    inputs = cs.Function("sioc_gen_inputs_nz", [q], [A, W], opts)
    code.units["gen_misc.c"] = _dump("sioc_gen_misc.c", misc + [inputs])
    code.core_prelude += _dense_wrapper("sioc_gen_inputs", inputs, [A.shape, W.shape])
    return code


def generate_output_code(q, y, Yq, *, cse: bool = True, row_groups=None) -> GeneratedCode:
    """Generate the output unit: y (r x 1) and dy/dq (r x n) as functions of q; with
    ``row_groups`` (lists of rows of y, one per output), as one function per shape of output
    and a loop over the outputs (:func:`_shared`), else as straight-line code."""
    import casadi as cs
    if row_groups is not None:
        code = GeneratedCode()
        sp = _shared("sioc_gen_output_nz", [q], [(rows, y[rows]) for rows in row_groups],
                     int(y.numel()), 0, {"cse": bool(cse)}, code, "output")
        if sp is not None:
            sizes = code.shared["sioc_gen_output_nz"][2]
            code.core_prelude += _dense_wrapper("sioc_gen_output", "sioc_gen_output_nz",
                                                [y.shape, Yq.shape],
                                                [cs.Sparsity.dense(y.numel(), 1), sp], sizes)
            return code
    outputs = cs.Function("sioc_gen_output_nz", [q], [cs.densify(y), Yq], {"cse": bool(cse)})
    return GeneratedCode(units={"gen_output.c": _dump("sioc_gen_out.c", [outputs])},
                         core_prelude=_dense_wrapper("sioc_gen_output", outputs, [y.shape, Yq.shape]))


def merge(*parts: GeneratedCode) -> GeneratedCode:
    """One GeneratedCode from several (units and preludes in order)."""
    out = GeneratedCode()
    for p in parts:
        out.units.update(p.units)
        out.core_prelude += p.core_prelude
        out.newton_blocks += list(p.newton_blocks)
        out.shared.update(p.shared)
        out.jacobian = p.jacobian if p.jacobian is not None else out.jacobian
    return out
