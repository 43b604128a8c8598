"""Open-loop simulation: a thin driver looping over the symplectic stepper.

Run semantics shared with :func:`sioc.experiments.run_closed_loop`:

* A failing step does not raise by default: :func:`simulate` returns the partial Result with
  ``status == "failed"``, the message, and ``metadata["failure"]`` = {type, step, time,
  residual, iterations}.  ``raise_on_failure=True`` raises the :class:`~sioc.errors.RunFailure`
  instead, with the same partial Result as ``exc.result``.
* A KeyboardInterrupt during the steps is re-raised (so Ctrl-C still stops a script) with the
  partial Result attached as ``exc.result`` (status ``"interrupted"``).
* Post-processing (velocities from momenta, energies, outputs) writes into preallocated arrays
  (in C on a fixed workspace; the CasADi functions of this module in fixed-size chunks): memory
  is O(1) per step beyond the stored trajectory.  The whole
  trajectory is allocated before the first step; if it does not fit, an
  :class:`~sioc.errors.OptionsError` naming the size and a shorter run is raised up front.
* The steps run in C in chunks of :data:`STEP_CHUNK` (``sioc_step_rows`` of ``csrc/loop.c``: the
  same C step on the same rows as one call per step, so the same trajectory bit for bit;
  ``chunked=False`` takes one call per step).  The callables (inputs, disturbance, point forces)
  of a chunk are evaluated before it; a failure is still reported at its exact step.  A
  KeyboardInterrupt arriving during a chunk's C call keeps the trajectory up to the chunk's
  first step.  The post-processing runs in generated C, part of the model's library
  (:mod:`sioc.compiled.postprocess`; :func:`velocities_from_momenta`, :func:`energies` and
  :func:`outputs` compute the same through CasADi and LAPACK, to rounding).
* A step length that the linearized dynamics cannot resolve (``eta * omega_max`` large, see
  :func:`check_step_size`) warns or is refused before any step runs.
"""
from __future__ import annotations

import math
import time
import warnings
import weakref
from typing import Callable

import numpy as np

from ..compiled.functions import CompiledModel
from ..compiled.initial_state import InitialState, consistent_initial_state
from ..errors import (MeasurementError, OptionsError, RunFailure, RunInputError, RunMeasurementError,
                      ShapeError)
from ..interfaces import Status, disturbance_value
from ..results import Result
from .symplectic import StepOptions, SymplecticStepper

__all__ = ["simulate", "velocities_from_momenta", "energies", "outputs", "natural_frequency_max",
           "check_step_size", "ETA_OMEGA_WARN", "ETA_OMEGA_MAX", "CHUNK", "STEP_CHUNK",
           "failure_metadata",
           "as_run_failure", "steps_between", "allocate", "finish_run"]

#: rows per post-processing chunk (bounds the temporaries to CHUNK (n+s)^2 doubles)
CHUNK = 2048

#: steps per call of the C loop of :func:`simulate` (``sioc_step_rows``): the interpreter runs
#: between chunks only (a KeyboardInterrupt is seen there, i.e. within STEP_CHUNK steps)
STEP_CHUNK = 512

#: eta * omega_max above which :func:`check_step_size` warns (RuntimeWarning) ...
ETA_OMEGA_WARN = 0.05
#: ... and above which it refuses the step length (OptionsError).  See :func:`check_step_size`.
ETA_OMEGA_MAX = 1.0


# ---------------------------------------------------------------------- chunked post-processing
def _chunks(N: int, chunk: int = CHUNK):
    for a in range(0, N, chunk):
        yield a, min(N, a + chunk)


class _Mapped:
    """CasADi ``f.map(k)`` cached per chunk length (at most two lengths per call)."""

    def __init__(self, f):
        self.f, self._maps = f, {}

    def __call__(self, k, *args):
        g = self._maps.get(k)
        if g is None:
            g = self._maps[k] = self.f.map(k)
        return g(*args)


