"""The one place where sioc declares the C signatures it calls through ctypes.

Every compiled library of sioc is bound here:

* the model library (generated model code + ``csrc/core.c`` + ``csrc/iocqp.c`` +
  ``csrc/lemke.c``, one per model and scheme variant): :class:`ModelLibrary`;
* the standalone LCP library (``csrc/lemke.c`` + ``csrc/iocqp.c``) of
  :mod:`sioc.lcp`: :class:`LCPLibrary`;
* NMPC1's RPROP loop around a generated cost function: :class:`RpropLibrary`;
* single CasADi-generated functions (joint rates, the joint-space ODE, NMPC1's cost),
  used by :class:`sioc.compiled.cfunction.CFunction`: :class:`GeneratedFunction`.

Two kinds of calls:

Typed calls
    Arguments are declared with ``np.ctypeslib.ndpointer`` (float64, contiguous,
    with the exact shape the C code reads), so a wrong array raises a ``TypeError``
    from ctypes (turned into :class:`sioc.errors.ShapeError` by the wrappers) instead
    of corrupting memory.  Used for everything off the hot path.
Hot calls (:class:`HotCall`)
    The per-step C calls (``sioc_step``, ``sioc_ioc_step``, ``sioc_phi_max``) with
    their buffer addresses resolved once; converting ``ndarray.ctypes.data`` per
    argument would cost about a microsecond each.  The raw addresses live only in
    :class:`HotCall`, which also keeps the buffers alive; the buffers are checked
    (dtype, contiguity, shape) when the call is built.

The C core is re-entrant: all scratch memory lives in a caller-owned workspace
(:meth:`ModelLibrary.workspace`), so one library serves any number of steppers and
controllers, in any threads (ctypes releases the GIL during a call), as long as each
owns its workspace.
"""
from __future__ import annotations

import ctypes
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..errors import CompilationError, ShapeError

__all__ = ["vec", "mat", "ivec", "HotCall", "ModelLibrary", "LCPLibrary", "RpropLibrary",
           "GeneratedFunction", "check_buffer", "StepInfo", "IOCStepInfo", "StepRows", "RolloutArgs", "Rollout", "PostLibrary",
           "IOCArgs", "StructCall",
           "LOOP_PYTHON", "LOOP_BAD_U", "WHO"]

#: status of a chunked loop: the step must be taken by the Python driver (csrc/loop.c)
LOOP_PYTHON = 100
#: status of a chunked closed loop: the IOC returned a non-finite input
LOOP_BAD_U = 101
#: who ended a closed-loop chunk (``sioc_loop.who`` in csrc/loop.c)
WHO = {"none": 0, "measurement": 1, "controller": 2, "input": 3, "plant": 4}

_d, _i, _vp = ctypes.c_double, ctypes.c_int, ctypes.c_void_p


def vec(n: int | None = None, dtype=np.float64):
    """ndpointer type of a C-contiguous 1-D array (of length ``n`` if given)."""
    if n is None:
        return np.ctypeslib.ndpointer(dtype=dtype, ndim=1, flags="C_CONTIGUOUS")
    return np.ctypeslib.ndpointer(dtype=dtype, ndim=1, shape=(int(n),), flags="C_CONTIGUOUS")


def ivec(n: int | None = None):
    """ndpointer type of a C-contiguous 1-D array of C ints."""
    return vec(n, np.intc)


def mat(rows: int, cols: int):
    """ndpointer type of a column-major (Fortran-contiguous) float64 matrix."""
    return np.ctypeslib.ndpointer(dtype=np.float64, ndim=2, shape=(int(rows), int(cols)),
                                  flags="F_CONTIGUOUS")


def check_buffer(a: np.ndarray, size: int, name: str, dtype=np.float64) -> None:
    """Raise ShapeError unless ``a`` is a contiguous ``dtype`` array of ``size`` elements."""
    if not isinstance(a, np.ndarray) or a.dtype != dtype or a.size != size or not (
            a.flags.c_contiguous or a.flags.f_contiguous):
        got = (f"{type(a).__name__}" if not isinstance(a, np.ndarray)
               else f"{a.dtype} array of shape {a.shape}")
        raise ShapeError(f"buffer {name} must be a contiguous {np.dtype(dtype)} array of "
                         f"{size} elements, got {got}")


def _typed(lib: ctypes.CDLL, name: str, argtypes, restype=_i):
    """A fresh function object for symbol ``name`` with the given (typed) signature."""
    f = lib[name]          # indexing gives a new object, independent of attribute access
    f.argtypes = list(argtypes)
    f.restype = restype
    return f


def _has(lib: ctypes.CDLL, name: str) -> bool:
    """Whether ``lib`` exports the symbol ``name``."""
    try:
        lib[name]
    except AttributeError:
        return False
    return True


def _call(f, *args):
    """Call a typed C function; a rejected argument becomes a ShapeError naming it."""
    try:
        return f(*args)
    except ctypes.ArgumentError as exc:
        raise ShapeError(f"{f.__name__}: {exc}") from None


class HotCall:
    """A C function called with pre-resolved buffer addresses (the hot path).

    Parameters
    ----------
    func : ctypes function
        Declared with ``c_void_p`` / ``c_double`` / ``c_int`` arguments.
    args : sequence
        Arguments; ndarrays are replaced by their addresses (and kept alive).
    time_index : int
        Position of the time argument, set by each call.

    Calling ``hot(t)`` returns the C return value.  ``args`` is the resolved list
    (benchmarks call ``hot.func(*hot.args)`` to time the bare ctypes call).
    """

    __slots__ = ("func", "args", "_keep", "_ti")

    def __init__(self, func, args: Sequence, time_index: int):
        keep, out = [], []
        for a in args:
            if isinstance(a, np.ndarray):
                if not a.flags.c_contiguous and not a.flags.f_contiguous:
                    raise ShapeError("hot-path buffers must be contiguous")
                keep.append(a)
                out.append(a.ctypes.data)
            else:
                out.append(a)
        self.func, self.args, self._keep, self._ti = func, out, keep, time_index

    def __call__(self, t: float) -> int:
        a = self.args
        a[self._ti] = t
        return self.func(*a)

    def on_rows(self, rows_in: dict, rows_out: dict) -> "RowCall":
        """A call of this function on rows of caller-owned trajectory arrays (see :class:`RowCall`)."""
        return RowCall(self, rows_in, rows_out)


class RowCall:
    """A :class:`HotCall` whose state arguments are rows of trajectory arrays.

    ``rows_in`` / ``rows_out`` map argument positions to 2-D float64 C-contiguous arrays
    (checked once here); ``call(t, k)`` passes row k of each input array and row k + 1 of
    each output array, so the addresses never leave the binder.  The caller keeps the
    arrays alive (they are referenced here too).
    """

    __slots__ = ("hot", "_arrays", "_in", "_out", "_rows")

    def __init__(self, hot: HotCall, rows_in: dict, rows_out: dict):
        self.hot = hot
        self._arrays, self._in, self._out = [], [], []
        rows = None
        for table, target in ((rows_in, self._in), (rows_out, self._out)):
            for i, a in table.items():
                if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.ndim == 2
                        and a.flags.c_contiguous):
                    raise ShapeError(f"argument {i}: trajectory rows need a C-contiguous float64 "
                                     f"2-D array, got {type(a).__name__} "
                                     f"{getattr(a, 'dtype', '')} {getattr(a, 'shape', '')}")
                if rows is not None and a.shape[0] != rows:
                    raise ShapeError(f"argument {i}: {a.shape[0]} rows, expected {rows}")
                rows = a.shape[0]
                self._arrays.append(a)
                target.append((i, a.ctypes.data, a.strides[0]))
        self._rows = rows or 0

    def call(self, t: float, k: int) -> int:
        """Run the function from row k (inputs) to row k + 1 (outputs)."""
        if not 0 <= k < self._rows - 1:
            raise ShapeError(f"row {k} out of range for trajectories of {self._rows} rows")
        hot = self.hot
        a = list(hot.args)
        a[hot._ti] = t
        for i, base, stride in self._in:
            a[i] = base + k * stride
        for i, base, stride in self._out:
            a[i] = base + (k + 1) * stride
        return hot.func(*a)


def _rows_ok(a, rows: int, width: int, name: str, dtype=np.float64) -> None:
    if not (isinstance(a, np.ndarray) and a.dtype == dtype and a.flags.c_contiguous
            and a.shape[:1] == (rows,) and a.size == rows * width):
        raise ShapeError(f"{name}: need a C-contiguous {np.dtype(dtype)} array of {rows} rows of "
                         f"{width}, got {type(a).__name__} {getattr(a, 'dtype', '')} {getattr(a, 'shape', '')}")


class StepRows:
    """``sioc_step_rows`` (csrc/loop.c) bound to the arrays of one open-loop run.

    Q, P (N+1, n), L (N+1, s), t (N+1,), U (N+1, m), S (N+1, d), phi (N+1,) float64 and
    its (N+1,) int32 are the run's arrays; FX (chunk, 3 nf) the point-force rows of one chunk.
    All are checked here and kept alive; :meth:`call` runs steps k0 .. k0 + nsteps - 1 and
    returns (status, completed steps); ``info`` (8,) holds the last step's info."""

    def __init__(self, lib: "ModelLibrary", ws, Q, P, L, t, U, S, FX, phi, its, *, eta, eps,
                 max_iter, want_phi=1):
        dm = lib._dims
        n, s, m, d, nf = dm["n"], dm["s"], dm["m"], dm["d"], dm["nf"]
        rows = Q.shape[0] if isinstance(Q, np.ndarray) else 0
        check_buffer(ws, lib.workspace_words, "workspace")
        for a, w, nm in ((Q, n, "Q"), (P, n, "P"), (L, s, "L"), (U, m, "U"), (S, d, "S"), (phi, 1, "phi")):
            _rows_ok(a, rows, w, nm)
        _rows_ok(t, rows, 1, "t")
        _rows_ok(its, rows, 1, "iterations", np.int32)
        if nf:
            _rows_ok(FX, FX.shape[0] if isinstance(FX, np.ndarray) else 0, 3 * nf, "FX")
        self.rows, self.chunk = rows, (FX.shape[0] if nf else 1 << 30)
        self.info = np.zeros(8)
        self._done = np.zeros(1, dtype=np.intc)
        self._keep = (ws, Q, P, L, t, U, S, FX, phi, its)
        f = _typed(lib.lib, "sioc_step_rows", [_vp] * 8 + [_d, _d, _i, _i, _i, _i] + [_vp] * 4)
        ptr = lambda a, used=True: a.ctypes.data if used else None   # noqa: E731
        self._f = f
        self._args = [ws.ctypes.data, Q.ctypes.data, P.ctypes.data, L.ctypes.data, t.ctypes.data,
                      ptr(U, m > 0), ptr(S, d > 0), ptr(FX, nf > 0), float(eta), float(eps),
                      int(max_iter), int(want_phi), 0, 0, phi.ctypes.data, its.ctypes.data,
                      self.info.ctypes.data, self._done.ctypes.data]

    def call(self, k0: int, nsteps: int) -> tuple[int, int]:
        """Steps k0 .. k0 + nsteps - 1: (status of the first failing step or 0, completed steps)."""
        if not (0 <= k0 and nsteps >= 0 and k0 + nsteps <= self.rows - 1 and nsteps <= self.chunk):
            raise ShapeError(f"steps {k0} .. {k0 + nsteps - 1} out of range for {self.rows} rows "
                             f"(chunk {self.chunk})")
        a = self._args
        a[12], a[13] = int(k0), int(nsteps)
        st = self._f(*a)
        return int(st), int(self._done[0])


