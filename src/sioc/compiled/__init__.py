"""Compiled model functions: CasADi AD of the model, generated C for the hot path."""
from .functions import VARIANTS, CompiledModel, Sizes, compile_model
from .initial_state import (MAX_PROJECTION, InitialState, check_vector, consistent_initial_state,
                            project_measurement, project_positions, project_velocities)

__all__ = ["compile_model", "CompiledModel", "Sizes", "VARIANTS", "InitialState",
           "consistent_initial_state", "project_positions", "project_velocities", "project_measurement",
           "check_vector", "MAX_PROJECTION"]
