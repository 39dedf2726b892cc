"""harpy: thruster-assisted bipedal walking for the planar biped Harpy.

``harpy.load()`` returns the robot model; see ``harpy.dynamics`` for the API.
"""

from harpy.dynamics import Robot, load
from harpy.errors import (
    HarpyError,
    InputError,
    ModelError,
    ParameterError,
    SolverError,
    UnknownNameError,
)
from harpy.params import Parameters

__version__ = "0.1.0"
__all__ = [
    "HarpyError", "InputError", "ModelError", "ParameterError", "Parameters", "Robot",
    "SolverError", "UnknownNameError", "load",
]