class StepInfo(ctypes.Structure):
    """Mirror of ``sioc_step_info`` (csrc/core.c): the record of one symplectic step, as named
    fields over the stepper's 8-double info buffer (``StepInfo.from_buffer(info)``)."""

    _fields_ = [(nm, _d) for nm in ("iterations", "residual", "rel_change", "phi_max", "lu_fallbacks",
                                    "spare0", "spare1", "spare2")]


class IOCStepInfo(ctypes.Structure):
    """Mirror of ``sioc_ioc_info`` (csrc/core.c): the record of one IOC step, as named fields
    over the controller's 10-double info buffer (``IOCStepInfo.from_buffer(info)``)."""

    _fields_ = [(nm, _d) for nm in ("iterations", "residual", "rel_change", "pivots", "phi_max", "relaxations",
                                    "alpha", "qp_fallbacks", "lu_fallbacks", "limit_relaxed")]


class TimeFnArgs(ctypes.Structure):
    """Mirror of ``sioc_timefn`` in csrc/loop.c: a generated function of time called from C
    (the addresses of :meth:`sioc.compiled.time_function.CompiledTimeFunction.c_entry`;
    fn = 0: none, the caller fills the values)."""

    _fields_ = [(nm, _vp) for nm in ("fn", "arg", "res", "iw", "w", "t", "y", "yd")]

    def set(self, entry: dict | None) -> None:
        for nm, _ in self._fields_:
            setattr(self, nm, 0 if entry is None else entry[nm])


class IOCArgs(ctypes.Structure):
    """Mirror of ``sioc_ioc_args`` in csrc/loop.c (pointers, then doubles, then ints)."""

    _fields_ = ([(nm, _vp) for nm in ("ws", "qk", "pk", "lamk", "yref", "sigma", "fext", "Q", "R",
                                      "umin", "umax", "q1", "lam1", "p1", "u", "info", "Qv", "yref_k")]
                + [(nm, TimeFnArgs) for nm in ("ref", "dist")]
                + [(nm, _d) for nm in ("tk", "eta", "eps", "project_tol")]
                + [(nm, _i) for nm in ("maxit", "want_phi")])


class StructCall:
    """``sioc_ioc_checked_step_args`` on an :class:`IOCArgs` filled once: ``call(t)`` sets t_k
    and passes one pointer (a ctypes call with 24 arguments costs about a microsecond more)."""

    __slots__ = ("func", "args", "_ref", "_keep")

    def __init__(self, func, args: "IOCArgs", keep):
        self.func, self.args, self._ref, self._keep = func, args, ctypes.byref(args), keep

    def __call__(self, t: float) -> int:
        self.args.tk = t
        return self.func(self._ref)


class EndpointArgs(ctypes.Structure):
    """Mirror of ``sioc_ioc_ep_args`` in csrc/loop.c: the checked step's :class:`IOCArgs`, the
    post-processing unit's ``sioc_post_rows`` and workspace, the reference rows and maps of
    the end-point velocity term (see :meth:`ModelLibrary.ioc_endpoint_step_call`)."""

    _fields_ = ([(nm, _vp) for nm in ("step", "post_fn", "post_ws", "RW", "Av", "Ad", "Aa", "e0",
                                      "ed0", "yref", "yref_k", "qdot", "ydot", "rows", "post_fb", "ext")]
                + [(nm, TimeFnArgs) for nm in ("ref", "dist")]
                + [(nm, _d) for nm in ("t0", "Ts", "h")]
                + [(nm, _i) for nm in ("soft", "rate_derivative", "y0_raw", "lookahead", "endpoint")])


class StepTermsArgs(ctypes.Structure):
    """Mirror of ``sioc_ioc_ext`` in csrc/loop.c: the known input delay's prediction and the
    joint-limit bounds that follow the state, computed inside ``sioc_ioc_endpoint_step``
    (filled by :meth:`ModelLibrary.step_terms`)."""

    _fields_ = ([(nm, _vp) for nm in ("pred_ws", "pend", "psig", "pfx", "pq", "pp", "pl", "pq1", "pl1",
                                      "pp1", "pinfo", "lim_lo0", "lim_hi0", "half_vmax", "qdm", "lim_lo",
                                      "lim_hi")]
                + [(nm, _d) for nm in ("pred_eps", "relax")]
                + [(nm, _i) for nm in ("delay", "head", "pred_maxit", "known", "nl", "r0", "lim_vel",
                                       "lim_lookahead", "meas", "pred_status")]
                + [(nm, _vp) for nm in ("jfn", "jarg", "jres", "jiw", "jw", "mom_fn", "mom_ws", "jq", "jqd")]
                + [("joint", _i)])


class EndpointCall:
    """``sioc_ioc_endpoint_step`` on an :class:`EndpointArgs` filled once: ``call(t)`` passes its
    pointer and t_k (``func(ref, t)`` is the same call without the method)."""

    __slots__ = ("func", "args", "checked", "_ref", "_keep")

    def __init__(self, func, args: "EndpointArgs", checked: "StructCall", keep):
        self.func, self.args, self.checked, self._keep = func, args, checked, keep
        self._ref = ctypes.byref(args)

    @property
    def ref(self):
        """The pointer argument of ``func``."""
        return self._ref

    def __call__(self, t: float) -> int:
        return self.func(self._ref, t)


class RolloutArgs(ctypes.Structure):
    """Mirror of ``sioc_rollout`` in csrc/loop.c (pointers, then doubles, then ints)."""

    _fields_ = ([(nm, _vp) for nm in (
        "centry", "pfn", "pws", "pqk", "ppk", "plk", "pq1", "pl1", "pp1", "pu", "pinfo", "plam", "ptime",
        "psig", "pfx", "t", "Qr", "Pr", "Ur", "phi", "cpu", "its", "piv", "rel")]
        + [(nm, _d) for nm in ("peta", "peps", "yref_time")]
        + [(nm, _i) for nm in ("pmaxit", "substeps", "ps", "pd1", "pf1", "k0", "nsteps", "done", "who",
                               "sub", "pits")])


class Rollout:
    """``sioc_rollout_rows`` (csrc/loop.c): chunks of a closed loop in C - a controller's C
    entry (the address of its ``sioc_ioc_endpoint_step`` arguments, from the controller's
    rollout contract) and a plant library's ``sioc_step`` (from the plant's).

    ``plant`` buffers (dict of float64 arrays: the stepper's pqk, ppk, plk, pq1, pl1, pp1, pu,
    pinfo and the state's plam), the chunk rows (ptime, psig, pfx) and the run's records are
    checked here (dtype, contiguity, size) and kept alive.  :meth:`call` returns
    (status, done, who, sub, pits); ``args.yref_time`` is the controller's time of its last
    target (in and out)."""

    _PLANT = ("pqk", "ppk", "plk", "pq1", "pl1", "pp1", "pu", "pinfo", "plam")

    def __init__(self, clib: "ModelLibrary", centry: int, keep, plib: "ModelLibrary", pws, plant: dict,
                 chunk_rows: dict, records: dict, scalars: dict):
        dc, dp = clib._dims, plib._dims
        n, m = dc["n"], dc["m"]
        if dp["n"] != n or dp["m"] != m:
            raise ShapeError(f"plant library has n = {dp['n']}, m = {dp['m']}; controller n = {n}, m = {m}")
        check_buffer(pws, plib.workspace_words, "plant workspace")
        sizes = {"pqk": n, "ppk": n, "plk": dp["s"], "pq1": n, "pl1": dp["s"], "pp1": n,
                 "pu": dp["m1"], "pinfo": 8, "plam": dp["s"]}
        if sorted(plant) != sorted(self._PLANT):
            raise ShapeError(f"plant buffers {sorted(plant)}, need {sorted(self._PLANT)}")
        for key, arr in plant.items():
            check_buffer(arr, sizes[key], key)
        ch = int(scalars["chunk"]); sub = int(scalars["substeps"])
        widths = {"ptime": (ch * sub + 1, 1), "psig": (ch * sub, dp["d1"]), "pfx": (ch * sub, dp["f1"])}
        for key, (rows, w) in widths.items():
            _rows_ok(chunk_rows[key], rows, w, key)
        N1 = records["t"].shape[0]
        for key, w, dt in (("t", 1, np.float64), ("Qr", n, np.float64), ("Pr", n, np.float64),
                           ("Ur", m, np.float64), ("phi", 1, np.float64), ("cpu", 1, np.float64),
                           ("its", 1, np.int32), ("piv", 1, np.int32), ("rel", 1, np.int32)):
            _rows_ok(records[key], N1, w, key, dt)
        self.rows, self.chunk = N1, ch
        a = self.args = RolloutArgs()
        a.centry, a.pws = int(centry), pws.ctypes.data
        for table in (plant, chunk_rows, records):
            for key, arr in table.items():
                setattr(a, key, arr.ctypes.data)
        a.pfn = ctypes.cast(plib.lib["sioc_step"], _vp).value
        a.peta, a.peps = scalars["peta"], scalars["peps"]
        a.pmaxit, a.substeps = int(scalars["pmaxit"]), sub
        a.ps, a.pd1, a.pf1 = dp["s"], dp["d1"], dp["f1"]
        self._keep = (keep, pws, plant, chunk_rows, records, plib)
        self._f = _typed(clib.lib, "sioc_rollout_rows", [ctypes.POINTER(RolloutArgs)])
        self._ref = ctypes.byref(a)

    def call(self, k0: int, nsteps: int) -> tuple[int, int, int, int, int]:
        """Steps k0 .. k0 + nsteps - 1 (chunk row i = step k0 + i)."""
        if not (0 <= k0 and 0 <= nsteps <= self.chunk and k0 + nsteps <= self.rows - 1):
            raise ShapeError(f"steps {k0} .. {k0 + nsteps - 1} out of range for {self.rows} rows "
                             f"(chunk {self.chunk})")
        a = self.args
        a.k0, a.nsteps = int(k0), int(nsteps)
        st = self._f(self._ref)
        return int(st), int(a.done), int(a.who), int(a.sub), int(a.pits)


