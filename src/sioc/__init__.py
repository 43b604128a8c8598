"""sioc: symplectic instantaneous optimal control of robots modelled as multibody DAEs.

Layers (each depends only on the ones before it)::

    sioc.model        bodies, joints, forces, outputs -> Model (plain data)
    sioc.compiled     Model -> CompiledModel: CasADi AD functions + generated C
    sioc.dynamics     forward / inverse dynamics, holding torques, joint coordinates
    sioc.integrators  the symplectic step (eqs 9-18, 30-34) and an open-loop simulator
    sioc.controllers  the symplectic IOC (eqs 35-53), baselines
    sioc.plants       internal DAE plant, MuJoCo co-simulation
    sioc.experiments  closed loops, metrics, tables, figures; sioc.cli
"""
from .compiled import compile_model, consistent_initial_state
from .errors import (CompilationError, ConvergenceError, InitialStateError, LCPError,
                     MeasurementError, ModelError, OptionsError, ShapeError, SiocError)
from .model import ModelFileError, load_mjcf, load_urdf
from .integrators import StepOptions, SymplecticStepper, simulate
from .results import Result
from . import dynamics

__version__ = "0.1.0"

__all__ = ["compile_model", "consistent_initial_state", "StepOptions", "SymplecticStepper",
           "simulate", "Result", "SiocError", "ModelError", "InitialStateError", "ShapeError",
           "OptionsError", "ConvergenceError", "LCPError", "MeasurementError", "CompilationError",
           "load_urdf", "load_mjcf", "ModelFileError", "dynamics"]