def velocities_from_momenta(cm: CompiledModel, q: np.ndarray, p: np.ndarray, t=None, *,
                            out: np.ndarray | None = None, chunk: int = CHUNK) -> np.ndarray:
    """Velocities qdot (N, n) from (q, p) (N, n): solve [M Phi_q^T; Phi_q 0][qdot; mu] = [p; -Phi_t].

    M(q) is singular in the Euler-parameter directions; the augmented system is not.
    Computed in chunks of ``chunk`` rows (temporaries of chunk (n+s)^2 doubles, not N (n+s)^2),
    into ``out`` (N, n) if given.

    Parameters
    ----------
    q, p : array (N, n) or (n,)
        Coordinates and momenta.
    t : float or array (N,), optional
        Times (s) for rheonomic constraints (default 0).
    out : array (N, n), optional
        Preallocated output.
    """
    q = np.atleast_2d(q); p = np.atleast_2d(p)
    N, n = q.shape
    s = cm.sizes.s
    t = np.zeros(N) if t is None else np.broadcast_to(np.asarray(t, float), (N,))
    if out is None:
        out = np.empty((N, n))
    Mf, Jf, Pf = _Mapped(cm.mass_matrix), _Mapped(cm.constraint_jacobian), _Mapped(cm.constraint_time_derivatives)
    for a, b in _chunks(N, chunk):
        k = b - a
        qT = q[a:b].T
        tt = t[None, a:b]
        Mm = np.array(Mf(k, qT)).reshape(n, k, n).transpose(1, 0, 2)
        Jm = np.array(Jf(k, qT, tt)).reshape(s, k, n).transpose(1, 0, 2)
        Pt = np.array(Pf(k, qT, tt)[0]).T.reshape(k, s)
        K = np.zeros((k, n + s, n + s))
        K[:, :n, :n] = Mm; K[:, :n, n:] = Jm.transpose(0, 2, 1); K[:, n:, :n] = Jm
        rhs = np.concatenate([p[a:b], -Pt], axis=1)
        out[a:b] = np.linalg.solve(K, rhs[..., None])[..., 0][:, :n]
    return out


def energies(cm: CompiledModel, q: np.ndarray, qdot: np.ndarray, *, out=None, chunk: int = CHUNK):
    """Kinetic and potential energy (J) along a trajectory q, qdot (N, n): arrays (N,), (N,).

    ``out`` = (T, U) preallocated (N,) arrays, filled in chunks of ``chunk`` rows."""
    N = q.shape[0]
    T, U = out if out is not None else (np.empty(N), np.empty(N))
    f = _Mapped(cm.energy)
    for a, b in _chunks(N, chunk):
        Ta, Ua = f(b - a, q[a:b].T, qdot[a:b].T)
        T[a:b] = np.array(Ta).ravel(); U[a:b] = np.array(Ua).ravel()
    return T, U


def outputs(cm: CompiledModel, q: np.ndarray, *, out=None, chunk: int = CHUNK) -> np.ndarray:
    """Outputs y (N, r) (m) along q (N, n), in chunks of ``chunk`` rows, into ``out`` if given."""
    N = q.shape[0]
    r = cm.sizes.r
    y = out if out is not None else np.empty((N, r))
    if r == 0:
        return y
    f = _Mapped(cm.output)
    for a, b in _chunks(N, chunk):
        y[a:b] = np.array(f(b - a, q[a:b].T)).T
    return y


