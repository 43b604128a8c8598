"""Typed exceptions of sioc.

Every error raised for bad user input subclasses :class:`ValueError`; every
numerical failure at run time subclasses :class:`RuntimeError`.  Messages name
the body, joint, field or step concerned.
"""
from __future__ import annotations

__all__ = [
    "SiocError",
    "ModelError",
    "ModelFileError",
    "InitialStateError",
    "ShapeError",
    "OptionsError",
    "ConvergenceError",
    "CompilationError",
    "LCPError",
    "MeasurementError",
    "WorkspaceError",
    "RunFailure",
    "ConstraintRankError",
    "ResultFileError",
    "RunInputError",
    "RunMeasurementError",
]


class SiocError(Exception):
    """Base class of every sioc exception."""


class ModelError(SiocError, ValueError):
    """A malformed model: bad mass, inertia, joint definition, unknown body..."""


class ModelFileError(ModelError):
    """A model file (URDF / MJCF) that cannot be read or describes no valid model; the
    message names the file and the element (link, joint, body, actuator) concerned."""


class InitialStateError(ModelError):
    """An initial state that cannot be made consistent with the constraints."""


class ShapeError(SiocError, ValueError):
    """An array of the wrong shape or with non-finite entries."""


class OptionsError(SiocError, ValueError):
    """Invalid options of a stepper, controller or experiment."""


class MeasurementError(SiocError, ValueError):
    """A measured state handed to a controller is not usable (NaN, wrong size)."""


class CompilationError(SiocError, RuntimeError):
    """Generating or compiling the C code of a model failed."""


class ResultFileError(SiocError, ValueError):
    """A results file that cannot be read back (missing, truncated, garbage, bad metadata)."""


class RunFailure(SiocError, RuntimeError):
    """Base of every failure during a run (a step, a controller, a plant).

    Attributes
    ----------
    step : int
        Index k of the step that failed (advancing t_k -> t_{k+1}); -1 if unknown.
    time : float
        Time t_{k+1} in seconds the step was aiming at (NaN if unknown).
    residual : float
        Infinity norm of the Newton residual at the last iterate (NaN if not applicable).
    iterations : int
        Number of iterations performed in the failing step.
    result : Result or None
        The partial result of the run up to the failing step, attached by
        :func:`sioc.simulate` and :func:`sioc.experiments.run_closed_loop`.
    """

    def __init__(self, message: str, *, step: int = -1, time: float = float("nan"),
                 residual: float = float("nan"), iterations: int = 0):
        super().__init__(message)
        self.step = step
        self.time = time
        self.residual = residual
        self.iterations = iterations
        self.result = None


class ConvergenceError(RunFailure):
    """The Newton iteration of a step did not converge (see :class:`RunFailure`)."""


class LCPError(RunFailure):
    """Lemke's algorithm ended on a ray or hit its pivot limit inside a controller.

    ``status`` names the C status (e.g. ``"LCP_RAY"``).
    """

    def __init__(self, message: str, *, step: int = -1, time: float = float("nan"),
                 status: str = "", residual: float = float("nan"), iterations: int = 0):
        super().__init__(message, step=step, time=time, residual=residual, iterations=iterations)
        self.status = status


class WorkspaceError(RunFailure):
    """The reference left the reachable workspace of the mechanism."""


class ConstraintRankError(RunFailure):
    """The rank of the constraint Jacobian Phi_q changed along a run (the set of
    independent constraint rows chosen at compile time is no longer independent).

    ``joints`` lists the joints / constraints involved.
    """

    def __init__(self, message: str, *, joints=(), step: int = -1, time: float = float("nan"),
                 residual: float = float("nan"), iterations: int = 0):
        super().__init__(message, step=step, time=time, residual=residual, iterations=iterations)
        self.joints = tuple(joints)


class RunInputError(ShapeError, RunFailure):
    """A callback or component returned an unusable array during a run: a disturbance
    sigma(t) that is a scalar, has the wrong shape or non-finite entries, an ``inputs(t)``
    of the wrong shape, a controller output u that is not (m,) finite numbers.  Both a
    :class:`ShapeError` (bad data) and a :class:`RunFailure` (step, time, ``.result``).

    ``source`` names the callback (e.g. ``"disturbance"``).
    """

    def __init__(self, message: str, *, source: str = "", step: int = -1, time: float = float("nan"),
                 residual: float = float("nan"), iterations: int = 0):
        super().__init__(message, step=step, time=time, residual=residual, iterations=iterations)
        self.source = source


class RunMeasurementError(MeasurementError, RunFailure):
    """A :class:`MeasurementError` raised by a controller during a run (the plant reported a
    state the controller cannot use), with the step, time and partial ``.result`` of the run."""