# --------------------------------------------------------------------------- model library
@dataclass(frozen=True)
class LibrarySizes:
    """Sizes compiled into a model library (``sioc_sizes``)."""

    n: int
    s: int
    m: int
    r: int
    d: int
    nf: int
    variant: str


class _CoreUnit:
    """The binding of ``csrc/core.c`` (with the sparse LU of ``sparse.c``) in a model library:
    the symplectic step and the IOC step (typed calls for tests and analysis, pre-bound hot
    calls), the Newton solves, the workspace settings.  A part of :class:`ModelLibrary`."""

    def _bind_core(self, lib: ctypes.CDLL, W) -> None:
        """The typed and the raw (hot) entry points of core.c and the sparse LU's pattern."""
        dm = self._dims
        n, s, m, r, d, nf, m1, d1, f1 = (dm[k] for k in ("n", "s", "m", "r", "d", "nf", "m1", "d1", "f1"))
        nx, r1 = self.nx, max(1, r)
        # typed (non-hot) entry points
        self._eval_newton = _typed(lib, "sioc_eval_newton",
                                   [W, vec(n), vec(n), vec(nx), _d, _d, vec(d1), vec(f1),
                                    vec(nx), mat(nx, nx)])
        self._eval_inputs = _typed(lib, "sioc_eval_inputs", [W, vec(n), mat(n, m1), mat(n, d1)])
        self._eval_output = _typed(lib, "sioc_eval_output", [W, vec(n), vec(r1), mat(r1, n)])
        self._phi_typed = _typed(lib, "sioc_phi_max", [W, vec(n), _d], _d)
        ioc_common = [W, vec(n), vec(n), vec(nx), _d, _d, vec(r1), vec(d1), vec(f1),
                      mat(r1, r1), mat(m1, m1), vec(m1), vec(m1)]
        self._psi = _typed(lib, "sioc_ioc_psi", ioc_common + [vec(nx), vec(m1), mat(r1, r1), vec(r1)])
        self._debug = _typed(lib, "sioc_ioc_debug", ioc_common + [
            mat(r1, r1), vec(r1), mat(m1, m1), vec(m1), vec(m1), vec(2 * m1 + 2 * r1), vec(m1),
            mat(r1, m1), vec(r1), vec(r1), vec(nx), vec(8), vec(r1)])
        self._set_limits = _typed(lib, "sioc_set_state_limits", [W, _i, vec(r1), vec(r1), _d])
        self._set_limits_raw = _typed(lib, "sioc_set_state_limits", [_vp, _i, _vp, _vp, _d])
        # sparse Newton solve (csrc/sparse.c; tables from sioc.compiled.sparse)
        sz = np.zeros(3, dtype=np.intc)
        _typed(lib, "sioc_sparse_sizes", [ivec(3)])(sz)
        self.jnz, self.lnz, self.unz = (int(v) for v in sz)
        self._eval_newton_sparse = _typed(lib, "sioc_eval_newton_sparse",
                                          [W, vec(n), vec(n), vec(nx), _d, _d, vec(d1), vec(f1),
                                           vec(nx), vec(self.jnz)])
        self._set_solver = _typed(lib, "sioc_set_solver", [W, _i, _d])
        self._newton_solve = _typed(lib, "sioc_newton_solve", [W, vec(self.jnz), vec(nx), ivec(1)])
        F2 = np.ctypeslib.ndpointer(dtype=np.float64, ndim=2, flags="F_CONTIGUOUS")
        self._newton_solve_t = _typed(lib, "sioc_newton_solve_t", [W, vec(self.jnz), F2, _i, ivec(1)])
        self._output_sens = _typed(lib, "sioc_output_sensitivity",
                                   [W, vec(n), vec(n), vec(nx), _d, _d, vec(d1), vec(f1), F2, _i, _i,
                                    F2, ivec(1)])
        self._set_ioc_mode = _typed(lib, "sioc_set_ioc_mode", [W, _i, _i])
        self._set_ioc_guess = _typed(lib, "sioc_set_ioc_guess", [W, _i])
        self._set_posture_rows = _typed(lib, "sioc_set_posture_rows", [W, _i, _i, _i])
        cp, rows, perm = (np.zeros(nx + 1, dtype=np.intc), np.zeros(self.jnz, dtype=np.intc),
                          np.zeros(nx, dtype=np.intc))
        pcol = np.zeros(nx, dtype=np.intc)
        _typed(lib, "sioc_sparse_pattern", [ivec(nx + 1), ivec(self.jnz), ivec(nx), ivec(nx)])(
            cp, rows, perm, pcol)
        #: J's CCS pattern (colptr, rows) and the static pivot row / column orders of its LU
        self.jacobian_pattern = (cp.astype(np.int64), rows.astype(np.int64))
        self.pivot_order = perm.astype(np.int64)
        self.pivot_cols = pcol.astype(np.int64)
        # hot entry points (raw addresses, see HotCall)
        self._step_raw = _typed(lib, "sioc_step", [_vp, _vp, _vp, _vp, _d, _d, _vp, _vp, _vp, _d,
                                                   _i, _i, _vp, _vp, _vp, _vp])
        self._ioc_raw = _typed(lib, "sioc_ioc_step", [_vp, _vp, _vp, _vp, _d, _d] + [_vp] * 7
                               + [_d, _i, _i] + [_vp] * 7)
        self._phi_raw = _typed(lib, "sioc_phi_max", [_vp, _vp, _d], _d)

    def workspace(self) -> np.ndarray:
        """A fresh workspace (float64 buffer) for one caller; never share it across threads."""
        return np.zeros(self.workspace_words)

    def eval_newton(self, ws, qk, pk, x, tk, eta, sigma=None, fext=None):
        """(F (n+s,), J (n+s, n+s)) of eq (30) without the input term and eq (34)."""
        dm = self._dims
        nx = self.nx
        sig = _padded(sigma, dm["d"], dm["d1"], "sigma")
        fe = _padded(fext, 3 * dm["nf"], dm["f1"], "fext")
        F = np.zeros(nx)
        J = np.zeros((nx, nx), order="F")
        _call(self._eval_newton, ws, _v(qk), _v(pk), _v(x), float(tk), float(eta), sig, fe, F, J)
        return F, J

    def eval_inputs(self, ws, q):
        """(A (n, m), W (n, d)) at q."""
        dm = self._dims
        A = np.zeros((dm["n"], dm["m1"]), order="F")
        W = np.zeros((dm["n"], dm["d1"]), order="F")
        _call(self._eval_inputs, ws, _v(q), A, W)
        return A[:, :dm["m"]], W[:, :dm["d"]]

    def eval_output(self, ws, q):
        """(y (r,), dy/dq (r, n)) at q."""
        dm = self._dims
        r1 = max(1, dm["r"])
        y = np.zeros(r1)
        Y = np.zeros((r1, dm["n"]), order="F")
        _call(self._eval_output, ws, _v(q), y, Y)
        return y[:dm["r"]], Y[:dm["r"]]

    def eval_newton_sparse(self, ws, qk, pk, x, tk, eta, sigma=None, fext=None):
        """(F (n+s,), J as a scipy.sparse.csc_matrix (n+s, n+s)) as generated (eq 34, CCS)."""
        import scipy.sparse as sps
        dm = self._dims
        sig = _padded(sigma, dm["d"], dm["d1"], "sigma")
        fe = _padded(fext, 3 * dm["nf"], dm["f1"], "fext")
        F = np.zeros(self.nx)
        Jnz = np.zeros(self.jnz)
        _call(self._eval_newton_sparse, ws, _v(qk), _v(pk), _v(x), float(tk), float(eta), sig, fe,
              F, Jnz)
        cp, rows = self.jacobian_pattern
        return F, sps.csc_matrix((Jnz, rows, cp), shape=(self.nx, self.nx))

    def set_solver(self, ws, mode: str = "sparse", tau: float = 0.0) -> None:
        """Newton linear solver of workspace ``ws``: ``"sparse"`` (static-pivot sparse LU,
        dense partial-pivoting fallback when a pivot is below ``tau`` times its column;
        ``tau <= 0``: the default 1e-8; ``tau > 1`` forces the fallback) or ``"dense"``."""
        modes = {"sparse": 0, "dense": 1}
        if mode not in modes:
            raise ValueError(f"solver mode must be one of {sorted(modes)}, got {mode!r}")
        check_buffer(ws, self.workspace_words, "workspace")
        _call(self._set_solver, ws, modes[mode], float(tau))

    def _pattern_values(self, J) -> np.ndarray:
        """CCS values of the scipy.sparse J on the library's pattern (ShapeError if J has
        entries outside it)."""
        import scipy.sparse as sps
        cp, rows = self.jacobian_pattern
        A = sps.csc_matrix(J, shape=(self.nx, self.nx))
        pat = sps.csc_matrix((np.ones(len(rows)), rows, cp), shape=(self.nx, self.nx))
        if (abs(A) - abs(A).multiply(pat)).count_nonzero():
            raise ShapeError(f"{self.name}: J has entries outside the Newton matrix pattern")
        cols = np.repeat(np.arange(self.nx), np.diff(cp))
        return np.ascontiguousarray(np.asarray(A[rows, cols]).ravel(), dtype=float)

    def newton_solve(self, ws, J, b):
        """Solve J x = b with the workspace's solver; J a scipy.sparse matrix on (a subset
        of) the library's pattern.  Returns (status, x, fallback) with status 0 or 3
        (singular) and fallback 1 when the dense LU was used."""
        Jnz = self._pattern_values(J)
        x = np.array(b, dtype=float)
        fb = np.zeros(1, dtype=np.intc)
        st = _call(self._newton_solve, ws, Jnz, x, fb)
        return int(st), x, int(fb[0])

    def newton_solve_t(self, ws, J, B):
        """Solve J' X = B (transposed) with the workspace's solver; J as in
        :meth:`newton_solve`, B (n+s,) or (n+s, k).  Returns (status, X, fallback)."""
        Jnz = self._pattern_values(J)
        B = np.asarray(B, dtype=float)
        if B.ndim not in (1, 2) or B.shape[0] != self.nx:
            raise ShapeError(f"{self.name}: B must have {self.nx} rows, got shape {B.shape}")
        X = np.array(B.reshape(self.nx, -1), dtype=float, order="F")
        fb = np.zeros(1, dtype=np.intc)
        st = _call(self._newton_solve_t, ws, Jnz, X, X.shape[1], fb)
        return int(st), X.reshape(B.shape), int(fb[0])

    def output_sensitivity(self, ws, qk, pk, x, tk, eta, C, sigma=None, fext=None):
        """C[:, :n] J(x)^-1 B(q_k) (rows x m; eqs 32, 34, 40) by the core's transposed solves
        (``output_sensitivity`` in core.c); C (rows, n).  Returns (status, out, fallback)."""
        dm = self._dims
        sig = _padded(sigma, dm["d"], dm["d1"], "sigma")
        fe = _padded(fext, 3 * dm["nf"], dm["f1"], "fext")
        C = np.asarray(C, dtype=float)
        if C.ndim != 2 or C.shape[1] != dm["n"]:
            raise ShapeError(f"{self.name}: C must have shape (rows, {dm['n']}), got {C.shape}")
        rows = C.shape[0]
        Cf = np.zeros((max(1, rows), dm["n"]), order="F")
        Cf[:rows] = C
        out = np.zeros((max(1, rows), dm["m1"]), order="F")
        fb = np.zeros(1, dtype=np.intc)
        st = _call(self._output_sens, ws, _v(qk), _v(pk), _v(x), float(tk), float(eta), sig, fe, Cf,
                   rows, Cf.shape[0], out, fb)
        return int(st), out[:rows, :dm["m"]].copy(), int(fb[0])

    def set_ioc_mode(self, ws, mode: str = "auto", profile: bool = False) -> None:
        """How the IOC iterations of workspace ``ws`` get zeta2 = C J^-1 B: ``"transposed"``
        (r transposed solves and one solve of J^-1 (B u)), ``"reference"`` (xi2 = J^-1 B by
        m solves, as before issue 11's IOC scaling), or ``"auto"`` (the default of a fresh
        workspace: the reference for m <= 3 inputs, else the transposed solves, whose
        blocks of 16 right-hand sides cost less than m single solves; see csrc/core.c).
        ``profile``: time the phases of every IOC iteration (see :meth:`ioc_profile`;
        diagnostics build only)."""
        modes = self.IOC_MODES
        if mode not in modes:
            raise ValueError(f"IOC mode must be one of {sorted(modes)}, got {mode!r}")
        if profile:
            self._need_diagnostics("the IOC phase profile")
        check_buffer(ws, self.workspace_words, "workspace")
        _call(self._set_ioc_mode, ws, modes[mode], int(bool(profile)))

    #: initial guesses of :meth:`set_ioc_guess`
    IOC_GUESSES = {"paper": 0, "extrapolate": 1}

    def set_ioc_guess(self, ws, guess: str = "paper") -> None:
        """Initial guess x^(0) of the IOC iteration of workspace ``ws``: ``"paper"``
        (x^(0) = x_k = (q_k, lambda_k), the paper's, the default) or ``"extrapolate"`` (q_k
        plus the increment q_{k+1} - q_k of the workspace's last converged step, when q_k
        continues that step - within half of it of its q_{k+1}; see ``sioc_ioc_step``).  Forgets the last step."""
        if guess not in self.IOC_GUESSES:
            raise ValueError(f"IOC guess must be one of {sorted(self.IOC_GUESSES)}, got {guess!r}")
        check_buffer(ws, self.workspace_words, "workspace")
        _call(self._set_ioc_guess, ws, self.IOC_GUESSES[guess])

    def set_posture_rows(self, ws, r0: int, k: int, refresh: int) -> None:
        """Output rows r0 .. r0+k-1 of workspace ``ws`` as posture rows whose part of the QP's
        Hessian is recomputed at the first iteration of every ``refresh``-th IOC step (and
        at the third and later iterations of a step) and reused in between, with the exact
        gradient (``sioc_set_posture_rows``); ``refresh = 0`` or ``k = 0``: every iteration
        exact.  The weights passed to the IOC step must not couple those rows with the
        others.  Forgets the cached Hessian."""
        check_buffer(ws, self.workspace_words, "workspace")
        r = self._dims["r"]
        if not (0 <= r0 and 0 <= k and r0 + k <= r and refresh >= 0):
            raise ShapeError(f"{self.name}: posture rows {r0}..{r0 + k - 1} (refresh {refresh}) "
                             f"outside the {r} output rows, or refresh < 0")
        _call(self._set_posture_rows, ws, int(r0), int(k), int(refresh))

    #: phases of :meth:`ioc_profile`
    IOC_PHASES = ("eval_F_J", "factor", "xi1_output", "zeta2", "qp_assembly", "qp", "update")

    def phi_max(self, ws, q, t) -> float:
        """max |Phi(q, t)|."""
        return float(_call(self._phi_typed, ws, _v(q), float(t)))

    def ioc_psi(self, ws, qk, pk, x, tk, eta, yref, sigma, fext, Q, R, lo, hi, Qv, yref_k):
        """One IOC iteration from x (the map psi of Remark 2): (status, x_new, u)."""
        xo = np.zeros(self.nx)
        uo = np.zeros(self._dims["m1"])
        st = _call(self._psi, ws, qk, pk, _v(x), float(tk), float(eta), yref, sigma, fext, Q, R, lo, hi,
                       xo, uo, Qv, yref_k)
        return int(st), xo, uo[:self._dims["m"]]

    def ioc_debug(self, ws, qk, pk, x, tk, eta, yref, sigma, fext, Q, R, lo, hi, Qv, yref_k):
        """One IOC iteration from x exposing its QP: dict of H, g, u_unc, z (2m,), z_rows
        (2r,: the multipliers of the joint-limit rows, see ``sioc_set_state_limits``), u,
        zeta1, zeta2, e, vd, x_new, qpinfo (8,) and the status (see ``sioc_ioc_debug`` in
        core.c)."""
        dm = self._dims
        m, r, m1, r1 = dm["m"], dm["r"], dm["m1"], max(1, dm["r"])
        H = np.zeros((m1, m1), order="F"); g = np.zeros(m1); uu = np.zeros(m1)
        z = np.zeros(2 * m1 + 2 * r1); u = np.zeros(m1); Z = np.zeros((r1, m1), order="F")
        e = np.zeros(r1); vd = np.zeros(r1); xn = np.zeros(self.nx); info = np.zeros(8)
        z1 = np.zeros(r1)
        st = _call(self._debug, ws, qk, pk, _v(x), float(tk), float(eta), yref, sigma, fext, Q, R, lo,
                         hi, Qv, yref_k, H, g, uu, z, u, Z, e, vd, xn, info, z1)
        return dict(status=int(st), H=H[:m, :m].copy(), g=g[:m].copy(), u_unc=uu[:m].copy(),
                    z=np.concatenate([z[:m], z[m:2 * m]]), z_rows=z[2 * m:2 * m + 2 * r].copy(),
                    u=u[:m].copy(), zeta1=z1[:r].copy(), zeta2=Z[:r, :m].copy(),
                    e=e[:r].copy(), vd=vd[:r].copy(), x_new=xn, qpinfo=info)

    def set_state_limits(self, ws, lo, hi, relax: float) -> None:
        """Joint limits lo <= theta(q_{k+1}) <= hi (nl,) on the last nl output rows of
        workspace ``ws`` (``sioc_set_state_limits``; nl = 0 switches them off)."""
        r1 = max(1, self._dims["r"])
        lo, hi = np.asarray(lo, float).ravel(), np.asarray(hi, float).ravel()
        nl = lo.size
        if hi.size != nl or nl > self._dims["r"]:
            raise ShapeError(f"{self.name}: joint limits need lo, hi of one size <= r = {self._dims['r']}, "
                             f"got {lo.size} and {hi.size}")
        lb, hb = np.zeros(r1), np.zeros(r1)
        lb[:nl], hb[:nl] = lo, hi
        if _call(self._set_limits, ws, int(nl), lb, hb, float(relax)) != 0:
            raise ShapeError(f"{self.name}: sioc_set_state_limits rejected nl = {nl}, relax = {relax!r} "
                             "(NaN bounds or relax not in (0, inf))")

    def state_limits_call(self, ws, lo: np.ndarray, hi: np.ndarray, relax: float):
        """``f()`` copying the joint limits ``lo``, ``hi`` (nl,) into workspace ``ws``
        (``sioc_set_state_limits``, buffers resolved once and kept alive by ``f``); f returns
        0, or -1 if the C side rejected them (NaN)."""
        check_buffer(ws, self.workspace_words, "workspace")
        nl = lo.size if isinstance(lo, np.ndarray) else -1
        for a, nm in ((lo, "lo"), (hi, "hi")):
            if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.ndim == 1
                    and a.flags.c_contiguous and a.size == nl and 0 < nl <= self._dims["r"]):
                raise ShapeError(f"joint limit {nm} must be a contiguous float64 vector of 1..r entries, "
                                 f"the same for lo and hi")
        f, w, pl, ph = self._set_limits_raw, ws.ctypes.data, lo.ctypes.data, hi.ctypes.data

        def set_state_limits(_f=f, _w=w, _n=int(nl), _l=pl, _h=ph, _r=float(relax),
                             _keep=(ws, lo, hi)) -> int:
            return _f(_w, _n, _l, _h, _r)
        return set_state_limits

    def step_call(self, ws, qk, pk, lamk, u, sigma, fext, q1, lam1, p1, info, *, eta, eps,
                  max_iter, want_phi=1) -> HotCall:
        """Pre-resolved ``sioc_step`` on the given buffers; call it with t_k."""
        dm = self._dims
        n, s = dm["n"], dm["s"]
        for a, k, nm in ((ws, self.workspace_words, "workspace"), (qk, n, "qk"), (pk, n, "pk"),
                         (lamk, s, "lamk"), (u, dm["m1"], "u"), (sigma, dm["d1"], "sigma"),
                         (fext, dm["f1"], "fext"), (q1, n, "q1"), (lam1, s, "lam1"),
                         (p1, n, "p1"), (info, 8, "info")):
            check_buffer(a, k, nm)
        return HotCall(self._step_raw, [ws, qk, pk, lamk, 0.0, float(eta), u, sigma, fext,
                                        float(eps), int(max_iter), int(want_phi), q1, lam1, p1,
                                        info], time_index=4)

    def ioc_step_call(self, ws, qk, pk, lamk, yref, sigma, fext, Q, R, lo, hi, q1, lam1, p1, u,
                      info, Qv, yref_k, *, eta, eps, max_iter, want_phi=1) -> HotCall:
        """Pre-resolved ``sioc_ioc_step`` on the given buffers; call it with t_k."""
        dm = self._dims
        n, s, m, r = dm["n"], dm["s"], dm["m"], dm["r"]
        for a, k, nm in ((ws, self.workspace_words, "workspace"), (qk, n, "qk"), (pk, n, "pk"),
                         (lamk, s, "lamk"), (yref, r, "yref"), (sigma, dm["d1"], "sigma"),
                         (fext, dm["f1"], "fext"), (Q, r * r, "Q"), (R, m * m, "R"),
                         (lo, m, "u_min"), (hi, m, "u_max"), (q1, n, "q1"), (lam1, s, "lam1"),
                         (p1, n, "p1"), (u, m, "u"), (info, 10, "info"), (Qv, r * r, "Qv"),
                         (yref_k, r, "yref_k")):
            check_buffer(a, k, nm)
        for a, nm in ((Q, "Q"), (R, "R"), (Qv, "Qv")):
            if not a.flags.f_contiguous:
                raise ShapeError(f"{nm} must be column-major")
        return HotCall(self._ioc_raw, [ws, qk, pk, lamk, 0.0, float(eta), yref, sigma, fext, Q, R,
                                       lo, hi, float(eps), int(max_iter), int(want_phi), q1, lam1,
                                       p1, u, info, Qv, yref_k], time_index=4)

    def input_rate_call(self, ws, Su_prev: np.ndarray):
        """``f()`` copying ``Su_prev`` (m,) = S u_prev of the input-rate term into workspace ``ws``
        (``sioc_set_input_rate``); both buffers are checked here and kept alive by ``f``."""
        check_buffer(ws, self.workspace_words, "workspace")
        if not (isinstance(Su_prev, np.ndarray) and Su_prev.dtype == np.float64 and Su_prev.ndim == 1
                and Su_prev.flags.c_contiguous and Su_prev.size >= max(1, self.sizes.m)):
            raise ShapeError(f"S u_prev must be a contiguous float64 vector of {self.sizes.m} entries")
        f = _typed(self.lib, "sioc_set_input_rate", [_vp, _vp], _i)
        w, a = ws.ctypes.data, Su_prev.ctypes.data

        def set_input_rate(_f=f, _w=w, _a=a, _keep=(ws, Su_prev)) -> int:
            return _f(_w, _a)
        return set_input_rate

    def phi_max_call(self, ws):
        """``f(q, t) -> max |Phi(q, t)|`` on workspace ``ws``; q must be a float64 array of
        shape (n,) (the caller has checked its shape and finiteness); a non-contiguous q
        is copied."""
        check_buffer(ws, self.workspace_words, "workspace")
        f, w = self._phi_raw, ws.ctypes.data

        def phi_max(q: np.ndarray, t: float, _f=f, _w=w, _keep=ws) -> float:
            if not q.flags.c_contiguous:
                q = np.ascontiguousarray(q)
            return _f(_w, q.ctypes.data, t)
        return phi_max


