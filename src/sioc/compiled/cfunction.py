"""A CasADi function generated as C and called through ctypes (:class:`CFunction`).

Used by the per-step hot paths of the baselines (joint rates, the joint-space ODE, NMPC1),
where a CasADi call from Python costs tens of microseconds.
"""
from __future__ import annotations

import numpy as np

from ..errors import ModelError

__all__ = ["CFunction"]


class CFunction:
    """A CasADi SX function generated as C, compiled once (cached by :mod:`sioc.compiled.cbuild`)
    and called through ctypes with preallocated dense buffers - about a microsecond per call
    instead of the tens of microseconds of a CasADi call from Python.

    Parameters
    ----------
    f : casadi.Function
        An SX function, or an MX function (expanded to SX unless ``expand`` is False, which
        keeps its calls of SX sub-functions as separate C functions: far smaller code for
        repeated sub-graphs); inputs must be dense.
    name : str
        C symbol and cache-file prefix (letters, digits, underscores).
    expand : bool
        Expand MX functions to SX before generating code.

    Calling returns a tuple of NumPy arrays: vectors as (k,), matrices as (rows, cols).  The
    arrays are reused buffers: copy them to keep values across calls.
    """

    def __init__(self, f, name: str, *, expand: bool = True):
        import ctypes
        import casadi as cs
        from . import cbuild
        if f.is_a("SXFunction") or expand:
            if not f.is_a("SXFunction"):
                f = f.expand()
            sym_in = f.sx_in()
        else:                       # keep an MX graph of SX sub-functions (compact code)
            sym_in = f.mx_in()
        outs = f.call(sym_in)
        fd = cs.Function(name, sym_in, [cs.densify(o) for o in outs])
        cg = cs.CodeGenerator(f"{name}.c", {"with_header": False, "casadi_int": "long long int"})
        cg.add(fd)
        lib = cbuild.build_library({f"{name}.c": cg.dump()}, f"sioc_fn_{name}")
        fun = getattr(lib, name)
        fun.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
        fun.restype = ctypes.c_int
        self._lib = lib
        self._fun = fun
        self.name = name
        self.n_in, self.n_out = fd.n_in(), fd.n_out()
        self._in = [np.zeros(fd.nnz_in(i)) for i in range(self.n_in)]
        self._out_flat = [np.zeros(fd.nnz_out(i)) for i in range(self.n_out)]
        shapes = [fd.size_out(i) for i in range(self.n_out)]
        self._out = [b if c == 1 else b.reshape(c, r).T for b, (r, c) in zip(self._out_flat, shapes)]
        arg = (ctypes.c_void_p * max(1, fd.sz_arg()))()
        res = (ctypes.c_void_p * max(1, fd.sz_res()))()
        for i, b in enumerate(self._in):
            arg[i] = b.ctypes.data
        for i, b in enumerate(self._out_flat):
            res[i] = b.ctypes.data
        self._iw = np.zeros(max(1, fd.sz_iw()), dtype=np.int64)
        self._w = np.zeros(max(1, fd.sz_w()))
        self._arg, self._res = arg, res
        self._args = (ctypes.addressof(arg), ctypes.addressof(res), self._iw.ctypes.data, self._w.ctypes.data, 0)

    def __call__(self, *inputs):
        if len(inputs) != self.n_in:
            raise ModelError(f"{self.name}: expected {self.n_in} inputs, got {len(inputs)}")
        for buf, a in zip(self._in, inputs):
            buf[:] = np.ravel(a, order="F") if np.ndim(a) > 1 else a
        if self._fun(*self._args) != 0:
            raise ModelError(f"{self.name}: evaluation failed")
        return tuple(self._out)
