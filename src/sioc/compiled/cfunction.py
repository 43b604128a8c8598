"""A CasADi function generated as C and called through ctypes (:class:`CFunction`).

Used by the per-step hot paths of the baselines (joint rates, the joint-space ODE, NMPC1),
where a CasADi call from Python costs tens of microseconds.  The ctypes declarations (typed
``ndpointer`` arguments) and the raw buffer addresses live in
:class:`sioc.compiled.binder.GeneratedFunction`; this module only generates the code and
checks the inputs (entry counts, no broadcasting).
"""
from __future__ import annotations

import numpy as np

from ..errors import ModelError, ShapeError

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
    model_opt_level : bool
        Compile at the optimisation level of the generated model units
        (:func:`sioc.compiled.functions._unit_opt_level`: -O1 for small code, -Og for large)
        instead of the library's -O3: for large straight-line model code, whose gcc time
        grows fast with the level (a 64-link chain's state maps: minutes at -O3).

    Calling returns a tuple of NumPy arrays: vectors as (k,), matrices as (rows, cols).  The
    arrays are reused buffers: copy them to keep values across calls.
    """

    def __init__(self, f, name: str, *, expand: bool = True, model_opt_level: bool = False):
        import casadi as cs
        from . import cbuild
        from .binder import GeneratedFunction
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
        text = cg.dump()
        flags = None
        if model_opt_level:
            from .functions import _unit_opt_level
            flags = {f"{name}.c": (f"-{_unit_opt_level(text)}",)}
        lib = cbuild.build_library({f"{name}.c": text}, f"sioc_fn_{name}", unit_flags=flags)
        self.name = name
        self.n_in, self.n_out = fd.n_in(), fd.n_out()
        # every ctypes declaration and raw address lives in the binder
        self._bind = GeneratedFunction(lib, name, [fd.nnz_in(i) for i in range(self.n_in)],
                                       [fd.nnz_out(i) for i in range(self.n_out)],
                                       fd.sz_arg(), fd.sz_res(), fd.sz_iw(), fd.sz_w())
        self._in = self._bind.inputs
        self.in_shapes = [tuple(fd.size_in(i)) for i in range(self.n_in)]
        shapes = [fd.size_out(i) for i in range(self.n_out)]
        self._out = [b if c == 1 else b.reshape(c, r).T
                     for b, (r, c) in zip(self._bind.outputs, shapes)]
        if self._bind.call_checked() != 0:      # the typed path once: the symbol evaluates
            raise ModelError(f"{name}: evaluation at zero inputs failed")

    def __call__(self, *inputs):
        """Evaluate at ``inputs`` (one array per input: a vector (k,), a matrix (rows, cols),
        or any array with rows*cols entries in column-major order; a scalar only for a
        1-entry input).  Returns the tuple of output arrays (reused buffers).

        Raises
        ------
        ModelError
            Wrong number of inputs, or the generated code reports a failure.
        ShapeError
            An input whose number of entries differs from the function's (no broadcasting),
            or that is not numeric.
        """
        if len(inputs) != self.n_in:
            raise ModelError(f"{self.name}: expected {self.n_in} inputs, got {len(inputs)}")
        for i, (buf, a) in enumerate(zip(self._in, inputs)):
            try:
                flat = np.ravel(np.asarray(a, dtype=float), order="F")
            except (TypeError, ValueError):
                raise ShapeError(f"{self.name}: input {i} must be numeric, got {type(a).__name__}") from None
            if flat.size != buf.size:
                raise ShapeError(f"{self.name}: input {i} must have {buf.size} entries "
                                 f"(shape {self.in_shapes[i]}), got shape {np.shape(a)}")
            buf[:] = flat
        if self._bind.call() != 0:
            raise ModelError(f"{self.name}: evaluation failed")
        return tuple(self._out)
