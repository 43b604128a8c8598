"""One closed loop: a controller and a plant stepped together, recorded into a Result.

The loop reads exactly the attributes of the protocols in :mod:`sioc.interfaces`
(:class:`~sioc.interfaces.Controller`: ``name``, ``eta``, ``u_min``, ``u_max``, ``reference``,
``stats``, ``reset``, ``step``; :class:`~sioc.interfaces.Plant`: ``name``, ``eta``, ``model``,
``initial``, ``phi_max``, ``reset``, ``advance``).  Run semantics are those of
:func:`sioc.simulate` (module docstring of :mod:`sioc.integrators.simulate`): a failing step
returns the partial Result with status ``"failed"`` and ``metadata["failure"]`` (or raises with
``raise_on_failure=True``), a KeyboardInterrupt is re-raised with the partial Result (status
``"interrupted"``) as ``exc.result``.
"""
from __future__ import annotations

import math
import time

import numpy as np

from ..errors import MeasurementError, OptionsError, RunFailure, RunInputError, ShapeError
from ..integrators.simulate import (allocate, as_run_failure, check_step_size, failure_metadata, finish_run, outputs,
                                    steps_between)
from ..interfaces import Controller, Plant, Status, StepStats, disturbance_value
from ..results import Result

__all__ = ["run_closed_loop", "check_pairing"]

_CONTROLLER_ATTRS = ("name", "eta", "u_min", "u_max", "reference", "stats", "reset", "step")
_PLANT_ATTRS = ("name", "eta", "model", "initial", "phi_max", "reset", "advance")


def check_pairing(controller, plant) -> None:
    """OptionsError unless ``controller`` / ``plant`` follow the protocols of
    :mod:`sioc.interfaces` and agree on the sampling period eta and the input size."""
    for obj, proto, attrs, what in ((controller, Controller, _CONTROLLER_ATTRS, "controller"),
                                    (plant, Plant, _PLANT_ATTRS, "plant")):
        if not isinstance(obj, proto):
            missing = [a for a in attrs if not hasattr(obj, a)]
            raise OptionsError(f"{what} {type(obj).__name__} does not implement sioc.interfaces.{proto.__name__}: "
                               f"missing {missing}")
    ce, pe = float(controller.eta), float(plant.eta)
    if not (math.isfinite(ce) and math.isfinite(pe)) or abs(ce - pe) > 1e-12 * max(abs(ce), abs(pe)):
        raise OptionsError(f"controller {controller.name!r} samples at eta = {ce!r} s but plant {plant.name!r} "
                           f"advances eta = {pe!r} s per step; they must agree (the controller's internal "
                           "model would predict a different interval than the plant holds u over)")
    m = plant.model.sizes.m
    for nm in ("u_min", "u_max"):
        b = np.asarray(getattr(controller, nm), float)
        if b.shape != (m,):
            raise OptionsError(f"controller {controller.name!r}: {nm} has shape {b.shape}, the plant model "
                               f"has m = {m} inputs")


