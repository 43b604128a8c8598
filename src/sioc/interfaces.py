"""The small declared interfaces shared by plants, controllers and the closed loop.

This module sits below :mod:`sioc.plants` and :mod:`sioc.controllers` (it imports
nothing from them), so both layers and :func:`sioc.experiments.run_closed_loop`
agree on exactly one definition of

* :class:`PlantState` - a measured state at t_k: q (n,), qdot (n,), optional momentum p (n,);
* :class:`JointState` - a measured state in joint coordinates (encoders): q_joint (k,), qd_joint (k,);
* :class:`Controller` - ``reset(state)``, ``step(t_k, state) -> u_{k+1}`` (m,), plus the
  attributes the closed loop reads (``name``, ``reference``, ``u_min``, ``u_max``, ``eta``,
  ``stats``);
* :class:`Plant` - ``reset() -> PlantState``, ``advance(u) -> PlantState`` (zero-order hold of u
  over one sampling period ``eta``), plus ``name``, ``model``, ``initial`` and ``phi_max``;
* :class:`Status` - how a run ended (completed / failed / degraded / interrupted);
* :class:`StepStats` - per-step counters a controller or plant reports;
* :func:`disturbance_value` - the one check of a disturbance callback's value, used by the
  controllers' internal models, the plants, :func:`sioc.simulate` and the closed loop.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .errors import RunInputError

__all__ = ["PlantState", "JointState", "ControllerEntry", "Controller", "Plant", "Status", "StepStats", "disturbance_value"]


class Status(str, enum.Enum):
    """How a run ended.  A ``str`` enum, so it compares equal to and serializes as its value.

    * ``COMPLETED`` - every step ran and no degradation criterion fired;
    * ``FAILED`` - a step raised a typed error (the partial result is kept);
    * ``DEGRADED`` - every step ran, but a quality criterion failed (e.g. the tracking error
      grew past a threshold); the reason is in the result's message;
    * ``INTERRUPTED`` - the run was stopped from outside (KeyboardInterrupt / SIGINT).
    """

    COMPLETED = "completed"
    FAILED = "failed"
    DEGRADED = "degraded"
    INTERRUPTED = "interrupted"

    def __str__(self) -> str:  # "completed", not "Status.COMPLETED"
        return self.value


@dataclass(frozen=True)
class JointState:
    """A measured state in joint coordinates at time t (s), as a robot's encoders give it:
    q_joint (k,) (rad for revolute, m for prismatic joints) and qd_joint (k,) (rad/s, m/s), in
    the order of :func:`sioc.dynamics.coordinate_joints`, zero at the model's reference
    configuration.  :class:`~sioc.controllers.SymplecticIOC` takes it in ``step`` and ``reset``
    next to a :class:`PlantState` (tree robots)."""

    t: float
    q_joint: np.ndarray
    qd_joint: np.ndarray


@dataclass(frozen=True)
class ControllerEntry:
    """A controller's step as a C entry, for a closed loop run in C (the rollout contract of
    :mod:`sioc.experiments.closed_loop`; MuJoCo's ``rollout`` is the model).

    ``args`` is the address of the entry's argument struct (``sioc_ioc_endpoint_step`` of
    ``library``); the loop writes the measured q_k, p_k into the buffers ``q``, ``p`` (n,) and
    reads u_{k+1} from ``u`` (m,) after each call, exactly as the controller's ``step`` does;
    ``keep`` holds what keeps the struct and its buffers alive.  The controller's
    ``rollout_begin`` / ``rollout_end`` / ``rollout_fail`` bracket each chunk."""

    library: Any
    args: int
    keep: Any
    q: np.ndarray
    p: np.ndarray
    u: np.ndarray


@dataclass(frozen=True)
class PlantState:
    """A measured state at time t (s): q (n,), qdot (n,), optional momentum p (n,)."""

    t: float
    q: np.ndarray
    qdot: np.ndarray
    p: np.ndarray | None = None


@dataclass(frozen=True)
class StepStats:
    """Counters of the last step of a controller or plant.

    Attributes
    ----------
    iterations : int
        Newton (or solver) iterations of the step.
    pivots : int
        Lemke pivots summed over the step's LCPs (0 for controllers without an LCP).
    relaxations : int
        Safeguard events of the IOC iteration (input-update relaxations).
    projections : int
        Measured states projected onto the constraint manifold so far.
    fallbacks : int
        Pivoting fallbacks of the linear solver in the step (structure-exploiting solves).
    """

    iterations: int = 0
    pivots: int = 0
    relaxations: int = 0
    projections: int = 0
    fallbacks: int = 0


@runtime_checkable
class Controller(Protocol):
    """A feedback law: ``reset(state)`` before a run, then ``step(t_k, state) -> u_{k+1}`` (m,)
    at every sampling instant; ``u_{k+1}`` is held over [t_k, t_k + eta].

    Attributes read by the closed loop: ``name`` (str), ``eta`` (s), ``u_min`` / ``u_max`` (m,)
    (``-inf`` / ``+inf`` where unbounded), ``reference`` (callable t -> y~ (r,), or None) and
    ``stats`` (:class:`StepStats` of the last step).
    """

    name: str
    eta: float
    u_min: np.ndarray
    u_max: np.ndarray
    reference: Any

    @property
    def stats(self) -> StepStats: ...

    def reset(self, state: PlantState) -> None: ...

    def step(self, t: float, state: PlantState) -> np.ndarray: ...


@runtime_checkable
class Plant(Protocol):
    """The true dynamics: ``reset() -> PlantState`` at the initial state, then
    ``advance(u) -> PlantState`` one sampling period ``eta`` (s) later (zero-order hold of u).

    Attributes read by the closed loop: ``name`` (str), ``model`` (the plant's CompiledModel,
    for outputs), ``eta`` (s), ``initial`` (the initial state handed to the controller's
    ``reset``), ``phi_max`` (max |Phi| after the last advance, NaN if not applicable).
    """

    name: str
    eta: float
    model: Any
    initial: Any
    phi_max: float

    def reset(self) -> PlantState: ...

    def advance(self, u: np.ndarray) -> PlantState: ...


def disturbance_value(fun, t: float, d: int, *, owner: str = "", step: int = -1) -> np.ndarray:
    """Evaluate a disturbance callback ``fun(t) -> sigma (d,)`` and check its value.

    Parameters
    ----------
    fun : callable
        The disturbance sigma(t) (N or N m per entry).
    t : float
        Time (s) at which it is evaluated.
    d : int
        Number of disturbance inputs of the model.
    owner : str
        Who evaluates it (``"IOC internal model"``, ``"InternalPlant"``...), for the message.
    step : int
        Index of the step being taken (-1 if unknown).

    Returns
    -------
    ndarray (d,)

    Raises
    ------
    RunInputError
        (a :class:`~sioc.errors.ShapeError`) when the value is a scalar (never broadcast), has
        another shape, or has non-finite entries; the message names the disturbance, the time
        and the owner.
    """
    where = f" (evaluated by {owner})" if owner else ""
    try:
        arr = np.asarray(fun(t), dtype=float)
    except (TypeError, ValueError) as exc:
        raise RunInputError(f"disturbance sigma(t) at t = {t:.6g} s{where} did not return numbers: {exc}",
                            source="disturbance", step=step, time=float(t)) from exc
    if arr.shape != (d,):
        kind = "a scalar" if arr.ndim == 0 else f"shape {arr.shape}"
        raise RunInputError(f"disturbance sigma(t) at t = {t:.6g} s{where} returned {kind}; the model "
                            f"has d = {d} disturbance inputs, so it must return shape ({d},)",
                            source="disturbance", step=step, time=float(t))
    if not np.all(np.isfinite(arr)):
        bad = np.flatnonzero(~np.isfinite(arr)).tolist()
        raise RunInputError(f"disturbance sigma(t) at t = {t:.6g} s{where} has non-finite entries at "
                            f"indices {bad}", source="disturbance", step=step, time=float(t))
    return arr
