"""Functions of time generated as C: a reference path y~(t) with its exact rate, a known
disturbance sigma(t) (:class:`CompiledTimeFunction`).

Built from a symbolic form ``(expr, params, values)`` (``Reference.symbolic``,
``TimeFunction.symbolic``): the generated code has the inputs t, the parameters p and an
additive offset c, so it depends only on the form (a circle of another radius reuses the
cached library) and c carries values that change during a run (a posture held at the initial
joint angles).  The IOC's C step (``sioc_ioc_endpoint_step``) calls the same code as the
Python side, so both paths see the same bits.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from ..errors import OptionsError

__all__ = ["CompiledTimeFunction", "compile_time_function"]


class _NoForm(OptionsError):
    """``symbolic(t)`` returned None: nothing to generate."""


class CompiledTimeFunction:
    """y(t) = expr(t, p) + c (size,) and, with ``rate``, dy/dt (size,) (CasADi's AD), as C.

    Parameters
    ----------
    symbolic : callable
        ``symbolic(t) -> (expr, params, values)`` for a scalar CasADi SX ``t``.
    size : int
        Entries of expr.
    rate : bool
        Also generate dy/dt.

    Attributes
    ----------
    offset : ndarray (size,)
        c, the generated code's input buffer (write into it; zeros at construction).
    """

    def __init__(self, symbolic: Callable, size: int, *, rate: bool = True):
        import casadi as cs
        from .cfunction import CFunction
        t = cs.SX.sym("t")
        form = symbolic(t)
        if form is None:
            raise _NoForm("no symbolic form")
        expr, p, values = form
        expr = cs.vec(cs.SX(expr))
        values = np.asarray(values, dtype=float).ravel()
        if expr.numel() != size or p.numel() != values.size or not np.all(np.isfinite(values)):
            raise OptionsError(f"symbolic form with {expr.numel()} entries (size {size}), {p.numel()} "
                               f"parameters for {values.size} finite values")
        c = cs.SX.sym("c", size)
        outs = [expr + c] + ([cs.jacobian(expr, t)] if rate else [])
        self.size, self.rate = int(size), bool(rate)
        self._f = CFunction(cs.Function("sioc_timefn", [t, p, c], outs), "sioc_timefn")
        b = self._f._bind
        self._t, self._p, self.offset = b.inputs
        self._p[:] = values
        self._y = b.outputs[0]
        self._yd = b.outputs[1] if rate else None
        self._call = b.call

    def _eval(self, t: float) -> None:
        self._t[0] = t
        if self._call() != 0:                      # pragma: no cover - generated arithmetic only
            raise OptionsError("the generated time function failed")

    def value(self, t: float) -> np.ndarray:
        """y(t) (size,), a new array."""
        self._eval(t)
        return self._y.copy()

    def derivative(self, t: float) -> np.ndarray:
        """dy/dt at t (size,), a new array."""
        self._eval(t)
        return self._yd.copy()

    def c_entry(self) -> dict:
        """Raw addresses for csrc/loop.c's ``sioc_timefn`` (see ``GeneratedFunction.c_entry``):
        fn, arg, res, iw, w, t (in0), y (out0), yd (out1 or 0)."""
        d = self._f._bind.c_entry()
        return {"fn": d["fn"], "arg": d["arg"], "res": d["res"], "iw": d["iw"], "w": d["w"],
                "t": d["in0"], "y": d["out0"], "yd": d.get("out1", 0)}


def compile_time_function(symbolic: Callable, size: int, *, rate: bool = True,
                          what: str = "time function") -> CompiledTimeFunction | None:
    """A :class:`CompiledTimeFunction`, or None when there is no symbolic form (``symbolic(t)``
    returns None) or it cannot be generated (a RuntimeWarning naming ``what`` and the reason);
    the caller then evaluates in Python."""
    try:
        return CompiledTimeFunction(symbolic, size, rate=rate)
    except _NoForm:
        return None
    except Exception as exc:     # noqa: BLE001 - a form CasADi cannot generate: the Python path
        import warnings
        warnings.warn(f"{what}: its symbolic form is not used ({type(exc).__name__}: {exc}); it is "
                      "evaluated in Python", RuntimeWarning, stacklevel=3)
        return None