class _LoopUnit:
    """The binding of ``csrc/loop.c`` in a model library: the chunked open-loop steps, the
    controller's C entry (``sioc_ioc_endpoint_step``) and its terms, the output rate and the
    limit bounds it computes (the chunked closed loop is :class:`Rollout`).  A part of
    :class:`ModelLibrary`."""

    def step_rows_call(self, ws, Q, P, L, t, U, S, FX, phi, its, *, eta, eps, max_iter,
                       want_phi=1) -> StepRows:
        """``sioc_step_rows`` bound to the arrays of one run (see :class:`StepRows`)."""
        return StepRows(self, ws, Q, P, L, t, U, S, FX, phi, its, eta=eta, eps=eps,
                        max_iter=max_iter, want_phi=want_phi)

    def ioc_checked_step_call(self, ioc_hot: HotCall, project_tol: float, *, ref_fn=None,
                              dist_fn=None) -> "StructCall":
        """``sioc_ioc_checked_step`` (csrc/loop.c, through its struct form) on the buffers of the
        ``sioc_ioc_step`` call ``ioc_hot`` (from :meth:`ioc_step_call`, already checked): the
        measurement checks of the IOC (finite q_k, p_k, y~, sigma; max |Phi| <= project_tol) in
        C, then the step; returns :data:`LOOP_PYTHON` when the Python side must take the step.
        ``ref_fn`` (r entries) / ``dist_fn`` (d entries): generated functions of time
        (:class:`sioc.compiled.time_function.CompiledTimeFunction`) that the C entry evaluates
        into y~ at t_k + eta / sigma at t_k + eta/2 before the step (kept alive by the call)."""
        if ioc_hot.func is not self._ioc_raw:
            raise ShapeError("ioc_checked_step_call needs a call built by ioc_step_call")
        a = ioc_hot.args
        s = IOCArgs()
        for i, nm in enumerate(("ws", "qk", "pk", "lamk")):
            setattr(s, nm, a[i])
        for i, nm in enumerate(("yref", "sigma", "fext", "Q", "R", "umin", "umax"), start=6):
            setattr(s, nm, a[i])
        for i, nm in enumerate(("q1", "lam1", "p1", "u", "info", "Qv", "yref_k"), start=16):
            setattr(s, nm, a[i])
        s.eta, s.eps, s.maxit, s.want_phi = a[5], a[13], a[14], a[15]
        s.project_tol = float(project_tol)
        for nm, fn, size in (("ref", ref_fn, self.sizes.r), ("dist", dist_fn, self.sizes.d)):
            if fn is not None and fn.size != size:
                raise ShapeError(f"{nm}_fn: a generated function of {fn.size} entries, need {size}")
            getattr(s, nm).set(None if fn is None else fn.c_entry())
        f = _typed(self.lib, "sioc_ioc_checked_step_args", [ctypes.POINTER(IOCArgs)])
        return StructCall(f, s, (ioc_hot._keep, ref_fn, dist_fn))

    def ioc_endpoint_step_call(self, checked: "StructCall", post: "PostLibrary", *, rows_in, Av, Ad, Aa, e0, ed0, qdot, ydot, rows,
                               ref_fn=None, dist_fn=None, terms=None) -> "EndpointCall":
        """``sioc_ioc_endpoint_step`` (csrc/loop.c): the checked IOC step ``checked`` (from
        :meth:`ioc_checked_step_call`) with the end-point velocity term's data computed in C from
        the measured state: qdot_k by the sparse KKT solve of ``post`` (the model's
        post-processing unit of the model's library, :mod:`sioc.compiled.postprocess`; a workspace of its own here),
        ydot_k = dy/dq(q_k) qdot_k, the soft-start blend of the reference rows and the effective
        y~_k of the core's velocity term (see :class:`EndpointArgs`).

        Buffers (float64, C-contiguous, checked here and kept alive by the call): ``rows_in``
        (5, r) raw reference rows at t_k + eta, t_k + eta +- h, t_k, t_k + 2 eta, written by the
        caller before each call; ``Av``, ``Ad``, ``Aa`` (r, r) the maps of ``SymplecticIOC._velocity_target``;
        ``e0``, ``ed0`` (r,) the soft start's offset (m) and rate (m/s); outputs ``qdot`` (n,),
        ``ydot`` (r,), scratch ``rows`` (5, r).  The scalars (t0, Ts, h, flags) are fields of
        the returned call's ``args``.  ``ref_fn`` (r entries, with its rate) / ``dist_fn`` (d
        entries): :class:`sioc.compiled.time_function.CompiledTimeFunction` that the C entry
        evaluates itself (the reference rows into ``rows_in``, sigma(t_k + eta/2) into the step's
        sigma), kept alive by the call; None: the caller writes those values before each call.
        ``terms``: a :class:`StepTermsArgs` of :meth:`step_terms` (delay, limit bounds), None:
        none; the caller keeps it and its buffers alive."""
        if not isinstance(checked, StructCall):
            raise ShapeError("ioc_endpoint_step_call needs a call built by ioc_checked_step_call")
        if (post.n, post.s) != (self.sizes.n, self.sizes.s):
            raise ShapeError(f"post-processing unit with n, s = {post.n, post.s}, model library "
                             f"{self.sizes.n, self.sizes.s}")
        n, r = self.sizes.n, self.sizes.r
        for a, shape, nm in ((rows_in, (5, r), "rows_in"), (Av, (r, r), "Av"),
                             (Ad, (r, r), "Ad"), (Aa, (r, r), "Aa"), (e0, (r,), "e0"), (ed0, (r,), "ed0"),
                             (qdot, (n,), "qdot"), (ydot, (r,), "ydot"), (rows, (5, r), "rows")):
            if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.shape == shape
                    and a.flags.c_contiguous):
                raise ShapeError(f"{nm}: need a C-contiguous float64 array of shape {shape}, got "
                                 f"{type(a).__name__} {getattr(a, 'dtype', '')} {getattr(a, 'shape', '')}")
        post_ws = np.zeros_like(post._ws)
        fb = np.zeros(1, dtype=np.intc)
        e = EndpointArgs()
        e.step = ctypes.addressof(checked.args)
        e.post_fn = ctypes.cast(post.lib.sioc_post_rows, _vp).value
        e.post_ws = post_ws.ctypes.data
        for nm, arr in (("RW", rows_in), ("Av", Av), ("Ad", Ad), ("Aa", Aa), ("e0", e0),
                        ("ed0", ed0), ("qdot", qdot), ("ydot", ydot), ("rows", rows), ("post_fb", fb)):
            setattr(e, nm, arr.ctypes.data)
        e.yref, e.yref_k = checked.args.yref, checked.args.yref_k
        e.ext = 0 if terms is None else ctypes.addressof(terms)
        for nm, fn, size in (("ref", ref_fn, r), ("dist", dist_fn, self.sizes.d)):
            if fn is not None and (fn.size != size or (nm == "ref" and not fn.rate)):
                raise ShapeError(f"{nm}_fn: a generated function of {fn.size} entries (rate {fn.rate}), "
                                 f"need {size}" + (" with its rate" if nm == "ref" else ""))
            getattr(e, nm).set(None if fn is None else fn.c_entry())
        f = _typed(self.lib, "sioc_ioc_endpoint_step", [ctypes.POINTER(EndpointArgs), _d])
        return EndpointCall(f, e, checked, (post, post_ws, fb, rows_in, Av, Ad, Aa, e0, ed0,
                                            qdot, ydot, rows, ref_fn, dist_fn))

    def step_terms(self, *, delay: int = 0, pend=None, psig=None, pfx=None, pred_ws=None,
                   pred_eps: float = 1e-7, pred_maxit: int = 50, known: bool = False,
                   limits=None, qdm=None, joint=None) -> tuple:
        """The :class:`StepTermsArgs` of ``sioc_ioc_endpoint_step`` and the buffers it points to
        (keep both alive; pass the first to :meth:`ioc_endpoint_step_call` as ``terms``).

        ``delay`` d >= 0 with ``pend`` (d, m) the pending inputs (a ring; ``args.head`` is its
        oldest row), ``psig`` (d, max(1, d_sigma)) sigma rows the caller fills when the C side
        has no generated disturbance (``known``: the internal model includes sigma), ``pfx``
        (d, 3 nf) point forces (None when nf = 0), ``pred_ws`` the predictor's own workspace
        (:meth:`workspace`), ``pred_eps`` / ``pred_maxit`` its Newton settings.  ``limits``:
        None, or (r0, lo0, hi0, half_vmax, lookahead, relax, lo, hi) - the first output row of
        the nl joint coordinates, their static bounds (nl,), (eta/2) vmax (nl,), the look-ahead
        flag, the relaxation weight and the (nl,) buffers the bounds of each step go to.
        ``qdm``: an (n,) buffer for the measured velocity (used while ``args.meas`` = 1 or
        ``args.joint`` = 1).  ``joint``: None, or (embedding, post) - the generated tree embedding
        (a :class:`GeneratedFunction` (theta, theta_dot) -> (q, qdot); the caller writes its
        inputs) and the :class:`PostLibrary` whose ``sioc_post_momentum`` gives p = M qdot
        (a workspace of its own here); joint-coordinate measurements while ``args.joint`` = 1."""
        sz = self.sizes
        t = StepTermsArgs()
        keep = []

        def ptr(a, shape, nm):
            if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.shape == shape
                    and a.flags.c_contiguous):
                raise ShapeError(f"{nm}: need a C-contiguous float64 array of shape {shape}, got "
                                 f"{type(a).__name__} {getattr(a, 'dtype', '')} {getattr(a, 'shape', '')}")
            keep.append(a)
            return a.ctypes.data

        if delay:
            check_buffer(pred_ws, self.workspace_words, "predictor workspace")
            keep.append(pred_ws)
            t.pred_ws = pred_ws.ctypes.data
            t.pend = ptr(pend, (delay, sz.m), "pend")
            t.psig = ptr(psig, (delay, max(1, sz.d)), "psig")
            if sz.nf:
                t.pfx = ptr(pfx, (delay, 3 * sz.nf), "pfx")
            for nm, k in (("pq", sz.n), ("pp", sz.n), ("pl", max(1, sz.s)), ("pq1", sz.n),
                          ("pl1", max(1, sz.s)), ("pp1", sz.n), ("pinfo", 8)):
                setattr(t, nm, ptr(np.zeros(k), (k,), nm))
            t.delay, t.pred_eps, t.pred_maxit, t.known = int(delay), float(pred_eps), int(pred_maxit), int(known)
        if limits is not None:
            r0, lo0, hi0, half_vmax, lookahead, relax, lo, hi = limits
            nl = lo0.shape[0]
            if not (0 <= r0 and r0 + nl == sz.r):
                raise ShapeError(f"limit rows {r0}..{r0 + nl} must be the last of the {sz.r} outputs")
            for nm, a in (("lim_lo0", lo0), ("lim_hi0", hi0), ("half_vmax", half_vmax), ("lim_lo", lo),
                          ("lim_hi", hi)):
                setattr(t, nm, ptr(a, (nl,), nm))
            t.nl, t.r0, t.lim_vel, t.lim_lookahead, t.relax = nl, int(r0), 1, int(bool(lookahead)), float(relax)
        if qdm is not None:
            t.qdm = ptr(qdm, (sz.n,), "qdm")
        if joint is not None:
            keep += list(self.bind_joint_terms(t, *joint, qdm))
        return t, tuple(keep)

    def bind_joint_terms(self, t: "StepTermsArgs", emb: "GeneratedFunction", post: "PostLibrary",
                         qdm: np.ndarray) -> tuple:
        """Fill the joint-coordinate fields of ``t`` (see :meth:`step_terms`): the embedding's C
        entry, ``post``'s ``sioc_post_momentum`` on a workspace of its own; ``qdm`` must be the
        terms' measured-velocity buffer.  Returns what the caller keeps alive."""
        sz = self.sizes
        if (post.n, post.s) != (sz.n, sz.s) or emb.outputs[0].size != sz.n or emb.outputs[1].size != sz.n \
                or t.qdm != qdm.ctypes.data:
            raise ShapeError(f"joint-coordinate terms need the terms' qdm and an embedding / post library "
                             f"of n = {sz.n}")
        e = emb.c_entry()
        t.jfn, t.jarg, t.jres, t.jiw, t.jw = e["fn"], e["arg"], e["res"], e["iw"], e["w"]
        t.jq, t.jqd = e["out0"], e["out1"]
        mom_ws = np.zeros_like(post._ws)
        t.mom_fn = ctypes.cast(post.lib.sioc_post_momentum, _vp).value
        t.mom_ws = mom_ws.ctypes.data
        return (emb, post, mom_ws)

    def output_rate_call(self, ws, q: np.ndarray, qd: np.ndarray, ydot: np.ndarray):
        """``f()``: ``sioc_output_rate`` - ydot (r,) = dy/dq(q) qd from the buffers ``q``, ``qd``
        (n,), the computation of ``sioc_ioc_endpoint_step`` (scratch: workspace ``ws``)."""
        check_buffer(ws, self.workspace_words, "workspace")
        for a, nm, k in ((q, "q", self.sizes.n), (qd, "qd", self.sizes.n), (ydot, "ydot", self.sizes.r)):
            check_buffer(a, k, nm)
        f = _typed(self.lib, "sioc_output_rate", [_vp, _vp, _vp, _vp], _i)
        args = (ws.ctypes.data, q.ctypes.data, qd.ctypes.data, ydot.ctypes.data)

        def output_rate(_f=f, _a=args, _keep=(ws, q, qd, ydot)) -> int:
            return _f(*_a)
        return output_rate

    def limit_bounds_call(self, ws, terms: "StepTermsArgs", q: np.ndarray, qd: np.ndarray, eta: float):
        """``f()`` -> 0 or -1: ``sioc_state_limit_bounds`` - the joint-limit bounds of ``terms``
        (:meth:`step_terms` with ``limits``) from the state in the buffers ``q``, ``qd`` (n,),
        into the workspace ``ws`` and the terms' bound buffers (the computation of
        ``sioc_ioc_endpoint_step``, for the controller's full path)."""
        check_buffer(ws, self.workspace_words, "workspace")
        for a, nm in ((q, "q"), (qd, "qd")):
            check_buffer(a, self.sizes.n, nm)
        f = _typed(self.lib, "sioc_state_limit_bounds", [_vp, _vp, _vp, _vp, _d], _i)
        args = (ws.ctypes.data, ctypes.addressof(terms), q.ctypes.data, qd.ctypes.data, float(eta))

        def limit_bounds(_f=f, _a=args, _keep=(ws, terms, q, qd)) -> int:
            return _f(*_a)
        return limit_bounds


