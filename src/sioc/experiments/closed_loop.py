"""One closed loop: a controller and a plant stepped together, recorded into a Result.

The loop reads exactly the attributes of the protocols in :mod:`sioc.interfaces`
(:class:`~sioc.interfaces.Controller`: ``name``, ``eta``, ``u_min``, ``u_max``, ``reference``,
``stats``, ``reset``, ``step``; :class:`~sioc.interfaces.Plant`: ``name``, ``eta``, ``model``,
``initial``, ``phi_max``, ``reset``, ``advance``).  Run semantics are those of
:func:`sioc.simulate` (module docstring of :mod:`sioc.integrators.simulate`): a failing step
returns the partial Result with status ``"failed"`` and ``metadata["failure"]`` (or raises with
``raise_on_failure=True``), a KeyboardInterrupt is re-raised with the partial Result (status
``"interrupted"``) as ``exc.result``.

A controller and a plant that follow the rollout contract (``rollout_entry`` & co.:
:class:`~sioc.controllers.ioc.SymplecticIOC` for every option combination whose callables have
a symbolic form, :class:`~sioc.plants.InternalPlant`) run in chunks of :data:`LOOP_CHUNK` steps
inside C (``sioc_rollout_rows``, ``csrc/loop.c``) when :func:`compiled_pairing` allows it: the
plant's callables of a chunk (disturbance, point forces) are evaluated first, in the generic
loop's order, then the C loop calls the controller's own C entry (the call its ``step()``
makes) and the plant's ``sioc_step`` on the declared buffers of :class:`~sioc.interfaces.ControllerEntry`
and :class:`~sioc.plants.internal.PlantEntry`, and the objects take their state back through
``rollout_end``.  The records are those of the generic loop bit for bit (tests/test_golden.py,
tests/test_chunked_loops.py) except ``cpu_s`` (the controller's time measured in C); a step the
C loop cannot take like the generic loop - the soft start's first step, a measurement to
project, a callable that raises, a spectral-radius sample - runs through the generic code
between chunks.  The chunked loop is opt-in (``chunked=True``).
"""
from __future__ import annotations

import math
import time

import numpy as np

from ..errors import MeasurementError, OptionsError, RunFailure, RunInputError, ShapeError
from ..integrators.simulate import (allocate, as_run_failure, check_step_size, failure_metadata,
                                    finish_run, steps_between)
from ..interfaces import Controller, Plant, Status, StepStats, disturbance_value
from ..results import Result

__all__ = ["run_closed_loop", "check_pairing", "compiled_pairing", "LOOP_CHUNK"]

#: steps per call of the chunked C closed loop (a KeyboardInterrupt is seen between chunks)
LOOP_CHUNK = 256


def compiled_pairing(controller, plant) -> str | None:
    """None if ``run_closed_loop`` can run this pair in chunks of C steps, else the reason.

    The pair must follow the rollout contract: a controller with ``rollout_reason`` /
    ``rollout_entry`` / ``rollout_ready`` / ``rollout_begin`` / ``rollout_end`` /
    ``rollout_fail`` (:class:`~sioc.controllers.ioc.SymplecticIOC`: every option combination
    whose references and disturbances have a symbolic form, see its ``rollout_reason``) and a
    plant with ``rollout_reason`` / ``rollout_entry`` / ``rollout_end``
    (:class:`~sioc.plants.InternalPlant`), of equal n and m.  Steps whose measurement must be
    projected, the soft start's first step, steps whose callables raise and steps recording the
    spectral radius run through the generic code inside a chunked run."""
    for obj, names, what in ((controller, _ROLLOUT_CONTROLLER, "controller"), (plant, _ROLLOUT_PLANT, "plant")):
        missing = [nm for nm in names if not callable(getattr(obj, nm, None))]
        if missing:
            return f"{what} {type(obj).__name__} has no rollout contract ({', '.join(missing)})"
    for obj in (controller, plant):
        why = obj.rollout_reason()
        if why is not None:
            return why
    cl, pl = controller.rollout_entry().library, plant.rollout_entry().library
    if (cl.sizes.n, cl.sizes.m) != (pl.sizes.n, pl.sizes.m):
        return f"controller model n, m = {cl.sizes.n, cl.sizes.m}, plant model {pl.sizes.n, pl.sizes.m}"
    return None


_ROLLOUT_CONTROLLER = ("rollout_reason", "rollout_entry", "rollout_ready", "rollout_begin", "rollout_end",
                       "rollout_fail")
_ROLLOUT_PLANT = ("rollout_reason", "rollout_entry", "rollout_end")


def _joint_feed(plant):
    """state -> JointState(t, q_joint, qd_joint) of the plant's model (its joint coordinates)."""
    from ..dynamics import joint_coordinates
    from ..interfaces import JointState
    cm = plant.model

    def feed(state):
        jc = joint_coordinates(cm, state.q, state.qdot)
        return JointState(float(state.t), np.asarray(jc.position, float), np.asarray(jc.velocity, float))
    return feed