def run_closed_loop(controller, plant, t_final: float, *, reference=None, disturbance=None,
                    spectral_radius_every: int = 0, progress: bool = False,
                    desc: str | None = None, metadata: dict | None = None,
                    raise_on_failure: bool = False, check_eta: bool = True,
                    error_threshold: float | None = None, error_after: float = 0.0) -> Result:
    """Run ``controller`` against ``plant`` from the plant's initial state to ``t_final``.

    Parameters
    ----------
    controller : sioc.interfaces.Controller
        ``reset(state)``, ``step(t, state) -> u`` (m,), ``name``, ``eta``, ``u_min``, ``u_max``,
        ``reference``, ``stats``.
    plant : sioc.interfaces.Plant
        ``reset() -> state``, ``advance(u) -> state``, ``name``, ``eta``, ``model``, ``initial``,
        ``phi_max``.  Its eta must equal the controller's (OptionsError otherwise).
    t_final : float
        End time (s); at least one step (t_final >= t0 + eta/2), OptionsError otherwise.
    reference : callable, optional
        y~(t) for the record (default: ``controller.reference``).
    disturbance : callable, optional
        sigma(t) (d,) for the record; a scalar, another shape or NaN is a RunInputError.
    spectral_radius_every : int
        Record the spectral radius of psi (Remark 2) every this many steps (0: never; needs a
        controller with ``psi_spectral_radius``).
    progress : bool
        Show a progress bar.
    raise_on_failure : bool
        Raise the step's :class:`~sioc.errors.RunFailure` (partial Result as ``exc.result``)
        instead of returning the failed Result.
    check_eta : bool
        Check the plant's eta against its model's highest natural frequency
        (:func:`sioc.integrators.simulate.check_step_size`).
    error_threshold : float, optional
        Degradation criterion: if any |y_i - y~_i| (units of the output row: m, rad) exceeds
        it at a sample time t >= ``error_after`` (s), a run that otherwise completed ends
        with status ``degraded`` and a message naming the row, the time and the value
        (``metadata["degraded"]`` holds them).  None (default): no criterion.

    Returns
    -------
    Result
        t (N+1,), q (N+1, n), y, y_ref, error = y - y_ref (N+1, r), u (N+1, m) with u[k]
        applied over (t_{k-1}, t_k], iterations, pivots, relaxations (from ``controller.stats``),
        phi_max (N+1,), cpu_s (N+1,) controller time per step, spectral_radius (N+1,) (NaN where
        not computed), bound_violations (N+1,).  ``status`` is a :class:`~sioc.interfaces.Status`
        value; on a failure the arrays stop at the last valid sample and ``metadata["failure"]``
        holds type, step, time, residual and iterations of the error.
    """
    check_pairing(controller, plant)
    if error_threshold is not None:
        if isinstance(error_threshold, bool) or not isinstance(error_threshold, (int, float)) \
                or not (math.isfinite(error_threshold) and error_threshold > 0):
            raise OptionsError(f"error_threshold must be a finite number > 0 (units of the outputs), "
                               f"got {error_threshold!r}")
        if not (isinstance(error_after, (int, float)) and math.isfinite(error_after)):
            raise OptionsError(f"error_after must be a finite time (s), got {error_after!r}")
    if spectral_radius_every and not hasattr(controller, "psi_spectral_radius"):
        raise OptionsError(f"spectral_radius_every needs a controller with psi_spectral_radius; "
                           f"{controller.name!r} has none")
    cm = plant.model
    eta = float(plant.eta)
    ref = reference if reference is not None else controller.reference
    sz = cm.sizes
    init = plant.initial
    t0 = float(init.t)
    N = steps_between(t0, t_final, eta, f"run_closed_loop ({controller.name} on {plant.name})")
    if check_eta and getattr(init, "lam", None) is not None:
        check_step_size(cm, init.q, init.lam, eta, t0, what=f"run_closed_loop (plant {plant.name})")
    n, m, r, d = sz.n, sz.m, sz.r, sz.d
    f8, i4 = np.float64, np.int32
    A = allocate("run_closed_loop", N, {
        "t": ((), f8), "q": ((n,), f8), "p": ((n,), f8), "u": ((m,), f8), "y": ((r,), f8),
        "y_ref": ((r,), f8), "error": ((r,), f8), "sigma": ((d,), f8), "iterations": ((), i4),
        "pivots": ((), i4), "relaxations": ((), i4), "phi_max": ((), f8), "cpu_s": ((), f8),
        "spectral_radius": ((), f8), "bound_violations": ((), i4)})
    t = A["t"]; t[:] = t0 + eta * np.arange(N + 1)
    Q, P, U = A["q"], A["p"], A["u"]
    its, piv, rel, phi, viol = A["iterations"], A["pivots"], A["relaxations"], A["phi_max"], A["bound_violations"]
    cpu, rho = A["cpu_s"], A["spectral_radius"]
    cpu.fill(np.nan); rho.fill(np.nan)
    lo = np.asarray(controller.u_min, float)
    hi = np.asarray(controller.u_max, float)
    state = plant.reset()
    controller.reset(init)
    Q[0] = state.q
    P[0] = state.p if state.p is not None else np.nan
    phi[0] = plant.phi_max
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=N, desc=desc or f"{controller.name} on {cm.model.name}", unit="step", mininterval=0.5)
    failure = interrupt = None
    last = N
    k = 0
    wall = time.perf_counter()
    try:
        for k in range(N):
            c0 = time.perf_counter()
            u = controller.step(t[k], state)
            cpu[k + 1] = time.perf_counter() - c0
            u = np.asarray(u, dtype=float)
            if u.shape != (m,) or not np.all(np.isfinite(u)):
                raise RunInputError(f"controller {controller.name!r} returned u of shape {u.shape}"
                                    + (" with non-finite entries" if u.shape == (m,) else f" (need ({m},))")
                                    + f" at t = {t[k]:.6g} s", source="controller", step=k, time=t[k] + eta)
            viol[k + 1] = int(np.sum((u > hi) | (u < lo)))
            U[k + 1] = u
            cs: StepStats = controller.stats
            its[k + 1], piv[k + 1], rel[k + 1] = cs.iterations, cs.pivots, cs.relaxations
            if spectral_radius_every and k % spectral_radius_every == 0:
                rho[k + 1] = controller.psi_spectral_radius(t[k])
            state = plant.advance(u)
            Q[k + 1] = state.q
            P[k + 1] = state.p if state.p is not None else np.nan
            phi[k + 1] = plant.phi_max
            if bar is not None and (k & 255) == 0:
                bar.update(min(256, N - bar.n))
    except (RunFailure, ShapeError, MeasurementError) as exc:
        failure = as_run_failure(exc, k, float(t[k] + eta))
        last = k
    except KeyboardInterrupt as exc:
        interrupt = exc
        last = k
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - wall
    sl = slice(0, last + 1)
    y = outputs(cm, Q[sl], out=A["y"][sl])
    yref, sig, err = A["y_ref"][sl], A["sigma"][sl], A["error"][sl]
    try:       # the record of the reference and disturbance (also checked, at the sample times)
        if ref is not None:
            for j in range(last + 1):
                yref[j] = ref(t[j])
        else:
            yref.fill(np.nan)
        if disturbance is not None and d:
            for j in range(last + 1):
                sig[j] = disturbance_value(disturbance, float(t[j]), d, owner="run_closed_loop record", step=j)
    except (RunFailure, ShapeError, ValueError) as exc:
        if failure is None and interrupt is None:
            failure = as_run_failure(exc if isinstance(exc, (RunFailure, ShapeError)) else
                                     RunInputError(f"reference y~(t) for the record: {exc}", source="reference"),
                                     j, float(t[j]))
    np.subtract(y, yref, out=err)
    status = (Status.FAILED if failure is not None else Status.INTERRUPTED if interrupt is not None
              else Status.COMPLETED)
    message = ("" if status == Status.COMPLETED else f"{type(failure).__name__}: {failure}" if failure is not None
               else f"interrupted (KeyboardInterrupt) after step {last}")
    degraded = None
    if status == Status.COMPLETED and error_threshold is not None and r:
        window = t[sl] >= error_after - 1e-12 * max(1.0, abs(error_after))
        absd = np.where(window[:, None], np.abs(err), 0.0)
        absd = np.where(np.isnan(absd), np.inf, absd)
        j, i = np.unravel_index(int(np.argmax(absd)), absd.shape)
        if absd[j, i] > error_threshold:
            over = np.flatnonzero(np.any(absd > error_threshold, axis=1))
            names = [nm for o in cm.model.outputs for nm in ([o.name] * o.size)]
            degraded = {"row": int(i), "output": names[i] if i < len(names) else str(i),
                        "first_time": float(t[over[0]]), "worst_time": float(t[j]),
                        "worst_error": float(absd[j, i]), "threshold": float(error_threshold)}
            status = Status.DEGRADED
            message = (f"tracking error exceeded error_threshold = {error_threshold:.3g}: |y - y~| of output "
                       f"row {i} ({degraded['output']!r}) first above it at t = {t[over[0]]:.6g} s, worst "
                       f"{absd[j, i]:.3e} at t = {t[j]:.6g} s")
    meta = {"model": cm.model.name, "controller": controller.name, "plant": plant.name, "eta": eta,
            "t_final": float(t_final), "steps": last, "status": status, "message": message, "wall_time_s": wall,
            "bound_violations": int(viol[sl].sum())}
    if failure is not None:
        meta["failure"] = failure_metadata(failure)
    if degraded is not None:
        meta["degraded"] = degraded
    meta.update(metadata or {})
    arrays = {"t": t[sl], "q": Q[sl], "p": P[sl], "y": y, "y_ref": yref, "error": err,
                  "u": U[sl], "sigma": sig, "iterations": its[sl], "pivots": piv[sl], "phi_max": phi[sl],
                  "cpu_s": cpu[sl], "spectral_radius": rho[sl], "bound_violations": viol[sl],
                  "relaxations": rel[sl]}
    return finish_run(arrays, meta, partial=last < N, failure=failure, interrupt=interrupt,
                      raise_on_failure=raise_on_failure)