class _DiagnosticsUnit:
    """The binding of ``csrc/diagnostics.c``, compiled into the diagnostics build of a model
    library only (benchmarks, profiling).  A part of :class:`ModelLibrary`."""

    def _bind_diagnostics(self, lib: ctypes.CDLL, W) -> None:
        """The entry points of the diagnostics build (present only there)."""
        dm = self._dims
        n, nx, d1, f1 = dm["n"], self.nx, dm["d1"], dm["f1"]
        #: the diagnostics build (csrc/diagnostics.c: :meth:`bench_phase`, :meth:`ioc_profile`,
        #: :meth:`sparse_factor_compare`, :meth:`lu_solve`, :meth:`noop`), see
        #: :meth:`sioc.compiled.functions.CompiledModel.library`
        self.diagnostics = _has(lib, "sioc_bench_phase")
        if self.diagnostics:
            self._lu_solve = _typed(lib, "sioc_lu_solve", [W, mat(nx, nx), vec(nx)])
            self._bench = _typed(lib, "sioc_bench_phase",
                                 [W, _i, _i, vec(n), vec(n), vec(nx), _d, _d, vec(d1), vec(f1)], _d)
            self._factor_compare = _typed(lib, "sioc_sparse_factor_compare", [W, vec(self.jnz), vec(5)])
            self._ioc_profile = _typed(lib, "sioc_ioc_profile", [W, vec(8), _i])
            #: the empty C call ``sioc_noop`` (the cost of a ctypes call)
            self.noop = _typed(lib, "sioc_noop", [])

    def _need_diagnostics(self, what: str) -> None:
        if not self.diagnostics:
            raise CompilationError(f"{self.name}: {what} is in the diagnostics build of the model library "
                                   "only: CompiledModel.library(variant, diagnostics=True), or set "
                                   "SIOC_DIAGNOSTICS=1 before the library is built")

    def noop(self) -> int:
        """The empty C call ``sioc_noop`` (diagnostics build; replaced by the C function there)."""
        self._need_diagnostics("sioc_noop")

    def sparse_factor_compare(self, ws, J) -> dict:
        """The factorization in use of J (scipy.sparse on the library's pattern) against the
        table form (``sioc_sparse_factor_compare``, diagnostics build): their return codes
        (``code``, ``code_tab``), the max |difference| of their L and U (``d_tab``), the form in
        use (``factor_form``: "straight-line", "head+tables" - the straight-line columns of
        sparse.straight_line_columns, then the table form - or "tables"; ``straight_line``:
        the first) and the max difference between the solve in use and the table form's
        (``d_solve``)."""
        self._need_diagnostics("sparse_factor_compare")
        out = np.zeros(5)
        _call(self._factor_compare, ws, self._pattern_values(J), out)
        return dict(code=int(out[0]), code_tab=int(out[1]), d_tab=float(out[2]),
                    straight_line=bool(out[3] == 1.0),
                    factor_form=("tables", "straight-line", "head+tables")[int(out[3])],
                    d_solve=float(out[4]))

    #: modes of :meth:`set_ioc_mode` (the codes of csrc/core.c's SIOC_IOC_*)
    IOC_MODES = {"auto": 0, "reference": 1, "transposed": 2}

    def ioc_profile(self, ws, reset: bool = True) -> dict:
        """Accumulated time (ns) per IOC phase since the last reset (needs
        ``set_ioc_mode(..., profile=True)``; diagnostics build) and the number of iterations
        timed."""
        self._need_diagnostics("ioc_profile")
        out = np.zeros(8)
        _call(self._ioc_profile, ws, out, int(bool(reset)))
        d = {k: float(v) for k, v in zip(self.IOC_PHASES, out[:7])}
        d["iterations"] = int(out[7])
        return d

    def lu_solve(self, ws, J, b) -> np.ndarray:
        """Solve J x = b (J (n+s, n+s), b (n+s,)) by the core's dense LU: (status, x),
        status 0 or 3 (singular); diagnostics build."""
        self._need_diagnostics("lu_solve")
        Jf = np.array(J, dtype=float, order="F")
        x = np.array(b, dtype=float)
        st = _call(self._lu_solve, ws, Jf, x)
        return st, x

    def bench_phase(self, ws, kind, reps, qk, pk, x, tk, eta, sigma=None, fext=None) -> float:
        """Mean time (ns) of one phase inside C (``sioc_bench_phase`` in csrc/diagnostics.c:
        0 F, J evaluation; 1 LU factor + solve; ...; diagnostics build)."""
        self._need_diagnostics("bench_phase")
        dm = self._dims
        sig = _padded(sigma, dm["d"], dm["d1"], "sigma")
        fe = _padded(fext, 3 * dm["nf"], dm["f1"], "fext")
        return float(_call(self._bench, ws, int(kind), int(reps), _v(qk), _v(pk), _v(x), float(tk),
                                 float(eta), sig, fe))


