"""The internal DAE plant: the model advanced by the paper's symplectic scheme."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..compiled.functions import CompiledModel
from ..compiled.initial_state import InitialState, consistent_initial_state
from ..compiled.binder import PostVelocity
from ..compiled.postprocess import post_library
from ..compiled.state_maps import velocity_from_momentum
from ..errors import ConstraintRankError, OptionsError
from ..integrators.symplectic import StepOptions, SymplecticStepper
from ..interfaces import PlantState, StepStats, disturbance_value

__all__ = ["InternalPlant", "PlantEntry"]


@dataclass(frozen=True)
class PlantEntry:
    """A plant's step as C for a closed loop run in C (the rollout contract of
    :mod:`sioc.experiments.closed_loop`): ``library``'s ``sioc_step`` on ``workspace`` with the
    stepper's ``buffers`` (see :meth:`sioc.integrators.SymplecticStepper.c_buffers`),
    ``substeps`` steps of ``eta`` (s) per sampling period with u held, Newton ``eps``,
    ``max_iter``."""

    library: object
    workspace: np.ndarray
    buffers: dict
    substeps: int
    eta: float
    eps: float
    max_iter: int


class InternalPlant:
    """Plant simulated by the symplectic step at the sampling period
    (a :class:`sioc.interfaces.Plant`).

    Parameters
    ----------
    model : CompiledModel
        The plant's model (may differ from the controller's).
    options : StepOptions
        Step options (eta = sampling period; tighter eps than the controller is fine).
    disturbance : callable, optional
        True disturbance sigma(t) (d,) acting on the plant.
    initial_state : InitialState, optional
        Default: the model's q0 at rest, projected.
    substeps : int
        Plant steps per sampling period (the input is held over all of them).

    Attributes
    ----------
    name, eta, model, initial, phi_max
        The :class:`~sioc.interfaces.Plant` attributes (eta in s; phi_max = max |Phi| after the
        last advance).
    stats : StepStats
        Newton iterations of the last advance (summed over the substeps).
    """

    name = "internal"

    def __init__(self, model: CompiledModel, options: StepOptions | None = None, disturbance=None,
                 initial_state: InitialState | None = None, substeps: int = 1):
        self.model = model
        base = options if options is not None else StepOptions()
        if not isinstance(base, StepOptions):
            raise OptionsError("InternalPlant options must be a StepOptions")
        if int(substeps) != substeps or substeps < 1:
            raise OptionsError(f"substeps must be a positive integer, got {substeps!r}")
        self.substeps = int(substeps)
        self.eta = base.eta
        self.step_options = StepOptions(eta=base.eta / self.substeps, eps=base.eps,
                                        max_iter=base.max_iter, variant=base.variant)
        self.stepper = SymplecticStepper(model, self.step_options)
        self.disturbance = disturbance
        self.initial = initial_state if initial_state is not None else consistent_initial_state(model)
        self.phi_max = 0.0
        self.iterations = 0
        self.k = 0
        # qdot from (q, p) after each advance: the sparse KKT solve of the generated
        # post-processing in the stepper's model library, with this plant's own workspace
        self._velocity = (PostVelocity(post_library(model, self.step_options.variant))
                          if model.sizes.s else None)

    @property
    def stats(self) -> StepStats:
        """Counters of the last advance (Newton iterations summed over the substeps)."""
        return StepStats(iterations=self.iterations)

    def reset(self) -> PlantState:
        st = self.initial
        self.t, self.q, self.p, self.lam = st.t, st.q.copy(), st.p.copy(), st.lam.copy()
        self.k = 0
        return PlantState(self.t, self.q.copy(), st.qdot.copy(), self.p.copy())

    def advance(self, u) -> PlantState:
        h = self.step_options.eta
        its = 0
        for _ in range(self.substeps):
            sig = None
            if self.disturbance is not None and self.model.sizes.d:
                sig = disturbance_value(self.disturbance, self.t + h / 2, self.model.sizes.d,
                                        owner="InternalPlant", step=self.k)
            res = self.stepper.step(self.q, self.p, self.lam, self.t, u, sig, k=self.k)
            self.q, self.p, self.lam = res.q, res.p, res.lam
            self.t = self.t + h
            its += res.iterations
            self.phi_max = res.phi_max
        self.iterations = its
        self.k += 1
        return self.measured_state()

    # ------------------------------------------------------------------ rollout contract
    def rollout_reason(self) -> str | None:
        """None when a closed loop in C (:mod:`sioc.experiments.closed_loop`) can take this
        plant's steps (its stepper's ``sioc_step``), else why not."""
        if self.model.dropped_rows:
            return "the plant model has dropped constraint rows (periodic rank check)"
        return None

    def rollout_entry(self) -> "PlantEntry":
        """The declared C step of this plant (see :class:`PlantEntry`)."""
        ws, buffers = self.stepper.c_buffers()
        o = self.step_options
        return PlantEntry(library=self.stepper.lib, workspace=ws, buffers=buffers, substeps=self.substeps,
                          eta=o.eta, eps=o.eps, max_iter=o.max_iter)

    def rollout_end(self, q, p, lam, t: float, steps: int, phi_max: float, iterations: int) -> None:
        """After ``steps`` sampling periods a loop in C took: the state (q, p, lambda) at t (s)."""
        self.q, self.p, self.lam = np.array(q, dtype=float), np.array(p, dtype=float), np.array(lam, dtype=float)
        self.t = float(t)
        self.k += int(steps)
        self.phi_max = float(phi_max)
        self.iterations = int(iterations)
        self.stepper.iterations, self.stepper.status = int(self.stepper.c_buffers()[1]["pinfo"][0]), 0

    def rollout_fail(self, status: int, t: float) -> None:
        """Raise the typed error of the stepper's failing C step from ``t`` (s): the state it
        started from is in the stepper's buffers."""
        ws, b = self.stepper.c_buffers()
        self.q, self.p, self.lam = b["pqk"].copy(), b["ppk"].copy(), b["plk"].copy()
        self.t = float(t)
        self.stepper.check_status(status, t, self.k)

    def measured_state(self) -> PlantState:
        """The current state as :meth:`advance` returns it: t (s), copies of q, p and
        qdot (n,) from the momentum: [M Phi_q^T; Phi_q 0][qdot; mu] = [p; -Phi_t] (eq 17), by
        the sparse KKT solve of :mod:`sioc.compiled.postprocess`.

        Raises ConstraintRankError when that matrix is singular at the state (Phi_q lost
        rank, or M is singular)."""
        if self._velocity is None:       # no constraints: M qdot = p
            qd = velocity_from_momentum(self.model, self.q, self.p, self.t, None)
        else:
            qd = self._velocity(self.q, self.p, self.t).copy()
            if self._velocity.singular:
                raise ConstraintRankError(
                    f"InternalPlant: the KKT matrix [M Phi_q'; Phi_q 0] of model "
                    f"{self.model.model.name!r} is singular at t = {self.t:.6g} s (step {self.k}): "
                    "the constraint Jacobian lost rank or M is singular", step=self.k, time=self.t)
        return PlantState(self.t, self.q.copy(), qd, self.p.copy())
