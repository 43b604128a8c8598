"""sioc: symplectic instantaneous optimal control of robots modelled as multibody DAEs.

Layers (each imports only from itself and the ones before it; ``tests/test_layers.py`` checks
every import against this order)::

    sioc.errors       the exception hierarchy; then sioc.results, sioc.interfaces
    sioc.model        bodies, joints, forces, outputs -> Model (plain data)
    sioc.compiled     Model -> CompiledModel: CasADi AD functions + generated C
    sioc.dynamics     forward / inverse dynamics, holding torques, joint coordinates
                      (with sioc.lcp, the standalone LCP / QP, and sioc.testing)
    sioc.integrators  the symplectic step (eqs 9-18, 30-34) and an open-loop simulator
    sioc.controllers  the symplectic IOC (eqs 35-53), baselines
    sioc.plants       internal DAE plant, MuJoCo co-simulation
    sioc.analysis     symplecticity and linearized closed loop of any model
    sioc.robots       the paper's robots (plain data) and eq (55)'s disturbance
    sioc.experiments  the generic closed loop, metrics, plots, sioc track
    sioc.studies      parameter sweeps / Monte-Carlo studies
    sioc.reproduce    the paper's reproductions (sec. V)
    sioc.cli          the command line; then this module

The names most programs need are re-exported here (``from sioc import Model,
compile_model, SymplecticIOC, IOCOptions, InternalPlant, run_closed_loop, Circle``);
see ``sioc.__all__``.  MuJoCo is imported only when a :class:`MujocoPlant` is built.
"""
from .compiled import CompiledModel, Sizes, compile_model, consistent_initial_state
from .controllers import (NMPC1, NMPC2, CallableReference, Circle, Helix, IOCOptions, NMPC1Options,
                          NMPC2Options, PDController, PDOptions, RandomPath, Reference, SymplecticIOC,
                          make_controller, make_reference)
from .errors import (CompilationError, ConstraintRankError, ConvergenceError, InitialStateError,
                     LCPError, MeasurementError, ModelError, OptionsError, ResultFileError, RunFailure,
                     ShapeError, SiocError, WorkspaceError)
from .experiments import run_closed_loop, tracking_stats, control_stats
from .integrators import StepOptions, SymplecticStepper, simulate
from .interfaces import Controller, Plant, PlantState, Status, StepStats
from .model import (BodyTorque, CustomConstraint, Fixed, FrameOutput, JointDamping, JointOutput,
                    JointTorque, Model, ModelFileError, Orientation, PointForce, PointOutput,
                    Prismatic, Revolute, RigidBody, Spherical, Universal, load_mjcf, load_urdf)
from .plants import InternalPlant, MujocoPlant, to_mjcf
from .results import Result
from .robots import delta_robot, get_robot, serial_arm
from . import dynamics

__version__ = "0.1.0"

__all__ = [
    # model (paper sec. II)
    "Model", "RigidBody", "Revolute", "Spherical", "Universal", "Prismatic", "Fixed", "Orientation",
    "CustomConstraint", "JointTorque", "BodyTorque", "PointForce", "JointDamping", "PointOutput",
    "FrameOutput", "JointOutput", "load_urdf", "load_mjcf",
    # compiled model and the symplectic step (sec. III)
    "compile_model", "CompiledModel", "Sizes", "consistent_initial_state", "StepOptions",
    "SymplecticStepper", "simulate",
    # controllers and references (sec. IV)
    "SymplecticIOC", "IOCOptions", "PDController", "PDOptions", "NMPC1", "NMPC1Options", "NMPC2",
    "NMPC2Options", "make_controller", "Reference", "Circle", "Helix", "RandomPath",
    "CallableReference", "make_reference",
    # dynamics API (forward / inverse dynamics, holding torques, joint coordinates)
    "dynamics",
    # plants, closed loop, results (sec. V)
    "InternalPlant", "MujocoPlant", "to_mjcf", "run_closed_loop", "tracking_stats", "control_stats",
    "Result", "Status", "PlantState", "StepStats", "Controller", "Plant",
    # the paper's robots
    "serial_arm", "delta_robot", "get_robot",
    # errors
    "SiocError", "ModelError", "ModelFileError", "InitialStateError", "ShapeError", "OptionsError",
    "MeasurementError", "CompilationError", "ResultFileError", "RunFailure", "ConvergenceError",
    "LCPError", "WorkspaceError", "ConstraintRankError",
]