def _compiled_pairing(controller, plant) -> bool:
    return compiled_pairing(controller, plant) is None


class _StepFailure(Exception):
    """The typed failure ``exc`` of step ``k`` of a chunk (carries the step index out of it)."""

    def __init__(self, exc: Exception, k: int):
        super().__init__(str(exc))
        self.exc, self.k = exc, k


class _CompiledLoop:
    """Chunks of a closed loop in C (``sioc_rollout_rows``) through the rollout contract.

    The controller's :class:`~sioc.interfaces.ControllerEntry` (its one C step entry, the
    call ``step()`` makes) and the plant's :class:`~sioc.plants.internal.PlantEntry` (its
    stepper's ``sioc_step`` and buffers); per chunk :meth:`prepare` evaluates the plant's
    callables (substep times, sigma, point forces) in the generic loop's order, stopping at the
    first that raises, and :meth:`run` runs the steps in C, then hands the objects their state
    through ``rollout_end``.  No private field of either is read."""

    def __init__(self, controller, plant, t: np.ndarray, A: dict, chunk: int = LOOP_CHUNK):
        from ..compiled.binder import Rollout
        c, p = controller, plant
        self.c, self.p, self.t, self.A = c, p, t, A
        self.chunk = ch = int(chunk)
        ce, pe = c.rollout_entry(), p.rollout_entry()
        ps_ = pe.library.sizes
        self.sub = sub = pe.substeps
        self.PT = np.zeros(ch * sub + 1)
        self.PS = np.zeros((ch * sub, max(1, ps_.d))); self.PF = np.zeros((ch * sub, max(1, 3 * ps_.nf)))
        self.plam = np.zeros(ps_.s)
        self.loop = Rollout(
            ce.library, ce.args, ce, pe.library, pe.workspace, dict(pe.buffers, plam=self.plam),
            dict(ptime=self.PT, psig=self.PS, pfx=self.PF),
            dict(t=t, Qr=A["q"], Pr=A["p"], Ur=A["u"], phi=A["phi_max"], cpu=A["cpu_s"],
                 its=A["iterations"], piv=A["pivots"], rel=A["relaxations"]),
            dict(chunk=ch, substeps=sub, peta=float(pe.eta), peps=float(pe.eps), pmaxit=pe.max_iter))
        self.pe = pe
        self.lo = np.asarray(c.u_min, float); self.hi = np.asarray(c.u_max, float)

    def ready(self) -> bool:
        """Whether the controller's next step can run in C (else the generic loop takes it)."""
        return self.c.rollout_ready()

    def prepare(self, k0: int, b: int):
        """Rows of steps k0 .. b-1: (j, pending) with rows filled for k0 .. j-1 and ``pending``
        the exception (or KeyboardInterrupt) raised by a callable of step j (None if j == b)."""
        p, pe = self.p, self.pe
        ps_ = pe.library.sizes
        h, sub = pe.eta, self.sub
        self.PT[0] = pt = p.t
        j = k0
        try:
            for j in range(k0, b):
                i = j - k0
                for s in range(sub):          # as InternalPlant.advance / SymplecticStepper.step
                    row = i * sub + s
                    self.PS[row] = 0.0
                    if p.disturbance is not None and ps_.d:
                        self.PS[row, :ps_.d] = disturbance_value(p.disturbance, pt + h / 2, ps_.d,
                                                                 owner="InternalPlant", step=p.k + i)
                    if ps_.nf:
                        self.PF[row, :3 * ps_.nf] = p.model.point_force_values(pt + h / 2)
                    pt = pt + h
                    self.PT[row + 1] = pt
            j = b
        except BaseException as exc:          # noqa: B036 - handed to the driver
            return j, exc
        return j, None

    def run(self, k0: int, j: int) -> int:
        """Steps k0 .. j-1 in C; returns the next step (j, or the step whose measurement needs
        the Python controller); a failing step raises :class:`_StepFailure`."""
        from ..compiled.binder import WHO
        c, p = self.c, self.p
        np.copyto(self.plam, p.lam)
        self.loop.args.yref_time = c.rollout_begin()
        st, done, who, sub, pits = self.loop.call(k0, j - k0)
        completed = done + (1 if who in (WHO["input"], WHO["plant"]) else 0)
        c.rollout_end(completed, self.loop.args.yref_time)
        U = self.A["u"]
        if done:                             # the plant: completed steps
            kk = k0 + done
            p.rollout_end(self.A["q"][kk], self.A["p"][kk], self.plam, float(self.PT[done * self.sub]), done,
                          float(self.A["phi_max"][kk]), pits)
            rows = slice(k0 + 1, kk + 1)
            self.A["bound_violations"][rows] = np.sum((U[rows] > self.hi) | (U[rows] < self.lo), axis=1)
        k = k0 + done
        if who == WHO["none"] or who == WHO["measurement"]:
            return k
        t = self.t
        try:
            if who == WHO["controller"]:
                c.rollout_fail(st, t[k])            # raises the IOC's typed error
            elif who == WHO["input"]:
                raise RunInputError(f"controller {c.name!r} returned u of shape {U[k + 1].shape} with "
                                    f"non-finite entries at t = {t[k]:.6g} s", source="controller",
                                    step=k, time=t[k] + c.eta)
            else:                                   # the plant's substep `sub` of step k
                p.rollout_fail(st, float(self.PT[done * self.sub + sub]))   # raises the stepper's error
            raise RuntimeError(f"C closed loop ended step {k} with status {st} ({who}) but no error")
        except (RunFailure, ShapeError, MeasurementError) as exc:
            raise _StepFailure(exc, k) from None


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
                    error_threshold: float | None = None, error_after: float = 0.0,
                    chunked: bool = False, measurement: str = "state") -> Result:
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
    chunked : bool
        Opt in to the chunked C loop: a controller and a plant with the rollout contract (a
        :class:`~sioc.controllers.ioc.SymplecticIOC` on an :class:`~sioc.plants.InternalPlant`)
        run in chunks of C steps (``sioc_rollout_rows`` of ``csrc/loop.c``) when the pair
        supports it (:func:`compiled_pairing`; otherwise the
        generic loop runs), with the generic loop's results.  ``cpu_s`` is then the
        controller's time measured in C, not the Python ``step()`` call the generic loop times
        (so do not compare it with other controllers' ``cpu_s``); ``metadata["loop"]`` says
        which loop ran (``"chunked"`` or ``"generic"``).  Default False.
    measurement : {"state", "joint"}
        What the controller is fed: the plant's DAE state (default), or its joint coordinates
        and rates (:class:`~sioc.interfaces.JointState`, as a robot's encoders give them; tree
        robots; :func:`sioc.dynamics.joint_coordinates` of the plant's state), the generic loop.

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
    if measurement not in ("state", "joint"):
        raise OptionsError(f"measurement must be 'state' or 'joint', got {measurement!r}")
    if measurement == "joint" and not getattr(controller, "accepts_joint_state", False):
        raise OptionsError(f"measurement='joint': controller {controller.name!r} does not take joint states "
                           "(sioc.interfaces.JointState; SymplecticIOC does)")
    feed = _joint_feed(plant) if measurement == "joint" else None
    state = plant.reset()
    controller.reset(init if feed is None else feed(state))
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

    def generic_step(k: int) -> None:
        """Step k of the loop through the protocols (controller.step, plant.advance)."""
        nonlocal state
        if state is None:                 # after a chunk of C steps
            state = plant.measured_state()
        fed = state if feed is None else feed(state)
        c0 = time.perf_counter()
        u = controller.step(t[k], fed)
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

    loop = (_CompiledLoop(controller, plant, t, A) if chunked and feed is None and _compiled_pairing(controller, plant)
            else None)
    wall = time.perf_counter()
    try:
        if loop is None:
            for k in range(N):
                generic_step(k)
                if bar is not None and (k & 255) == 0:
                    bar.update(min(256, N - bar.n))
        else:
            every = int(spectral_radius_every or 0)
            while k < N:
                if not loop.ready():       # e.g. the soft start's first step: in Python
                    generic_step(k)
                    k += 1
                    continue
                b = min(N, k + loop.chunk)
                if every:                  # the steps recording the spectral radius run in Python
                    b = min(b, -(-k // every) * every)
                if b > k:
                    j, pending = loop.prepare(k, b)     # callables of steps k .. j-1; pending: at j
                    if j > k:
                        state = None
                        k = loop.run(k, j)   # == j unless step k needs the Python measurement path
                    if isinstance(pending, BaseException) and not isinstance(pending, Exception):
                        raise pending        # KeyboardInterrupt during step k: after the steps before it
                    if k == j and pending is None:
                        if bar is not None:
                            bar.update(k - bar.n)
                        continue
                # step k in Python: a projection, a callable that raised (called again, raising as
                # in the generic loop), or the spectral radius
                generic_step(k)
                k += 1
                if bar is not None:
                    bar.update(k - bar.n)
    except _StepFailure as sf:
        failure = as_run_failure(sf.exc, sf.k, float(t[sf.k] + eta))
        k = last = sf.k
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
    y = A["y"][sl]
    # generated C, in the plant model's library (sioc.compiled.postprocess.post_library)
    from ..compiled.postprocess import postprocess_rows
    postprocess_rows(cm, Q[sl], None, t[sl], y=y)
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
            "bound_violations": int(viol[sl].sum()), "loop": "generic" if loop is None else "chunked"}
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