class ModelLibrary(_CoreUnit, _LoopUnit, _DiagnosticsUnit):
    """Typed binding of one model library (model code + C core): one part per C unit
    (:class:`_CoreUnit`, :class:`_LoopUnit`, :class:`_DiagnosticsUnit`; the post-processing
    unit is :class:`PostLibrary`).

    Parameters
    ----------
    lib : ctypes.CDLL
        The loaded library.
    sizes : object with n, s, m, r, d, nf
        The CompiledModel's sizes; checked against ``sioc_sizes`` of the library.
    variant : {"midpoint", "start"}
        Scheme variant the library must have been built for.
    name : str
        Model name (for messages).

    Raises
    ------
    CompilationError
        If the library's compiled sizes differ from ``sizes`` (a model changed after
        ``compile_model``, or a stale library).
    """

    def __init__(self, lib: ctypes.CDLL, sizes, variant: str, name: str = "model"):
        self.lib = lib
        self.name = name
        f = _typed(lib, "sioc_sizes", [ivec(8)])
        out = np.zeros(8, dtype=np.intc)
        f(out)
        got = LibrarySizes(*(int(v) for v in out[:6]), "start" if out[6] else "midpoint")
        want = LibrarySizes(int(sizes.n), int(sizes.s), int(sizes.m), int(sizes.r), int(sizes.d),
                            int(sizes.nf), variant)
        if got != want:
            raise CompilationError(
                f"model {name!r}: the compiled C library has sizes {got} but the CompiledModel "
                f"has {want}; the model was changed after compile_model (compile it again)")
        self.sizes = want
        n, s, m, r, d, nf = want.n, want.s, want.m, want.r, want.d, want.nf
        self.nx = n + s
        m1, d1, f1 = max(1, m), max(1, d), max(1, 3 * nf)
        self._dims = dict(n=n, s=s, m=m, r=r, d=d, nf=nf, m1=m1, d1=d1, f1=f1)
        nbytes = int(_typed(lib, "sioc_workspace_size", [])())
        if nbytes <= 0:
            raise CompilationError(f"model {name!r}: sioc_workspace_size returned {nbytes}")
        self.workspace_words = (nbytes + 7) // 8
        W = vec(self.workspace_words)
        self._bind_core(lib, W)
        self._bind_diagnostics(lib, W)