# ---------------------------------------------------------------------- memory
def _available_bytes() -> float:
    """MemAvailable of /proc/meminfo (bytes), or +inf where unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    return math.inf


def allocate(what: str, N: int, spec: dict) -> dict:
    """Allocate the per-step arrays of a run of N steps before any step runs.

    ``spec`` maps names to (row shape tuple, dtype); each array has N+1 rows.  Raises
    OptionsError naming the size and the longest run that fits if the estimate exceeds the
    available memory or the allocation fails (instead of an untyped MemoryError mid-run)."""
    per_step = sum(int(np.prod(shape, dtype=np.int64)) * np.dtype(dt).itemsize for shape, dt in spec.values())
    need = float(per_step) * (N + 1) + 64.0 * CHUNK * per_step   # + post-processing chunks
    avail = _available_bytes()

    def refuse(why):
        fit = max(0, int(0.8 * avail / max(per_step, 1)) - 1) if math.isfinite(avail) else 0
        hint = f"; at most about {fit} steps fit, shorten t_final or split the run" if fit else \
            "; shorten t_final or split the run"
        return OptionsError(f"{what}: {N} steps need about {need / 2**30:.3g} GiB ({per_step} B per step) "
                            f"{why}{hint}")
    if need > avail:
        raise refuse(f"but only {avail / 2**30:.3g} GiB are available")
    try:
        return {k: np.zeros((N + 1,) + tuple(shape), dtype=dt) for k, (shape, dt) in spec.items()}
    except MemoryError:
        raise refuse("and the allocation failed") from None


def steps_between(t0: float, t_final: float, eta: float, what: str) -> int:
    """Number of steps round((t_final - t0) / eta) >= 1, or OptionsError."""
    if not (isinstance(t_final, (int, float, np.floating, np.integer)) and np.isfinite(t_final)):
        raise OptionsError(f"{what}: t_final must be a finite time in seconds, got {t_final!r}")
    N = int(round((float(t_final) - t0) / eta))
    if N < 1:
        raise OptionsError(f"{what}: t_final = {t_final!r} s gives no step from t0 = {t0!r} s at eta = {eta!r} s "
                           f"(need t_final >= t0 + eta/2 = {t0 + eta / 2!r} s)")
    return N


# ---------------------------------------------------------------------- failures
def as_run_failure(exc: Exception, step: int, time_s: float) -> RunFailure:
    """The typed RunFailure for an error raised during step ``step`` (t_k -> t_{k+1} = ``time_s``).

    The run loop is the authority on the step index and time: they are set on the error
    (a component's own counter may differ, e.g. a plant that already advanced its clock).
    A bare ShapeError becomes a :class:`RunInputError`, a bare MeasurementError a
    :class:`RunMeasurementError` (the original is the ``__cause__``)."""
    if not isinstance(exc, RunFailure):
        cls = RunMeasurementError if isinstance(exc, MeasurementError) else RunInputError
        new = cls(str(exc))
        new.__cause__ = exc
        exc = new
    exc.step = int(step)
    exc.time = float(time_s)
    return exc


def finish_run(arrays: dict, meta: dict, *, partial: bool, failure, interrupt,
               raise_on_failure: bool) -> Result:
    """The end of every run (:func:`simulate`, :func:`sioc.experiments.run_closed_loop`): the
    Result of ``arrays`` (copied when ``partial``, so the full-length buffers are not kept
    alive) attached to the failure or interrupt; an interrupt is re-raised, a failure raised
    when ``raise_on_failure``, else the (failed) Result is returned."""
    if partial:
        arrays = {key: np.array(v) for key, v in arrays.items()}
    res = Result(arrays, meta)
    if interrupt is not None:
        interrupt.result = res
        raise interrupt
    if failure is not None:
        failure.result = res
        if raise_on_failure:
            raise failure
    return res


def failure_metadata(exc: RunFailure) -> dict:
    """JSON-friendly record of a failure: type, step, time (s), residual, iterations."""
    return {"type": type(exc).__name__, "step": int(exc.step), "time": float(exc.time),
            "residual": float(exc.residual), "iterations": int(exc.iterations)}


# ---------------------------------------------------------------------- step-size sanity
_STIFFNESS: "weakref.WeakKeyDictionary[CompiledModel, object]" = weakref.WeakKeyDictionary()


def _stiffness_function(cm: CompiledModel):
    """CasADi K(q, lam, t, fext) = -d/dq [Q(q, 0, t, fext) - Phi_q(q)^T lam] (n, n): the
    stiffness of the constrained linearization at rest, gravity/springs plus constraint forces."""
    f = _STIFFNESS.get(cm)
    if f is None:
        import casadi as cs
        sz = cm.sizes
        q = cs.SX.sym("q", sz.n); lam = cs.SX.sym("lam", sz.s); t = cs.SX.sym("t")
        fext = cs.SX.sym("fext", 3 * sz.nf)
        Q = cm.velocity_terms(q, cs.SX.zeros(sz.n), t, fext)[0]
        force = Q - cs.mtimes(cm.constraint_jacobian(q, t).T, lam)
        f = cs.Function("stiffness", [q, lam, t, fext], [-cs.jacobian(force, q)])
        _STIFFNESS[cm] = f
    return f


def natural_frequency_max(cm: CompiledModel, q, lam, t: float = 0.0) -> float:
    """Highest natural frequency omega_max (rad/s) of the constrained linearization at q.

    Generalized eigenvalues of the stiffness K = -d/dq [Q(q, 0) - Phi_q^T lam] (gravity, springs,
    applied forces and the constraint-force Hessian lam^T Phi_qq, with the multipliers lam of the
    state) against the mass matrix M, both restricted to the null space Z of Phi_q(q):
    (Z^T K Z) v = omega^2 (Z^T M Z) v; omega_max = sqrt(max |omega^2|) (the modulus, so a
    state away from equilibrium, where K is not definite, still gives a rate scale).  At rest
    this is the only time scale of the dynamics; velocity terms add ~|qdot|-proportional rates.
    """
    q = np.asarray(q, float); lam = np.asarray(lam, float)
    fext = cm.point_force_values(t)
    K = np.array(_stiffness_function(cm)(q, lam, t, fext))
    M = np.array(cm.mass_matrix(q))
    J = np.array(cm.constraint_jacobian(q, t))
    if J.size:
        _, sv, Vt = np.linalg.svd(J)
        rank = int(np.sum(sv > 1e-9 * max(1.0, sv.max() if sv.size else 1.0)))
        Z = Vt[rank:].T
    else:
        Z = np.eye(cm.sizes.n)
    if Z.shape[1] == 0:
        return 0.0
    Kz = Z.T @ K @ Z; Mz = Z.T @ M @ Z
    Mz = 0.5 * (Mz + Mz.T)
    L = np.linalg.cholesky(Mz)
    A = np.linalg.solve(L, np.linalg.solve(L, Kz).T).T      # L^-1 Kz L^-T
    w2 = np.linalg.eigvals(A)
    return float(np.sqrt(np.abs(w2).max()))


#: natural_frequency_max per model and initial state (a study starts many runs from one state)
_FREQUENCY: "weakref.WeakKeyDictionary[CompiledModel, dict]" = weakref.WeakKeyDictionary()


def _frequency_memo(cm: CompiledModel, q, lam, t: float) -> float:
    q = np.asarray(q, float); lam = np.asarray(lam, float)
    key = (q.tobytes(), lam.tobytes(), float(t))
    memo = _FREQUENCY.setdefault(cm, {})
    if key not in memo:
        if len(memo) > 64:
            memo.clear()
        memo[key] = natural_frequency_max(cm, q, lam, t)
    return memo[key]


def check_step_size(cm: CompiledModel, q, lam, eta: float, t: float = 0.0, *, what: str = "simulate",
                    warn: float = ETA_OMEGA_WARN, limit: float = ETA_OMEGA_MAX) -> float:
    """Refuse or warn about a step length the dynamics cannot resolve; returns eta * omega_max.

    ``omega_max`` is :func:`natural_frequency_max` at the initial state (at rest it is the only
    time scale of the dynamics; a motion started away from equilibrium reaches faster rates, so
    the thresholds are calibrated on such a motion, below).

    * eta * omega_max > ``limit`` (default :data:`ETA_OMEGA_MAX` = 1.0): OptionsError;
    * eta * omega_max > ``warn`` (default :data:`ETA_OMEGA_WARN` = 0.05): RuntimeWarning.

    Calibration (``benchmarks/eta_sweep.py``): the uncontrolled serial arm from the paper's q0
    (omega_max = 1.355 rad/s there; 7.18 rad/s at the hanging equilibrium), 10 s, midpoint
    scheme, max |E - E0| relative to the swing's maximum kinetic energy (48 J):

    ======== =============== ==================
    eta [s]  eta omega_max   energy error
    ======== =============== ==================
    0.002    0.0027          1.6e-5 (paper)
    0.01     0.0136          3.7e-4
    0.02     0.0271          3.1e-3
    0.05     0.0678          9.1e-2
    0.1      0.136           0.63
    0.2      0.271           Newton fails at step 45
    1.0      1.36            0.43 over 10 steps (meaningless)
    ======== =============== ==================

    The warning fires where the energy error of this chaotic swing reaches several percent
    (eta omega_max = 0.05).  The refusal is set where the midpoint rule no longer resolves even
    a linear oscillator (eta omega = 1: its discrete frequency (2/eta) atan(eta omega / 2) is
    already 7 % low), not at the swing's Newton failure (0.27): omega_max at rest says nothing
    about the closed loop, and a hard limit tuned to one chaotic motion would refuse stiff but
    well-posed user models.  Pass
    ``check_eta=False`` to :func:`simulate` / ``run_closed_loop`` to skip the check.
    """
    wmax = _frequency_memo(cm, q, lam, t)
    x = eta * wmax
    msg = (f"{what}: step length eta = {eta:g} s against the highest natural frequency "
           f"omega_max = {wmax:.4g} rad/s of model {cm.model.name!r} at the initial state "
           f"(eta * omega_max = {x:.3g})")
    if x > limit:
        raise OptionsError(msg + f" exceeds {limit:g}: the step cannot resolve the motion (the midpoint rule "
                           f"misses even a linear oscillator's frequency by > 7 % there); use eta <= {warn / wmax:.3g} s")
    if x > warn:
        warnings.warn(msg + f" exceeds {warn:g}: expect energy errors of several percent; "
                      f"eta <= {warn / wmax:.3g} s keeps them below ~10 % on the serial arm's chaotic swing", RuntimeWarning, stacklevel=3)
    return x


# ---------------------------------------------------------------------- simulate
def simulate(cm: CompiledModel, t_final: float, *, options: StepOptions | None = None,
             initial_state: InitialState | None = None,
             inputs: Callable[[float], np.ndarray] | None = None,
             disturbance: Callable[[float], np.ndarray] | None = None,
             progress: bool = False, raise_on_failure: bool = False,
             check_eta: bool = True, chunked: bool = True) -> Result:
    """Simulate the model with the symplectic scheme from ``t0`` to ``t_final``.

    Parameters
    ----------
    cm : CompiledModel
    t_final : float
        End time (s); the number of steps is round((t_final - t0) / eta) and must be >= 1
        (OptionsError otherwise).
    options : StepOptions
        Step length eta, tolerance, iteration cap and scheme variant.
    initial_state : InitialState, optional
        Default: :func:`consistent_initial_state` of the model's q0 at rest.
    inputs : callable, optional
        ``inputs(t) -> u (m,)``; u_{k+1} = inputs(t_k) is held over [t_k, t_{k+1}].
    disturbance : callable, optional
        ``disturbance(t) -> sigma (d,)`` evaluated at step midpoints; a scalar, another shape
        or a non-finite value is a :class:`~sioc.errors.RunInputError` (a ShapeError).
    progress : bool
        Show a progress bar.
    raise_on_failure : bool
        Raise the step's :class:`~sioc.errors.RunFailure` (partial Result as ``exc.result``)
        instead of returning the failed Result.
    check_eta : bool
        Check eta against the model's highest natural frequency (:func:`check_step_size`).
    chunked : bool
        Run the steps in chunks of :data:`STEP_CHUNK` inside C (``sioc_step_rows``,
        ``csrc/loop.c``); False: one C call per step from Python (the reference path; the same
        trajectory bit for bit).  Models with dropped redundant constraint rows always take
        the per-step path (their rank is checked in Python every RANK_CHECK_EVERY steps).

    Returns
    -------
    Result
        Arrays t (N+1,), q, p (N+1, n), lam (N+1, s), u (N+1, m) with u[k] the input
        over (t_{k-1}, t_k] (u[0] = 0), sigma (N+1, d), iterations (N+1,), phi_max (N+1,),
        y (N+1, r), qdot (N+1, n), kinetic, potential, energy (N+1,).  If a step fails the
        arrays stop at the last valid sample, ``status`` is ``"failed"``, ``message`` names
        the error and ``metadata["failure"]`` holds its type, step, time, residual and
        iterations.

    Raises
    ------
    OptionsError
        Bad options, no step, an eta the dynamics cannot resolve, or a run too long for memory
        (all before the first step).
    RunFailure
        With ``raise_on_failure=True`` only.
    KeyboardInterrupt
        Re-raised with the partial Result (status ``"interrupted"``) as ``exc.result``.
    """
    options = options if options is not None else StepOptions()
    if not isinstance(options, StepOptions):
        raise OptionsError("options must be a StepOptions")
    stepper = SymplecticStepper(cm, options)
    sz = cm.sizes
    st = initial_state if initial_state is not None else consistent_initial_state(cm)
    if not isinstance(st, InitialState):
        raise OptionsError("initial_state must be an InitialState (see consistent_initial_state)")
    eta = options.eta
    N = steps_between(st.t, t_final, eta, "simulate")
    if check_eta:
        check_step_size(cm, st.q, st.lam, eta, st.t, what="simulate")
    n, s, m, d, r = sz.n, sz.s, sz.m, sz.d, sz.r
    f8 = np.float64
    A = allocate("simulate", N, {"t": ((), f8), "q": ((n,), f8), "p": ((n,), f8), "lam": ((s,), f8),
                                 "u": ((m,), f8), "sigma": ((d,), f8), "iterations": ((), np.int32),
                                 "phi_max": ((), f8), "y": ((r,), f8), "qdot": ((n,), f8),
                                 "kinetic": ((), f8), "potential": ((), f8), "energy": ((), f8)})
    t = A["t"]; t[:] = st.t + eta * np.arange(N + 1)
    Q, P, L, U, S = A["q"], A["p"], A["lam"], A["u"], A["sigma"]
    its, phi = A["iterations"], A["phi_max"]
    Q[0], P[0], L[0] = st.q, st.p, st.lam
    phi[0] = np.abs(np.array(cm.constraints(st.q, st.t))).max() if s else 0.0
    stepper.bind_trajectory(Q, P, L)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=N, desc=f"simulate {cm.model.name}", unit="step", mininterval=0.5)
    nf = sz.nf

    def prepare(k: int, fx_row) -> None:
        """The Python side of step k: u_{k+1} = inputs(t_k) into U[k + 1], sigma into S[k + 1],
        the point forces at the midpoint into ``fx_row`` (all checked)."""
        tk = t[k]
        if m and inputs is not None:
            try:
                uk = np.asarray(inputs(tk), dtype=float)
            except (TypeError, ValueError) as exc:
                raise RunInputError(f"inputs(t) at t = {tk:.6g} s did not return numbers: {exc}",
                                    source="inputs", step=k, time=tk + eta) from exc
            if uk.shape != (m,) or not np.all(np.isfinite(uk)):
                raise RunInputError(f"inputs(t) at t = {tk:.6g} s must return {m} finite numbers, got "
                                    f"shape {uk.shape}" + ("" if uk.shape != (m,) else " with non-finite entries"),
                                    source="inputs", step=k, time=tk + eta)
            U[k + 1] = uk
        if d and disturbance is not None:
            S[k + 1] = disturbance_value(disturbance, tk + eta / 2, d, owner="simulate", step=k)
        if nf:
            fx_row[:] = cm.point_force_values(tk + eta / 2)

    fx_one = np.zeros(3 * nf)

    def one_step(k: int) -> None:
        """Step k through the per-step path (SymplecticStepper.step_row on rows k -> k + 1)."""
        prepare(k, fx_one)
        phi[k + 1] = stepper.step_row(k, t[k], U[k + 1], S[k + 1], fx_one)
        its[k + 1] = stepper.iterations

    # The steps run in C in chunks of STEP_CHUNK (csrc/loop.c, sioc_step_rows: the same C step
    # on the same rows, so the same trajectory as one call per step).  The callables of a chunk
    # are evaluated first; the first that raises ends the chunk there: the steps before it run
    # in C, then that step runs through the per-step path (which calls it again and raises as
    # before); a KeyboardInterrupt there is re-raised after the steps before it.  Models whose
    # redundant constraint rows were dropped check the rank every RANK_CHECK_EVERY steps in
    # Python and take the per-step path throughout.
    rows = None if (cm.dropped_rows or not chunked) else stepper.bind_rows(t, U, S, phi, its, STEP_CHUNK)
    wall = time.perf_counter()
    failure = interrupt = None
    k = 0
    try:
        if rows is None:
            for k in range(N):
                one_step(k)
                if bar is not None and (k & 255) == 0:
                    bar.update(min(256, N - bar.n))
        else:
            FX = rows.FX
            while k < N:
                b = min(N, k + STEP_CHUNK)
                j, pending = k, None
                try:
                    while j < b:
                        prepare(j, FX[j - k])
                        j += 1
                except BaseException as exc:      # noqa: B036 - re-raised or re-run below
                    pending = exc
                if j > k:
                    code, done = rows.call(k, j - k)
                    if code != 0:                 # step k + done failed: report it as _raw does
                        k += done
                        stepper.check_row_status(code, t[k], k, rows.info)
                k = j
                if pending is not None:
                    if isinstance(pending, KeyboardInterrupt):
                        raise pending
                    if not isinstance(pending, Exception):
                        raise pending
                    one_step(k)                  # raises like the per-step driver
                    k += 1
                if bar is not None:
                    bar.update(k - bar.n)
    except (RunFailure, ShapeError, MeasurementError) as exc:
        failure = as_run_failure(exc, k, float(t[k] + eta))
    except KeyboardInterrupt as exc:
        interrupt = exc
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - wall
    last = N if (failure is None and interrupt is None) else k  # index of the last valid sample
    sl = slice(0, last + 1)
    qd, T, V, y = A["qdot"][sl], A["kinetic"][sl], A["potential"][sl], A["y"][sl]
    # generated C in the model library the steps ran on (sioc.compiled.postprocess)
    from ..compiled.postprocess import postprocess_rows
    postprocess_rows(cm, Q[sl], P[sl], t[sl], qdot=qd, kinetic=T, potential=V, y=y,
                     variant=options.variant)
    E = A["energy"][sl]
    np.add(T, V, out=E)
    status = (Status.COMPLETED if failure is None and interrupt is None
              else Status.FAILED if failure is not None else Status.INTERRUPTED)
    meta = {"model": cm.model.name, "sizes": vars(sz) if hasattr(sz, "__dict__") else str(sz),
            "eta": eta, "eps": options.eps, "max_iter": options.max_iter, "variant": options.variant,
            "t_final": float(t_final), "steps": last, "wall_time_s": wall,
            "initial_correction": {"q": st.q_correction, "qdot": st.qdot_correction},
            "status": status,
            "message": ("" if status == Status.COMPLETED else
                        f"{type(failure).__name__}: {failure}" if failure is not None else
                        f"interrupted (KeyboardInterrupt) after step {last}")}
    if failure is not None:
        meta["failure"] = failure_metadata(failure)
    arrays = {"t": t[sl], "q": Q[sl], "p": P[sl], "lam": L[sl], "u": U[sl], "sigma": S[sl],
                  "iterations": its[sl], "phi_max": phi[sl], "y": y, "qdot": qd,
                  "kinetic": T, "potential": V, "energy": E}
    return finish_run(arrays, meta, partial=last < N, failure=failure, interrupt=interrupt,
                      raise_on_failure=raise_on_failure)