def _v(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


def _padded(a, k: int, k1: int, name: str) -> np.ndarray:
    out = np.zeros(k1)
    if a is not None and k:
        a = np.asarray(a, dtype=float)
        if a.shape != (k,):
            raise ShapeError(f"{name} must have shape ({k},), got {a.shape}")
        out[:k] = a
    return out


# --------------------------------------------------------------------------- post-processing
class PostLibrary:
    """Typed binding of the post-processing unit of a model library (``csrc/post.c``, generated by
    :mod:`sioc.compiled.postprocess`): velocities, energies and outputs over rows of a trajectory."""

    def __init__(self, lib: ctypes.CDLL, sizes, name: str = "model"):
        self.lib, self.name = lib, name
        out = np.zeros(4, dtype=np.intc)
        _typed(lib, "sioc_post_sizes", [ivec(4)])(out)
        if (int(out[0]), int(out[1]), int(out[2])) != (int(sizes.n), int(sizes.s), int(sizes.r)):
            raise CompilationError(f"model {name!r}: the post-processing unit has n, s, r = "
                                   f"{tuple(int(v) for v in out[:3])}, the CompiledModel {sizes}")
        self.n, self.s, self.r, self.knz = (int(v) for v in out)
        words = (int(_typed(lib, "sioc_post_workspace_size", [])()) + 7) // 8
        self._ws = np.zeros(words)
        self._f = _typed(lib, "sioc_post_rows", [_vp, _i, _vp, _vp, _vp, _vp, _vp, _vp, _vp, _d, _vp])
        self._mom = _typed(lib, "sioc_post_momentum", [_vp, _vp, _vp, _d, _vp, _vp])
        self._fb = np.zeros(1, dtype=np.intc)
        self.fallbacks = 0

    def rows(self, q, p, t, *, qdot=None, kinetic=None, potential=None, y=None, tau: float = 0.0) -> int:
        """Rows of q (N, n), p (N, n), t (N,) into the given outputs (see
        :func:`sioc.compiled.postprocess.postprocess_rows`); returns the singular rows.

        Not re-entrant: the binding owns one workspace (one caller at a time)."""
        N = int(q.shape[0]) if isinstance(q, np.ndarray) and q.ndim == 2 else -1
        _rows_ok(q, N, self.n, "q")
        _rows_ok(t, N, 1, "t")
        if qdot is not None or kinetic is not None or potential is not None:
            _rows_ok(p, N, self.n, "p")
            if qdot is None:
                raise ShapeError("energies need the qdot output")
        for a, w, nm in ((qdot, self.n, "qdot"), (kinetic, 1, "kinetic"), (potential, 1, "potential"),
                         (y, self.r, "y")):
            if a is not None:
                _rows_ok(a, N, w, nm)
        if N == 0:
            return 0
        addr = lambda a: None if a is None else a.ctypes.data   # noqa: E731
        bad = self._f(self._ws.ctypes.data, N, q.ctypes.data, addr(p), t.ctypes.data, addr(qdot),
                      addr(kinetic), addr(potential), addr(y), float(tau), self._fb.ctypes.data)
        self.fallbacks = int(self._fb[0])
        return int(bad)


class PostVelocity:
    """qdot (n,) of one state (q, p, t) by the post-processing unit's sparse KKT solve
    ([M Phi_q^T; Phi_q 0][qdot; mu] = [p; -Phi_t], ``csrc/post.c``) through a pre-bound call
    with its own workspace and buffers: re-entrant across objects (one per caller, e.g. a
    plant), about the cost of the C solve plus a few microseconds.  The returned array is
    a reused buffer."""

    def __init__(self, post: PostLibrary):
        self._f, n = post._f, post.n
        self._mom_f = post._mom
        self._pm, self._rm, self._vm = np.zeros(n), np.zeros(1), np.zeros(n)
        self._ws = np.zeros_like(post._ws)
        self._q, self._p, self._t = np.zeros((1, n)), np.zeros((1, n)), np.zeros(1)
        self._qd, self._fb = np.zeros((1, n)), np.zeros(1, dtype=np.intc)
        self._args = (self._ws.ctypes.data, 1, self._q.ctypes.data, self._p.ctypes.data,
                      self._t.ctypes.data, self._qd.ctypes.data, None, None, None, 0.0,
                      self._fb.ctypes.data)
        self.qdot = self._qd[0]
        self._ws_addr, self._q_addr = self._ws.ctypes.data, self._q.ctypes.data
        self._vm_addr, self._pm_addr, self._rm_addr = self._vm.ctypes.data, self._pm.ctypes.data, self._rm.ctypes.data

    def __call__(self, q, p, t: float) -> np.ndarray:
        """qdot at (q (n,), p (n,), t s) (ShapeError for other shapes); NaN entries when the
        KKT matrix is singular (the return value of :meth:`singular` says so)."""
        q0, p0 = self._q[0], self._p[0]
        if np.shape(q) != q0.shape or np.shape(p) != p0.shape:
            raise ShapeError(f"q and p must have shape {q0.shape}, got {np.shape(q)} and {np.shape(p)}")
        q0[:] = q; p0[:] = p; self._t[0] = t
        self._bad = int(self._f(*self._args))
        return self.qdot

    @property
    def singular(self) -> bool:
        """The last call's KKT matrix was singular (its qdot is NaN)."""
        return bool(getattr(self, "_bad", 0))

    def momentum(self, q, qdot, t: float):
        """(p (n,), r) of a measured (q, qdot) at t (s): p = M(q) qdot and r = max |Phi_q qdot +
        Phi_t| (kept rows), by ``sioc_post_momentum`` (ShapeError for other shapes than (n,)).
        p is a reused buffer."""
        q0 = self._q[0]
        if np.shape(q) != q0.shape or np.shape(qdot) != q0.shape:
            raise ShapeError(f"q and qdot must have shape {q0.shape}, got {np.shape(q)} and {np.shape(qdot)}")
        q0[:] = q; self._vm[:] = qdot
        self._mom_f(self._ws_addr, self._q_addr, self._vm_addr, float(t), self._pm_addr, self._rm_addr)
        return self._pm, float(self._rm[0])


# --------------------------------------------------------------------------- LCP library
class LCPLibrary:
    """Typed binding of the standalone Lemke / IOC-QP library (sizes vary per call, so
    shapes are checked in the wrappers)."""

    def __init__(self, lib: ctypes.CDLL):
        self.lib = lib
        self.work_size = _typed(lib, "sioc_lemke_work_size", [_i])
        self.iwork_size = _typed(lib, "sioc_lemke_iwork_size", [_i])
        self.qp_work_size = _typed(lib, "sioc_ioc_qp_work_size", [_i])
        self.qp_iwork_size = _typed(lib, "sioc_ioc_qp_iwork_size", [_i])
        V, IV = vec(), ivec()
        F2 = np.ctypeslib.ndpointer(dtype=np.float64, ndim=2, flags="F_CONTIGUOUS")
        self._lemke = _typed(lib, "sioc_lemke", [_i, F2, V, V, V, _i, V, IV, IV])
        self._qp = _typed(lib, "sioc_ioc_qp", [_i, F2, V, V, V, _i, V, V, V, V, V, IV])
        self.qp_rows_work_size = _typed(lib, "sioc_ioc_qp_rows_work_size", [_i, _i])
        self.qp_rows_iwork_size = _typed(lib, "sioc_ioc_qp_rows_iwork_size", [_i, _i])
        self._qp_rows = _typed(lib, "sioc_ioc_qp_rows", [_i, F2, V, V, V, _i, F2, _i, V, V, _d, _i,
                                                         V, V, V, V, V, IV])

    def lemke(self, M: np.ndarray, q: np.ndarray, max_pivots: int = 0):
        """(return code, z, w, pivots) of ``sioc_lemke`` on M (n, n), q (n,)."""
        n = q.shape[0]
        if M.shape != (n, n) or q.ndim != 1:
            raise ShapeError(f"sioc_lemke: M must be ({n}, {n}), got {M.shape}")
        Mf = np.asfortranarray(M, dtype=np.float64)
        qc = np.ascontiguousarray(q, dtype=np.float64)
        z, w = np.zeros(n), np.zeros(n)
        work = np.zeros(max(1, self.work_size(n)))
        iwork = np.zeros(max(1, self.iwork_size(n)), dtype=np.intc)
        piv = np.zeros(1, dtype=np.intc)
        rc = _call(self._lemke, n, Mf, qc, z, w, int(max_pivots), work, iwork, piv)
        return int(rc), z, w, int(piv[0])

    def ioc_qp(self, H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               max_pivots: int = 0):
        """(status, u, u_unc, z (2m,), info (5,)) of ``sioc_ioc_qp`` (see csrc/iocqp.c)."""
        m = g.shape[0]
        if H.shape != (m, m) or lo.shape != (m,) or hi.shape != (m,):
            raise ShapeError(f"sioc_ioc_qp: inconsistent shapes H {H.shape}, g {g.shape}, "
                             f"u_min {lo.shape}, u_max {hi.shape}")
        Hf = np.asfortranarray(H, dtype=np.float64)
        u, uu, z, info = np.zeros(m), np.zeros(m), np.zeros(2 * m), np.zeros(5)
        work = np.zeros(max(1, self.qp_work_size(m)))
        iwork = np.zeros(max(1, self.qp_iwork_size(m)), dtype=np.intc)
        st = _call(self._qp, m, Hf, _v(g), _v(lo), _v(hi), int(max_pivots), u, uu, z, info, work, iwork)
        return int(st), u, uu, z, info

    def ioc_qp_rows(self, H, g, lo, hi, G, glo, ghi, relax: float, max_pivots: int = 0):
        """(status, u, u_unc, z (2m + 2p,), info (8,)) of ``sioc_ioc_qp_rows`` (csrc/iocqp.c):
        the QP with the box lo <= u <= hi and the rows glo <= G u <= ghi, G (p, m)."""
        m = g.shape[0]
        G = np.asarray(G, dtype=np.float64)
        p = G.shape[0] if G.ndim == 2 else -1
        if (H.shape != (m, m) or lo.shape != (m,) or hi.shape != (m,) or G.ndim != 2
                or G.shape[1] != m or glo.shape != (p,) or ghi.shape != (p,)):
            raise ShapeError(f"sioc_ioc_qp_rows: inconsistent shapes H {H.shape}, g {g.shape}, u_min "
                             f"{lo.shape}, u_max {hi.shape}, G {G.shape}, glo {glo.shape}, ghi {ghi.shape}")
        Hf = np.asfortranarray(H, dtype=np.float64)
        Gf = np.asfortranarray(G) if p > 0 else np.zeros((1, m), order="F")
        u, uu, z, info = np.zeros(m), np.zeros(m), np.zeros(2 * m + 2 * max(p, 0)), np.zeros(8)
        work = np.zeros(max(1, self.qp_rows_work_size(m, max(p, 0))))
        iwork = np.zeros(max(1, self.qp_rows_iwork_size(m, max(p, 0))), dtype=np.intc)
        gl = _v(glo) if p > 0 else np.zeros(1)
        gh = _v(ghi) if p > 0 else np.zeros(1)
        st = _call(self._qp_rows, m, Hf, _v(g), _v(lo), _v(hi), int(p), Gf, max(1, int(p)), gl, gh,
                   float(relax), int(max_pivots), u, uu, z, info, work, iwork)
        return int(st), u, uu, z, info


# --------------------------------------------------------------------------- NMPC1 RPROP
class RpropLibrary:
    """Typed binding of NMPC1's ``sioc_nmpc1_rprop`` (see sioc.controllers.nmpc).

    Parameters
    ----------
    lib : ctypes.CDLL
    nx0, nu, ny, ns : int
        Lengths of the initial state, the stacked inputs U (m*N), the stacked reference
        and the stacked disturbance (at least 1).
    n_iw, n_w : int
        CasADi work sizes of the generated cost function.
    """

    def __init__(self, lib: ctypes.CDLL, nx0: int, nu: int, ny: int, ns: int, n_iw: int, n_w: int):
        self.lib = lib
        self.sizes = dict(x0=nx0, U=nu, Y=ny, S=max(1, ns), lo=nu, hi=nu)
        self._iw = np.zeros(max(1, n_iw), dtype=np.int64)
        self._w = np.zeros(max(1, n_w))
        self._J = np.zeros(1)
        self._its = np.zeros(1, dtype=np.intc)
        sz = self.sizes
        self._fn = _typed(lib, "sioc_nmpc1_rprop",
                          [vec(sz["x0"]), vec(nu), vec(sz["Y"]), vec(sz["S"]), vec(nu), vec(nu),
                           _i, _d, _d, _d, _d, _d, vec(1), ivec(1), vec(self._iw.size, np.int64),
                           vec(self._w.size)])

    def run(self, x0, U, Y, S, lo, hi, iters, step0, smin, smax, inc, dec):
        """RPROP in place on the flat U buffer; returns (status, iterations, cost)."""
        st = _call(self._fn, x0, U, Y, S, lo, hi, int(iters), float(step0), float(smin), float(smax),
                      float(inc), float(dec), self._J, self._its, self._iw, self._w)
        return int(st), int(self._its[0]), float(self._J[0])


# --------------------------------------------------------------------------- generated functions
class GeneratedFunction:
    """Typed binding of one CasADi-generated C function with dense inputs and outputs,
    ``int name(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w,
    int mem)`` with ``casadi_int`` = ``long long int`` (the CodeGenerator option sioc uses).

    The binding owns every buffer: one float64 input buffer per input (``inputs[i]``, nnz_in(i)
    entries, column-major for matrices), one output buffer per output (``outputs[i]``), the
    pointer tables ``arg`` / ``res`` (uintp arrays holding the buffers' addresses; the raw
    addresses exist only here) and the CasADi work arrays ``iw`` (int64) and ``w``.

    Two entry points, as for the model library:

    * :meth:`call_checked`: ``sioc``'s typed declaration (``ndpointer`` of the exact lengths
      of the pointer tables and work arrays); used once at construction to check that the
      symbol evaluates;
    * :meth:`call`: the hot call with the same arguments resolved once (about 1 us).

    Parameters
    ----------
    lib : ctypes.CDLL
    name : str
        The C symbol.
    nnz_in, nnz_out : sequence of int
        Lengths of the dense inputs / outputs.
    sz_arg, sz_res, sz_iw, sz_w : int
        CasADi's ``sz_arg()``, ``sz_res()``, ``sz_iw()``, ``sz_w()`` of the function.
    """

    def __init__(self, lib: ctypes.CDLL, name: str, nnz_in: Sequence[int], nnz_out: Sequence[int],
                 sz_arg: int, sz_res: int, sz_iw: int, sz_w: int):
        if len(nnz_in) > max(1, sz_arg) or len(nnz_out) > max(1, sz_res):
            raise CompilationError(f"{name}: {len(nnz_in)} inputs / {len(nnz_out)} outputs do not "
                                   f"fit sz_arg = {sz_arg} / sz_res = {sz_res}")
        self.lib, self.name = lib, name
        self.inputs = [np.zeros(int(k)) for k in nnz_in]
        self.outputs = [np.zeros(int(k)) for k in nnz_out]
        self._arg = np.zeros(max(1, int(sz_arg)), dtype=np.uintp)
        self._res = np.zeros(max(1, int(sz_res)), dtype=np.uintp)
        for i, b in enumerate(self.inputs):
            self._arg[i] = b.ctypes.data
        for i, b in enumerate(self.outputs):
            self._res[i] = b.ctypes.data
        self._iw = np.zeros(max(1, int(sz_iw)), dtype=np.int64)
        self._w = np.zeros(max(1, int(sz_w)))
        self._typed = _typed(lib, name, [vec(self._arg.size, np.uintp), vec(self._res.size, np.uintp),
                                         vec(self._iw.size, np.int64), vec(self._w.size), _i])
        raw = _typed(lib, name, [_vp, _vp, _vp, _vp, _i])
        self._hot = HotCall(raw, [self._arg, self._res, self._iw, self._w, 0], time_index=4)

    def call_checked(self) -> int:
        """Evaluate through the typed declaration; the C return value (0: success)."""
        return int(_call(self._typed, self._arg, self._res, self._iw, self._w, 0))

    def call(self) -> int:
        """Evaluate on the current input buffers (hot path); the C return value (0: success)."""
        return self._hot(0)

    def c_entry(self) -> dict:
        """The raw addresses for a call from C (csrc/loop.c's ``sioc_timefn``): the function
        (``fn``), its pointer tables and work arrays (``arg``, ``res``, ``iw``, ``w``) and the
        buffers (``in0``, ``in1``... ``out0``, ``out1``...).  The caller keeps this binding
        alive while C holds them."""
        d = {"fn": ctypes.cast(self.lib[self.name], _vp).value, "arg": self._arg.ctypes.data,
             "res": self._res.ctypes.data, "iw": self._iw.ctypes.data, "w": self._w.ctypes.data}
        d.update({f"in{i}": b.ctypes.data for i, b in enumerate(self.inputs)})
        d.update({f"out{i}": b.ctypes.data for i, b in enumerate(self.outputs)})
        return d
